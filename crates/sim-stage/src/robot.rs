//! [`RobotSimStage`]: the simulator as a robot (docs/robot.md, robot-like simulator
//! mode) — the camera and base drivers of config/robot.toml in one process. It applies
//! the newest `control/cmd_vel` to the body at its physics rate (zero when none came for
//! a while, like a real base's watchdog), renders the camera at the camera rate, and
//! publishes `sensor/rgbd`, `sensor/odometry` and the simulated detector's batches for
//! each frame, with one stamp and one sequence number. There is no episode: goals come
//! from the operator (`cgfm goal`, the `goals` stage), and the odometry carries the
//! subtask of the newest `task/goal`, as a base driver's does.

use std::time::Duration;

use cgfm_sim::Simulator;
use cgfm_sim::body::{AgentPose, BodyVelocity};
use cgfm_sim::noise::{DepthNoise, DepthNoiseConfig, DriftingOdometry, OdometryNoiseConfig};
use cgfm_sim::scene::Scene;
use cgfm_sim::{Observation, SimConfig};
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::control::{CMD_VEL, VelocityCommand};
use cgfm_wire::perception::DETECTIONS;
use cgfm_wire::sensor::{MAX_HEIGHT, MAX_WIDTH, ODOMETRY, RGBD};
use cgfm_wire::task::{GOAL, Goal};
use cgfm_wire::{Channel, decode};

use crate::SimStageError;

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
}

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
        })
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
        self.sim.observe_as(reported, Some(&mut self.depth_noise))
    }

    fn publish(&self, obs: &Observation, out: &mut dyn Outbox) -> Result<(), StageError> {
        crate::sim_stage::publish_observation(
            obs,
            self.subtask_index,
            self.config.detections_channel,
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
        vec![CMD_VEL, GOAL]
    }

    fn outputs(&self) -> Vec<Channel> {
        vec![self.config.detections_channel, ODOMETRY, RGBD]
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
        ]
    }

    fn handle(&mut self, input: Input<'_>, _out: &mut dyn Outbox) -> Result<(), StageError> {
        let Input::Message { channel, bytes } = input else {
            return Ok(());
        };
        if channel == CMD_VEL {
            self.on_command(bytes)?;
        } else if channel == GOAL {
            let goal = decode::<Goal>(bytes).map_err(|e| StageError::bad_input(GOAL.name, e))?;
            self.subtask_index = goal.subtask_index;
        }
        Ok(())
    }

    fn tick(&mut self, now: Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        self.now = now;
        self.integrate(now);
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

    #[derive(Default)]
    struct Recorder {
        frames: usize,
        odometry: Vec<Odometry>,
        batches: Vec<u64>,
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
