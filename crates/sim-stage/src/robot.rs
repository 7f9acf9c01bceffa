//! [`RobotSimStage`]: the simulator as a robot (docs/robot.md, robot-like simulator
//! mode) — the camera and base drivers of config/robot.toml in one process. It applies
//! the newest `control/cmd_vel` to the body at its physics rate (zero when none came for
//! a while, like a real base's watchdog), renders the camera at the camera rate, and
//! publishes `sensor/rgbd`, `sensor/odometry` and the simulated detector's batches for
//! each frame, with one stamp and one sequence number. There is no episode: goals come
//! from the operator (`cgfm goal`, the `goals` stage), and the odometry carries the
//! subtask of the newest `task/goal`, as a base driver's does.
//!
//! With episodes ([`RobotSimStage::with_episodes`]) it is also the episode's referee, as
//! the discrete simulator stage is: it publishes each subtask's goal on `task/goal`, ends
//! the subtask when reasoning orders Stop for a frame of it (`nav/destination`) or when
//! the subtask's time runs out, and scores it with GOAT-Bench's rule on the true pose and
//! the path the body really drove (`crate::scoring`). That is how continuous motion is
//! compared with the discrete evaluation (`cgfm robot-eval`).

use std::path::PathBuf;
use std::time::Duration;

use cgfm_sim::Simulator;
use cgfm_sim::body::{AgentPose, BodyVelocity};
use cgfm_sim::episode::Episode;
use cgfm_sim::noise::{DepthNoise, DepthNoiseConfig, DriftingOdometry, OdometryNoiseConfig};
use cgfm_sim::scene::Scene;
use cgfm_sim::{Observation, SimConfig, StepEvent};
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::control::{CMD_VEL, VelocityCommand};
use cgfm_wire::nav::{Action, DESTINATION, NavDestination, NavOrder};
use cgfm_wire::perception::DETECTIONS;
use cgfm_wire::sensor::{MAX_HEIGHT, MAX_WIDTH, ODOMETRY, RGBD};
use cgfm_wire::task::{GOAL, Goal, RESULT};
use cgfm_wire::{Channel, decode};

use crate::scoring::{AfterSubtask, Budget, ScoreFiles, Scorekeeper};
use crate::{NextEpisode, SimStageError};

/// Physics running further behind than this (a long render on a loaded machine) drops
/// the rest: the robot loses that time instead of jumping.
const MAX_CATCH_UP: Duration = Duration::from_millis(250);

/// How the robot-like simulator runs.
#[derive(Clone, Debug)]
pub struct RobotSimConfig {
    /// Integration rate of the body (fixed steps of 1 / rate, whatever the tick rate).
    pub physics_hz: f64,
    /// Frames per second of the camera.
    pub camera_hz: f64,
    /// No velocity command for this long: the base stops.
    pub command_timeout: Duration,
    /// The base's own limits; commands beyond them are clipped.
    pub max_linear_m_s: f64,
    pub max_angular_rad_s: f64,
    pub odometry_noise: OdometryNoiseConfig,
    pub depth_noise: DepthNoiseConfig,
    /// Where the simulated detector's batches go (see [`crate::SimStageConfig`]).
    pub detections_channel: Channel,
}

impl Default for RobotSimConfig {
    fn default() -> Self {
        Self {
            physics_hz: 50.0,
            camera_hz: 15.0,
            command_timeout: Duration::from_millis(500),
            max_linear_m_s: 1.0,
            max_angular_rad_s: 2.5,
            odometry_noise: OdometryNoiseConfig::default(),
            depth_noise: DepthNoiseConfig::default(),
            detections_channel: DETECTIONS,
        }
    }
}

impl RobotSimConfig {
    /// Checks the rates, the timeout, the limits and the noise.
    pub fn validate(&self) -> Result<(), SimStageError> {
        let bad = |what: &str, v: f64| {
            SimStageError::Config(format!("robot mode {what} = {v}: must be finite and > 0"))
        };
        for (what, v) in [
            ("physics_hz", self.physics_hz),
            ("camera_hz", self.camera_hz),
            ("max_linear_m_s", self.max_linear_m_s),
            ("max_angular_rad_s", self.max_angular_rad_s),
        ] {
            if !v.is_finite() || v <= 0.0 {
                return Err(bad(what, v));
            }
        }
        if self.command_timeout.is_zero() {
            return Err(bad("command_timeout_s", 0.0));
        }
        self.odometry_noise
            .validate()
            .map_err(SimStageError::Config)?;
        let k = self.depth_noise.sigma_per_m;
        if !k.is_finite() || k < 0.0 {
            return Err(SimStageError::Config(format!(
                "robot mode depth noise sigma_per_m = {k}: must be finite and >= 0"
            )));
        }
        Ok(())
    }
}

