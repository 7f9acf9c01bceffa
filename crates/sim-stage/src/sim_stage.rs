//! [`SimStage`]: the simulator as the graph's robot — in lock-step (the next frame only
//! after the action for the current one) or free-running (a frame every tick, the newest
//! action applied) — for one episode or several back to back (a new building each, frame
//! numbers continuing).

use std::path::PathBuf;
use std::time::Duration;

use cgfm_eval::report::SubtaskOutcome;
use cgfm_sim::episode::Episode;
use cgfm_sim::scene::Scene;
use cgfm_sim::{Observation, SimConfig, Simulator, StepEvent};
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::nav::{ACTION, Action, NavAction};
use cgfm_wire::perception::{DETECTIONS, DetectionBatch};
use cgfm_wire::sensor::{MAX_HEIGHT, MAX_WIDTH, ODOMETRY, Odometry, RGBD};
use cgfm_wire::sim::{SimTruth, TRUTH};
use cgfm_wire::task::{GOAL, RESULT};
use cgfm_wire::{Channel, decode};
use serde::{Deserialize, Serialize};

use crate::SimStageError;
use crate::scoring::{AfterSubtask, Budget, ScoreFiles, Scorekeeper};
use crate::truth::{TruthSource, new_source_id, truth_of};

/// How the simulator stage runs.
#[derive(Clone, Debug)]
pub struct SimStageConfig {
    /// Publish the current goal and frame again if no action for it came this long
    /// (stages that joined late, or a restarted planner, then still get them).
    pub resend_after: Duration,
    /// Where the episode's result is written when its last subtask ends (with several
    /// episodes: the last one's; every episode is also appended to `episodes_path`).
    pub result_path: Option<PathBuf>,
    /// One JSON line per finished episode.
    pub episodes_path: Option<PathBuf>,
    /// Free-running: render a frame every tick (the camera rate) and apply the newest
    /// action that arrived since the last one.
    pub free_running: bool,
    /// Where the simulated detector's batches go: `perception/detections` (mapping reads
    /// them), or `perception/raw_detections` for a stage in between (docs/python.md).
    pub detections_channel: Channel,
    /// Publish each frame's instance labels on `sim/truth` instead of detections: a
    /// perception stage runs the detector (`cgfm-perception --sim-truth`, the demo
    /// graph). `detections_channel` is then unused.
    pub truth: bool,
}

/// The next episode after `index` episodes ran: scene, episode and simulator settings,
/// or `None` when the run is over.
pub type NextEpisode =
    Box<dyn FnMut(usize) -> Result<Option<(Scene, Episode, SimConfig)>, SimStageError> + Send>;

impl Default for SimStageConfig {
    fn default() -> Self {
        Self {
            resend_after: Duration::from_millis(1000),
            result_path: None,
            episodes_path: None,
            free_running: false,
            detections_channel: DETECTIONS,
            truth: false,
        }
    }
}

/// The scored episode, as the simulator stage writes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub episode_id: String,
    pub outcomes: Vec<SubtaskOutcome>,
    /// Robot positions per subtask (for pictures), world frame, metres.
    pub trajectories: Vec<Vec<[f64; 2]>>,
    /// Goal viewpoints per subtask (ground truth, for pictures only).
    pub viewpoints: Vec<Vec<[f64; 2]>>,
}

/// The simulator stage: `nav/action` in; `task/goal`, `task/result`,
/// `perception/detections`, `sensor/odometry`, `sensor/rgbd` out.
pub struct SimStage {
    sim: Simulator,
    score: Scorekeeper,
    config: SimStageConfig,
    /// The frame waiting for its action, and its labels when they are published.
    pending: Option<Observation>,
    pending_truth: Option<SimTruth>,
    /// Names this simulator process in `sim/truth` (its detector streams are its own).
    source_id: u64,
    last_sent: Duration,
    now: Duration,
    started: bool,
    finished: bool,
    /// Added to the simulator's frame numbers: frames count on across episodes.
    frame_offset: u64,
    /// Free-running: the newest action not applied yet, and the frame of the last one
    /// applied.
    latest_action: Option<NavAction>,
    acted_frame: Option<u64>,
}