/// What the robot-like simulator has done so far (its gauges).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RobotSimCounters {
    pub frames: u64,
    /// Camera periods skipped because a frame was late.
    pub frames_skipped: u64,
    pub physics_steps: u64,
    /// Physics time dropped behind `MAX_CATCH_UP`.
    pub physics_dropped_ms: f64,
    pub travelled_m: f64,
    /// Physics steps with contact.
    pub collisions: u64,
    /// Physics steps at zero velocity because commands stopped coming.
    pub command_timeouts: u64,
    /// With episodes: subtasks ended by a Stop order, and by their time running out.
    pub stops: u64,
    pub timeouts: u64,
}

/// The episodes the robot-like simulator runs and scores ([`RobotSimStage::with_episodes`]).
pub struct RobotEpisodes {
    /// The first episode; its scene must be the one the stage was built with.
    pub episode: Episode,
    /// Time each subtask has (simulated time, the body's): the continuous counterpart
    /// of the discrete step budget.
    pub subtask_time: Duration,
    /// The last episode's result, written when it ends.
    pub result_path: Option<PathBuf>,
    /// One JSON line per finished episode.
    pub episodes_path: Option<PathBuf>,
    /// The episodes after the first (`None`: only the first).
    pub next: Option<NextEpisode>,
}

/// The running episode of [`RobotSimStage::with_episodes`].
struct Refereeing {
    score: Scorekeeper,
    subtask_time: Duration,
    /// When the current subtask began (simulated time; `None` until the first tick).
    subtask_started: Option<Duration>,
    /// The first frame published for the current subtask: Stop orders for earlier frames
    /// belong to an earlier subtask.
    first_frame: Option<u64>,
    /// The newest frame reasoning decided on in this subtask, and how many it decided.
    last_decided: Option<u64>,
    decisions: u32,
    /// Whether reasoning has decided anything yet: the first subtask's time starts then,
    /// not while the graph's stages are still starting.
    graph_up: bool,
    /// The last position added to the trajectory.
    last_recorded: Option<[f64; 2]>,
    finished: bool,
}

/// Trajectory points closer than this to the last one are not recorded (the camera's
/// 15 Hz would otherwise add a point per frame while the robot turns or stands).
const TRAJECTORY_SPACING_M: f64 = 0.05;

/// The simulator as a robot: `control/cmd_vel` and `task/goal` in; `sensor/rgbd`,
/// `sensor/odometry` and detections out.
pub struct RobotSimStage {
    sim: Simulator,
    config: RobotSimConfig,
    odometry: DriftingOdometry,
    depth_noise: DepthNoise,
    /// The newest command and when it came (the last tick's time).
    command: Option<(VelocityCommand, Duration)>,
    /// Simulated time: the body has been integrated through it.
    physics_at: Option<Duration>,
    next_frame_at: Duration,
    now: Duration,
    subtask_index: u32,
    counters: RobotSimCounters,
    /// Added to the simulator's frame numbers: frames count on across episodes.
    frame_offset: u64,
    last_frame: u64,
    episodes: Option<Refereeing>,
}

impl RobotSimStage {
    /// The robot in `scene`, standing at `start`.
    pub fn new(
        scene: Scene,
        start: AgentPose,
        sim_config: SimConfig,
        config: RobotSimConfig,
    ) -> Result<Self, SimStageError> {
        config.validate()?;
        let camera = sim_config.camera;
        if camera.width > MAX_WIDTH || camera.height > MAX_HEIGHT {
            return Err(SimStageError::Config(format!(
                "camera {}x{} exceeds the frame layout's {MAX_WIDTH}x{MAX_HEIGHT}",
                camera.width, camera.height
            )));
        }
        let mut sim = Simulator::new(scene, sim_config)?;
        sim.place(start)?;
        Ok(Self {
            odometry: DriftingOdometry::new(config.odometry_noise, sim.pose()),
            depth_noise: DepthNoise::new(config.depth_noise),
            sim,
            config,
            command: None,
            physics_at: None,
            next_frame_at: Duration::ZERO,
            now: Duration::ZERO,
            subtask_index: 0,
            counters: RobotSimCounters::default(),
            frame_offset: 0,
            last_frame: 0,
            episodes: None,
        })
    }