impl SimStage {
    pub fn new(
        scene: Scene,
        episode: Episode,
        sim_config: SimConfig,
        config: SimStageConfig,
    ) -> Result<Self, SimStageError> {
        let camera = sim_config.camera;
        if camera.width > MAX_WIDTH || camera.height > MAX_HEIGHT {
            return Err(SimStageError::Episode(format!(
                "camera {}x{} exceeds the frame layout's {MAX_WIDTH}x{MAX_HEIGHT}",
                camera.width, camera.height
            )));
        }
        let mut sim = Simulator::new(scene.clone(), sim_config)?;
        sim.set_detecting(!config.truth);
        let files = ScoreFiles {
            result_path: config.result_path.clone(),
            episodes_path: config.episodes_path.clone(),
        };
        let score = Scorekeeper::start(&mut sim, scene, episode, files)?;
        Ok(Self {
            sim,
            score,
            config,
            pending: None,
            pending_truth: None,
            source_id: new_source_id(),
            last_sent: Duration::ZERO,
            now: Duration::ZERO,
            started: false,
            finished: false,
            frame_offset: 0,
            latest_action: None,
            acted_frame: None,
        })
    }

    /// Runs further episodes after this one, as `next` provides them.
    pub fn with_next_episodes(mut self, next: NextEpisode) -> Self {
        self.score.set_next_episodes(next);
        self
    }

    /// The simulator's observation with frame numbers continuing across episodes (and
    /// its labels, when they are published).
    fn observe(&mut self) -> Observation {
        let mut obs = self.sim.observe();
        obs.frame_seq += self.frame_offset;
        self.pending_truth = self.config.truth.then(|| {
            let source = TruthSource {
                source_id: self.source_id,
                episode_id: &self.score.result().episode_id,
                episode_first_seq: self.frame_offset,
            };
            truth_of(&self.sim, source, obs.frame_seq)
        });
        obs
    }

    /// Whether the last subtask has ended.
    pub fn finished(&self) -> bool {
        self.finished
    }

    pub fn result(&self) -> &EpisodeResult {
        self.score.result()
    }

    /// Publishes the current goal and the frame waiting for its action.
    fn send(&mut self, out: &mut dyn Outbox) -> Result<(), StageError> {
        self.last_sent = self.now;
        if let Some(goal) = self.score.goal() {
            out.message(goal)?;
        }
        let Some(obs) = &self.pending else {
            return Ok(());
        };
        let detections = match &self.pending_truth {
            Some(truth) => Detections::Truth(truth),
            None => Detections::Batch(self.config.detections_channel),
        };
        publish_observation(obs, self.score.subtask() as u32, detections, out)
    }

    fn on_action(&mut self, action: &NavAction, out: &mut dyn Outbox) -> Result<(), StageError> {
        if self.config.free_running {
            // Applied at the next tick; only the newest counts.
            if self
                .latest_action
                .is_none_or(|a| action.frame_seq >= a.frame_seq)
            {
                self.latest_action = Some(*action);
            }
            return Ok(());
        }
        match &self.pending {
            Some(obs) if obs.frame_seq == action.frame_seq => {}
            // A repeated action for a frame already acted on.
            _ => return Ok(()),
        }
        self.pending = None;
        self.apply(action, out)
    }

    fn apply(&mut self, action: &NavAction, out: &mut dyn Outbox) -> Result<(), StageError> {
        let sim_action = match action.action {
            Action::MoveForward => cgfm_sim::body::Action::MoveForward,
            Action::TurnLeft => cgfm_sim::body::Action::TurnLeft,
            Action::TurnRight => cgfm_sim::body::Action::TurnRight,
            Action::Stop => cgfm_sim::body::Action::Stop,
        };
        let event = self.sim.act(sim_action).map_err(SimStageError::from)?;
        let pose = self.sim.pose();
        self.score.record_position([pose.x_m, pose.y_m]);
        if let StepEvent::SubtaskEnded { record, next_goal } = event {
            match self.score.subtask_ended(
                &self.sim,
                &record,
                next_goal.is_some(),
                Budget::Steps,
                out,
            )? {
                AfterSubtask::NextSubtask => {}
                AfterSubtask::NextEpisode(sim) => {
                    // The new scene numbers its frames from 1: continue after the last
                    // one published.
                    self.frame_offset += self.sim.frame_seq();
                    self.sim = *sim;
                    self.sim.set_detecting(!self.config.truth);
                }
                AfterSubtask::Finished => {
                    self.finished = true;
                    return Ok(());
                }
            }
        }
        if self.config.free_running {
            // The next frame comes with the next tick.
            return Ok(());
        }
        self.pending = Some(self.observe());
        self.send(out)
    }
}

impl Stage for SimStage {
    fn inputs(&self) -> Vec<Channel> {
        vec![ACTION]
    }

    fn outputs(&self) -> Vec<Channel> {
        let detections = if self.config.truth {
            TRUTH
        } else {
            self.config.detections_channel
        };
        vec![GOAL, RESULT, detections, ODOMETRY, RGBD]
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        let Input::Message { channel, bytes } = input else {
            return Ok(());
        };
        if channel != ACTION || self.finished {
            return Ok(());
        }
        match decode::<NavAction>(bytes) {
            Ok(action) => self.on_action(&action, out),
            Err(error) => {
                tracing::warn!("dropping an undecodable nav/action: {error}");
                Ok(())
            }
        }
    }

    fn tick(&mut self, now: Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        self.now = now;
        if self.finished {
            return Ok(());
        }
        if !self.started {
            // Same order as the in-process runner: goal first, then the first frame.
            self.started = true;
            self.pending = Some(self.observe());
            return self.send(out);
        }
        if self.config.free_running {
            // The camera's rate: a frame every tick, after the newest action.
            if let Some(action) = self.latest_action.take()
                && self.acted_frame.is_none_or(|f| action.frame_seq > f)
            {
                self.acted_frame = Some(action.frame_seq);
                self.apply(&action, out)?;
                if self.finished {
                    return Ok(());
                }
            }
            self.pending = Some(self.observe());
            return self.send(out);
        }
        if now.saturating_sub(self.last_sent) >= self.config.resend_after {
            self.send(out)?;
        }
        Ok(())
    }

    fn peer_restarted(&mut self, _peer: &str, out: &mut dyn Outbox) -> Result<(), StageError> {
        if self.started && !self.finished {
            self.send(out)?;
        }
        Ok(())
    }
}

/// What goes out with a frame for perception.
pub(crate) enum Detections<'a> {
    /// The simulated detector's batch, on this channel.
    Batch(Channel),
    /// The frame's labels on `sim/truth`, for a perception stage to detect on.
    Truth(&'a SimTruth),
}