    /// Runs and scores `episodes` (docs/robot.md, continuous evaluation): the robot
    /// starts at the first episode's start pose and gets its goals from this stage, not
    /// from an operator.
    pub fn with_episodes(mut self, episodes: RobotEpisodes) -> Result<Self, SimStageError> {
        if episodes.subtask_time.is_zero() {
            return Err(SimStageError::Config(
                "robot mode subtask time = 0 s: must be positive".to_owned(),
            ));
        }
        let files = ScoreFiles {
            result_path: episodes.result_path,
            episodes_path: episodes.episodes_path,
        };
        let scene = self.sim.scene().clone();
        let mut score = Scorekeeper::start(&mut self.sim, scene, episodes.episode, files)?;
        if let Some(next) = episodes.next {
            score.set_next_episodes(next);
        }
        self.odometry = DriftingOdometry::new(self.config.odometry_noise, self.sim.pose());
        self.episodes = Some(Refereeing {
            score,
            subtask_time: episodes.subtask_time,
            subtask_started: None,
            first_frame: None,
            last_decided: None,
            decisions: 0,
            graph_up: false,
            last_recorded: None,
            finished: false,
        });
        Ok(self)
    }

    /// With episodes: whether the last subtask has ended.
    pub fn finished(&self) -> bool {
        self.episodes.as_ref().is_some_and(|r| r.finished)
    }

    /// The true pose (tests and metrics only: the graph gets the reported one).
    pub fn true_pose(&self) -> AgentPose {
        self.sim.pose()
    }

    /// The pose the robot reports.
    pub fn reported_pose(&self) -> AgentPose {
        self.odometry.reported()
    }

    pub fn counters(&self) -> RobotSimCounters {
        self.counters
    }

    /// The velocity the base applies at simulated time `at`: the newest command within
    /// the base's limits, or zero once it is older than the timeout.
    fn velocity_at(&mut self, at: Duration) -> BodyVelocity {
        match &self.command {
            Some((command, received))
                if at.saturating_sub(*received) <= self.config.command_timeout =>
            {
                BodyVelocity {
                    linear_m_s: command
                        .linear_m_s
                        .clamp(-self.config.max_linear_m_s, self.config.max_linear_m_s),
                    angular_rad_s: command.angular_rad_s.clamp(
                        -self.config.max_angular_rad_s,
                        self.config.max_angular_rad_s,
                    ),
                }
            }
            Some(_) => {
                self.counters.command_timeouts += 1;
                BodyVelocity::default()
            }
            None => BodyVelocity::default(),
        }
    }

    /// Integrates the body in fixed steps up to `now`.
    fn integrate(&mut self, now: Duration) {
        let step = Duration::from_secs_f64(1.0 / self.config.physics_hz);
        let mut at = self.physics_at.unwrap_or(now);
        let behind = now.saturating_sub(at);
        if behind > MAX_CATCH_UP {
            self.counters.physics_dropped_ms += (behind - MAX_CATCH_UP).as_secs_f64() * 1e3;
            at = now - MAX_CATCH_UP;
        }
        while at + step <= now {
            let velocity = self.velocity_at(at);
            let before = self.sim.pose();
            let outcome = self.sim.drive(velocity, step.as_secs_f64());
            self.odometry.update(before, &outcome);
            self.counters.physics_steps += 1;
            self.counters.travelled_m += outcome.travelled_m;
            self.counters.collisions += u64::from(outcome.collided);
            at += step;
        }
        self.physics_at = Some(at);
    }

    /// Renders a frame at the true pose, located at the reported one.
    fn observe(&mut self) -> Observation {
        let reported = self.odometry.reported();
        self.counters.frames += 1;
        let mut obs = self.sim.observe_as(reported, Some(&mut self.depth_noise));
        obs.frame_seq += self.frame_offset;
        self.last_frame = obs.frame_seq;
        obs
    }

    /// A Stop order for a frame of the current subtask ends it; any order for such a
    /// frame counts as a decision.
    fn on_destination(&mut self, bytes: &[u8], out: &mut dyn Outbox) -> Result<(), StageError> {
        let order = decode::<NavDestination>(bytes)
            .map_err(|e| StageError::bad_input(DESTINATION.name, e))?;
        let Some(referee) = self.episodes.as_mut().filter(|r| !r.finished) else {
            return Ok(());
        };
        referee.graph_up = true;
        if referee
            .first_frame
            .is_none_or(|first| order.frame_seq < first)
        {
            return Ok(());
        }
        if referee.last_decided.is_none_or(|f| order.frame_seq > f) {
            referee.last_decided = Some(order.frame_seq);
            referee.decisions += 1;
        }
        if order.order == NavOrder::Act(Action::Stop) {
            self.counters.stops += 1;
            self.end_subtask(true, out)?;
        }
        Ok(())
    }

    /// Ends the current subtask where the body stands and moves on to the next subtask,
    /// the next episode (a new house: the body at its start, the odometry reset) or the
    /// end of the run.
    fn end_subtask(&mut self, called_stop: bool, out: &mut dyn Outbox) -> Result<(), StageError> {
        let Some(referee) = self.episodes.as_mut() else {
            return Ok(());
        };
        let StepEvent::SubtaskEnded { record, next_goal } = self
            .sim
            .end_subtask(called_stop)
            .map_err(SimStageError::from)?
        else {
            return Ok(());
        };
        let after = referee.score.subtask_ended(
            &self.sim,
            &record,
            next_goal.is_some(),
            Budget::Time {
                decisions: referee.decisions,
            },
            out,
        )?;
        referee.subtask_started = self.physics_at;
        referee.first_frame = None;
        referee.last_decided = None;
        referee.decisions = 0;
        match after {
            AfterSubtask::NextSubtask => {}
            AfterSubtask::NextEpisode(sim) => {
                self.sim = *sim;
                self.frame_offset = self.last_frame;
                self.command = None;
                self.odometry = DriftingOdometry::new(self.config.odometry_noise, self.sim.pose());
            }
            AfterSubtask::Finished => referee.finished = true,
        }
        self.subtask_index = referee.score.subtask() as u32;
        Ok(())
    }

    /// With episodes: ends the subtask whose time ran out.
    fn check_time(&mut self, out: &mut dyn Outbox) -> Result<(), StageError> {
        let (Some(referee), Some(now)) = (self.episodes.as_mut(), self.physics_at) else {
            return Ok(());
        };
        if referee.finished || !referee.graph_up {
            return Ok(());
        }
        let started = *referee.subtask_started.get_or_insert(now);
        if now.saturating_sub(started) >= referee.subtask_time {
            self.counters.timeouts += 1;
            self.end_subtask(false, out)?;
        }
        Ok(())
    }

    fn publish(&self, obs: &Observation, out: &mut dyn Outbox) -> Result<(), StageError> {
        crate::sim_stage::publish_observation(
            obs,
            self.subtask_index,
            crate::sim_stage::Detections::Batch(self.config.detections_channel),
            out,
        )
    }

    fn on_command(&mut self, bytes: &[u8]) -> Result<(), StageError> {
        let command =
            decode::<VelocityCommand>(bytes).map_err(|e| StageError::bad_input(CMD_VEL.name, e))?;
        if !(command.linear_m_s.is_finite() && command.angular_rad_s.is_finite()) {
            return Err(StageError::bad_input(
                CMD_VEL.name,
                "velocity is not finite",
            ));
        }
        self.command = Some((command, self.now));
        Ok(())
    }
}

impl Stage for RobotSimStage {
    fn inputs(&self) -> Vec<Channel> {
        if self.episodes.is_some() {
            vec![CMD_VEL, DESTINATION]
        } else {
            vec![CMD_VEL, GOAL]
        }
    }

    fn outputs(&self) -> Vec<Channel> {
        if self.episodes.is_some() {
            vec![GOAL, RESULT, self.config.detections_channel, ODOMETRY, RGBD]
        } else {
            vec![self.config.detections_channel, ODOMETRY, RGBD]
        }
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        let c = &self.counters;
        vec![
            ("frames", c.frames as f64),
            ("frames_skipped", c.frames_skipped as f64),
            ("physics_steps", c.physics_steps as f64),
            ("physics_dropped_ms", c.physics_dropped_ms),
            ("travelled_m", c.travelled_m),
            ("collisions", c.collisions as f64),
            ("command_timeouts", c.command_timeouts as f64),
            ("stops", c.stops as f64),
            ("timeouts", c.timeouts as f64),
        ]
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        let Input::Message { channel, bytes } = input else {
            return Ok(());
        };
        if channel == CMD_VEL {
            self.on_command(bytes)?;
        } else if channel == DESTINATION {
            self.on_destination(bytes, out)?;
        } else if channel == GOAL && self.episodes.is_none() {
            let goal = decode::<Goal>(bytes).map_err(|e| StageError::bad_input(GOAL.name, e))?;
            self.subtask_index = goal.subtask_index;
        }
        Ok(())
    }