/// Publishes one observation as the graph expects it, in this order: the simulated
/// detector's batch (or the labels it needs), the odometry, the frame — one sequence
/// number and one stamp for all three. The episode simulator and the robot-like mode
/// share it.
pub(crate) fn publish_observation(
    obs: &Observation,
    subtask_index: u32,
    detections: Detections<'_>,
    out: &mut dyn Outbox,
) -> Result<(), StageError> {
    let stamp_ns = cgfm_stage::monotonic_now_ns();
    match detections {
        Detections::Truth(truth) => out.message(truth)?,
        Detections::Batch(channel) => {
            let batch = DetectionBatch {
                frame_seq: obs.frame_seq,
                stamp_ns,
                detections: obs.detections.clone(),
            };
            if channel == DETECTIONS {
                out.message(&batch)?;
            } else {
                let bytes = cgfm_wire::encode(&batch).map_err(|e| StageError::Failed {
                    stage: String::new(),
                    reason: format!("encoding for {}: {e}", channel.name),
                })?;
                out.bytes(channel, &bytes)?;
            }
        }
    }
    out.message(&Odometry {
        frame_seq: obs.frame_seq,
        subtask_index,
        x_m: obs.pose.x_m,
        y_m: obs.pose.y_m,
        yaw_rad: obs.pose.yaw_rad,
    })?;
    out.frame(&mut |frame| {
        let h = &mut frame.header;
        h.seq = obs.frame_seq;
        // The clock every stage measures end-to-end latency against; no stage's
        // decisions read it, so lock-step results stay reproducible.
        h.stamp_ns = stamp_ns;
        h.set_t_world_camera(&obs.t_world_camera);
        h.set_pinhole_intrinsics(&obs.intrinsics);
        // The size of the pixels copied below, whatever the intrinsics say.
        h.width = obs.image.width;
        h.height = obs.image.height;
        frame.rgb_used_mut().copy_from_slice(&obs.image.rgb);
        frame.depth_used_m_mut().copy_from_slice(&obs.image.depth_m);
        frame.seal();
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgfm_wire::map::OccupancyGrid;
    use cgfm_wire::sensor::RgbdFrame;

    /// Records what was published (frames are counted, not written: no 2 MiB buffer).
    #[derive(Default)]
    struct Recorder {
        frames: usize,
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
            Ok(())
        }
    }

    impl Recorder {
        fn odometry(&self) -> Vec<Odometry> {
            self.messages
                .iter()
                .filter(|(c, _)| *c == ODOMETRY)
                .map(|(_, b)| decode::<Odometry>(b).expect("odometry decodes"))
                .collect()
        }
    }

    fn action_bytes(frame_seq: u64, action: Action) -> Vec<u8> {
        cgfm_wire::encode(&NavAction {
            seq: frame_seq + 1,
            frame_seq,
            action,
        })
        .expect("encode")
    }

    #[test]
    fn steps_only_on_the_action_for_the_waiting_frame_and_resends_when_stalled() {
        let demo = crate::demo_episode(1, (1, 1), 5).expect("episode");
        let mut stage = SimStage::new(
            demo.scene,
            demo.episode,
            demo.run.sim,
            SimStageConfig::default(),
        )
        .expect("stage");
        let mut out = Recorder::default();
        stage.tick(Duration::ZERO, &mut out).expect("tick");
        assert_eq!(out.frames, 1);
        let channels: Vec<&str> = out.messages.iter().map(|(c, _)| c.name).collect();
        assert_eq!(
            channels,
            vec!["task/goal", "perception/detections", "sensor/odometry"]
        );
        let first = out.odometry()[0];

        // An action for another frame, and garbage, change nothing.
        for bytes in [
            action_bytes(first.frame_seq + 7, Action::TurnLeft),
            vec![1, 2, 3],
        ] {
            stage
                .handle(
                    Input::Message {
                        channel: ACTION,
                        bytes: &bytes,
                    },
                    &mut out,
                )
                .expect("handled");
        }
        assert_eq!(out.frames, 1);

        let turn = action_bytes(first.frame_seq, Action::TurnLeft);
        for _ in 0..2 {
            stage
                .handle(
                    Input::Message {
                        channel: ACTION,
                        bytes: &turn,
                    },
                    &mut out,
                )
                .expect("handled");
        }
        assert_eq!(out.frames, 2, "a repeated action is applied once");
        let second = out.odometry()[1];
        assert_eq!(second.frame_seq, first.frame_seq + 1);
        assert!(
            (second.yaw_rad - first.yaw_rad).abs() > 0.1,
            "the turn was applied"
        );

        stage
            .tick(Duration::from_millis(500), &mut out)
            .expect("tick");
        assert_eq!(out.frames, 2);
        stage
            .tick(Duration::from_millis(1600), &mut out)
            .expect("tick");
        assert_eq!(out.frames, 3, "stalled: the waiting frame is sent again");
        assert_eq!(out.odometry()[2], second);
    }

    #[test]
    fn frame_numbers_continue_without_a_gap_into_the_next_episode() {
        let demo = crate::demo_episode(1, (1, 1), 5).expect("episode");
        let next = crate::demo_episode_at(1, 1, (1, 1), 5).expect("second episode");
        let mut handed = Some((next.scene, next.episode, next.run.sim));
        let config = SimStageConfig {
            truth: true,
            ..SimStageConfig::default()
        };
        let mut stage = SimStage::new(demo.scene, demo.episode, demo.run.sim, config)
            .expect("stage")
            .with_next_episodes(Box::new(move |_| Ok(handed.take())));
        let mut out = Recorder::default();
        stage.tick(Duration::ZERO, &mut out).expect("tick");
        let truths = |out: &Recorder| -> Vec<SimTruth> {
            out.messages
                .iter()
                .filter(|(c, _)| *c == TRUTH)
                .map(|(_, b)| decode::<SimTruth>(b).expect("truth decodes"))
                .collect()
        };
        // Two turns, then Stop: the one-subtask episode ends and the next begins.
        for action in [Action::TurnLeft, Action::TurnLeft, Action::Stop] {
            let seq = out.odometry().last().expect("a frame").frame_seq;
            stage
                .handle(
                    Input::Message {
                        channel: ACTION,
                        bytes: &action_bytes(seq, action),
                    },
                    &mut out,
                )
                .expect("handled");
        }
        let seqs: Vec<u64> = out.odometry().iter().map(|o| o.frame_seq).collect();
        assert_eq!(seqs, vec![1, 2, 3, 4], "one frame number after another");
        let t = truths(&out);
        assert!(
            out.messages.iter().all(|(c, _)| *c != DETECTIONS),
            "truth mode publishes no detections"
        );
        assert_eq!(t.len(), 4);
        assert_eq!(t[2].episode_first_seq, 0);
        assert_eq!(
            t[3].episode_first_seq, 3,
            "the second episode starts after frame 3"
        );
        assert_eq!(t[3].scene_frame_seq, 1, "its scene's first frame");
        assert_ne!(t[2].episode_id, t[3].episode_id);
        assert_eq!(t[2].source_id, t[3].source_id);
    }
}