    fn tick(&mut self, now: Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        self.now = now;
        self.integrate(now);
        self.check_time(out)?;
        if now < self.next_frame_at {
            return Ok(());
        }
        let period = Duration::from_secs_f64(1.0 / self.config.camera_hz);
        self.next_frame_at += period;
        if self.next_frame_at <= now {
            // Late (a slow render): the camera skips the periods it missed.
            let missed = (now - self.next_frame_at).as_secs_f64() / period.as_secs_f64();
            self.counters.frames_skipped += missed.floor() as u64 + 1;
            self.next_frame_at = now + period;
        }
        let obs = self.observe();
        if let Some(referee) = self.episodes.as_mut().filter(|r| !r.finished) {
            // The goal with every frame: a stage that joined late or restarted gets it.
            if let Some(goal) = referee.score.goal() {
                out.message(goal)?;
            }
            referee.first_frame.get_or_insert(obs.frame_seq);
            let pose = self.sim.pose();
            let p = [pose.x_m, pose.y_m];
            if referee
                .last_recorded
                .is_none_or(|q| (p[0] - q[0]).hypot(p[1] - q[1]) >= TRAJECTORY_SPACING_M)
            {
                referee.score.record_position(p);
                referee.last_recorded = Some(p);
            }
        }
        self.publish(&obs, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgfm_wire::control::ControlMode;
    use cgfm_wire::map::OccupancyGrid;
    use cgfm_wire::perception::DetectionBatch;
    use cgfm_wire::sensor::Odometry;
    use cgfm_wire::sensor::RgbdFrame;
    use cgfm_wire::task::SubtaskResult;

    #[derive(Default)]
    struct Recorder {
        frames: usize,
        odometry: Vec<Odometry>,
        batches: Vec<u64>,
        messages: Vec<(Channel, Vec<u8>)>,
    }

    impl Outbox for Recorder {
        fn frame(&mut self, _write: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), StageError> {
            self.frames += 1;
            Ok(())
        }
        fn grid(&mut self, _write: &mut dyn FnMut(&mut OccupancyGrid)) -> Result<(), StageError> {
            Ok(())
        }
        fn bytes(&mut self, channel: Channel, bytes: &[u8]) -> Result<(), StageError> {
            self.messages.push((channel, bytes.to_vec()));
            if channel == ODOMETRY {
                self.odometry.push(decode(bytes).expect("odometry decodes"));
            } else if channel == DETECTIONS {
                self.batches.push(
                    decode::<DetectionBatch>(bytes)
                        .expect("batch decodes")
                        .frame_seq,
                );
            }
            Ok(())
        }
    }

    fn stage() -> RobotSimStage {
        let demo = crate::demo_episode(1, (1, 1), 5).expect("episode");
        let start = demo.episode.start_state();
        let mut sim = demo.run.sim;
        sim.camera.width = 32;
        sim.camera.height = 24;
        RobotSimStage::new(
            demo.scene,
            AgentPose {
                x_m: start.position[0],
                y_m: start.position[1],
                yaw_rad: start.yaw_rad(),
            },
            sim,
            RobotSimConfig::default(),
        )
        .expect("stage")
    }

    fn command(linear_m_s: f64, angular_rad_s: f64) -> Vec<u8> {
        cgfm_wire::encode(&VelocityCommand {
            seq: 1,
            stamp_ns: 0,
            linear_m_s,
            angular_rad_s,
            mode: ControlMode::Tracking,
        })
        .expect("encode")
    }

    #[test]
    fn turns_at_the_commanded_rate_stops_without_commands_and_frames_at_the_camera_rate() {
        let mut stage = stage();
        let mut out = Recorder::default();
        let yaw0 = stage.true_pose().yaw_rad;
        let bytes = command(0.0, 1.0);
        let mut now = Duration::ZERO;
        // One second at 50 Hz ticks with a fresh command every 50 ms.
        for i in 0..=50 {
            now = Duration::from_millis(20 * i);
            if i % 5 == 0 {
                stage
                    .handle(
                        Input::Message {
                            channel: CMD_VEL,
                            bytes: &bytes,
                        },
                        &mut out,
                    )
                    .expect("command");
            }
            stage.tick(now, &mut out).expect("tick");
        }
        let turned = cgfm_sim::body::wrap_angle(stage.true_pose().yaw_rad - yaw0);
        assert!(
            (turned - 1.0).abs() < 1e-6,
            "turned {turned} rad in 1 s at 1 rad/s"
        );
        assert_eq!(out.frames, 15, "15 Hz over 1 s: at 0, 1/15, …, 14/15 s");
        assert_eq!(out.frames, out.odometry.len());
        let seqs: Vec<u64> = out.odometry.iter().map(|o| o.frame_seq).collect();
        assert_eq!(seqs, out.batches, "one odometry and one batch per frame");
        assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1));
        assert_eq!(
            stage.reported_pose(),
            stage.true_pose(),
            "no drift configured"
        );

        // Commands stop: the base carries on for the timeout, then stands still.
        let yaw = stage.true_pose().yaw_rad;
        for i in 1..=50 {
            stage
                .tick(now + Duration::from_millis(20 * i), &mut out)
                .expect("tick");
        }
        let coasted = cgfm_sim::body::wrap_angle(stage.true_pose().yaw_rad - yaw);
        assert!((coasted - 0.5).abs() < 0.03, "coasted {coasted} rad");
        assert!(stage.counters().command_timeouts > 0);
    }

    fn stop_order(frame_seq: u64, subtask_index: u32) -> Vec<u8> {
        cgfm_wire::encode(&NavDestination {
            frame_seq,
            stamp_ns: 0,
            attempt: 0,
            subtask_index,
            order: NavOrder::Act(Action::Stop),
        })
        .expect("encode")
    }

    fn results(out: &Recorder) -> Vec<SubtaskResult> {
        out.messages
            .iter()
            .filter(|(c, _)| *c == RESULT)
            .map(|(_, b)| decode::<SubtaskResult>(b).expect("result decodes"))
            .collect()
    }

    #[test]
    fn with_episodes_it_publishes_goals_ends_subtasks_on_stop_or_time_and_scores_them() {
        let demo = crate::demo_episode(1, (2, 2), 5).expect("episode");
        let episode_id = demo.episode.episode_id.clone();
        let mut sim = demo.run.sim;
        sim.camera.width = 32;
        sim.camera.height = 24;
        let dir = std::env::temp_dir().join(format!("cgfm-robot-episodes-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("dir");
        let start = demo.episode.start_state();
        // Built facing elsewhere: the episode puts the body at its own start.
        let turned = AgentPose {
            x_m: start.position[0],
            y_m: start.position[1],
            yaw_rad: start.yaw_rad() + 1.0,
        };
        let mut stage = RobotSimStage::new(demo.scene, turned, sim, RobotSimConfig::default())
            .expect("stage")
            .with_episodes(RobotEpisodes {
                episode: demo.episode,
                subtask_time: Duration::from_secs(2),
                result_path: Some(dir.join("result.json")),
                episodes_path: Some(dir.join("episodes.jsonl")),
                next: None,
            })
            .expect("episodes");
        assert!(stage.inputs().contains(&DESTINATION));
        assert!(stage.outputs().contains(&GOAL));
        let yaw_error = cgfm_sim::body::wrap_angle(stage.true_pose().yaw_rad - start.yaw_rad());
        assert!(yaw_error.abs() < 1e-9, "at the episode's start pose");
        assert_eq!(
            stage.reported_pose(),
            stage.true_pose(),
            "odometry restarted there"
        );

        let mut out = Recorder::default();
        stage.tick(Duration::ZERO, &mut out).expect("tick");
        let goals: Vec<Goal> = out
            .messages
            .iter()
            .filter(|(c, _)| *c == GOAL)
            .map(|(_, b)| decode(b).expect("goal"))
            .collect();
        assert_eq!(goals.len(), 1, "the goal with the first frame");
        assert_eq!(
            (goals[0].episode_id.as_str(), goals[0].subtask_index),
            (episode_id.as_str(), 0)
        );
        let first = out.odometry[0].frame_seq;
        // Nothing decided yet (the stages are starting): the subtask's time does not run.
        let t0 = Duration::from_millis(2500);
        stage.tick(t0, &mut out).expect("tick");
        assert!(
            results(&out).is_empty(),
            "no clock before the graph decides"
        );

        // A Stop for a frame before the subtask began is not this subtask's; garbage is a
        // clear error.
        let early = stop_order(first - 1, 0);
        stage
            .handle(
                Input::Message {
                    channel: DESTINATION,
                    bytes: &early,
                },
                &mut out,
            )
            .expect("handled");
        assert!(results(&out).is_empty());
        assert!(
            stage
                .handle(
                    Input::Message {
                        channel: DESTINATION,
                        bytes: &[7, 7]
                    },
                    &mut out
                )
                .is_err()
        );

        // Driving forward for a second, then Stop: subtask 0 ends where the body stands,
        // with the path it drove.
        let forward = command(0.3, 0.0);
        for i in 1..=50 {
            if i % 5 == 0 {
                stage
                    .handle(
                        Input::Message {
                            channel: CMD_VEL,
                            bytes: &forward,
                        },
                        &mut out,
                    )
                    .expect("command");
            }
            stage
                .tick(t0 + Duration::from_millis(20 * i), &mut out)
                .expect("tick");
        }
        let stop = stop_order(first + 3, 0);
        stage
            .handle(
                Input::Message {
                    channel: DESTINATION,
                    bytes: &stop,
                },
                &mut out,
            )
            .expect("handled");
        let ended = results(&out);
        assert_eq!(ended.len(), 1);
        assert_eq!(ended[0].end_reason, "stopped");
        assert_eq!(ended[0].actions, 1, "one decided frame");
        assert!(ended[0].path_m > 0.05, "drove {} m", ended[0].path_m);
        assert_eq!(stage.counters().stops, 1);

        // Subtask 1: frames carry its index, and its 2 s run out with no Stop.
        let before = out.odometry.len();
        for i in 51..=200 {
            stage
                .tick(t0 + Duration::from_millis(20 * i), &mut out)
                .expect("tick");
        }
        assert!(out.odometry[before..].iter().all(|o| o.subtask_index == 1));
        let ended = results(&out);
        assert_eq!(ended.len(), 2);
        assert_eq!(ended[1].end_reason, "time budget exhausted");
        assert!(!ended[1].success);
        assert!(stage.finished());
        let written: crate::EpisodeResult = serde_json::from_str(
            &std::fs::read_to_string(dir.join("result.json")).expect("result written"),
        )
        .expect("result parses");
        assert_eq!(written.outcomes.len(), 2);
        assert_eq!(
            std::fs::read_to_string(dir.join("episodes.jsonl"))
                .expect("episodes")
                .lines()
                .count(),
            1
        );
        // After the run: no more goals, and a late Stop changes nothing.
        let goals_before = out.messages.iter().filter(|(c, _)| *c == GOAL).count();
        stage
            .tick(t0 + Duration::from_millis(4100), &mut out)
            .expect("tick");
        let late = stop_order(out.odometry.last().expect("frames").frame_seq, 1);
        stage
            .handle(
                Input::Message {
                    channel: DESTINATION,
                    bytes: &late,
                },
                &mut out,
            )
            .expect("handled");
        assert_eq!(
            out.messages.iter().filter(|(c, _)| *c == GOAL).count(),
            goals_before
        );
        assert_eq!(results(&out).len(), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_commands_are_refused_and_limits_apply() {
        let mut stage = stage();
        let mut out = Recorder::default();
        let nan = command(f64::NAN, 0.0);
        let refused = stage.handle(
            Input::Message {
                channel: CMD_VEL,
                bytes: &nan,
            },
            &mut out,
        );
        assert!(refused.is_err());
        let fast = command(0.0, 100.0);
        stage
            .handle(
                Input::Message {
                    channel: CMD_VEL,
                    bytes: &fast,
                },
                &mut out,
            )
            .expect("command");
        let yaw0 = stage.true_pose().yaw_rad;
        stage.tick(Duration::ZERO, &mut out).expect("tick");
        stage
            .tick(Duration::from_millis(100), &mut out)
            .expect("tick");
        let turned = cgfm_sim::body::wrap_angle(stage.true_pose().yaw_rad - yaw0);
        assert!(
            (turned - 0.25).abs() < 1e-6,
            "clipped to 2.5 rad/s: {turned}"
        );
        assert!(
            RobotSimConfig {
                camera_hz: 0.0,
                ..RobotSimConfig::default()
            }
            .validate()
            .is_err()
        );
    }
}
