//! [`Scorekeeper`]: the episode side of the simulator stages — the current episode, its
//! goal as the graph gets it, the scored subtasks, and the episodes after it. The
//! discrete simulator ([`crate::SimStage`]) and the robot-like one with episodes
//! ([`crate::RobotSimStage::with_episodes`]) keep score the same way: GOAT-Bench's rule
//! on the simulator's true pose (`cgfm_sim::metrics`), one `task/result` per subtask,
//! one JSON line per episode, the last episode's result file.

use std::path::PathBuf;

use cgfm_agent::GoalSpec as AgentGoal;
use cgfm_eval::report::{StopMiss, SubtaskOutcome};
use cgfm_eval::runner::{goal_for, goal_shapes, modality_of, stop_miss};
use cgfm_sim::episode::Episode;
use cgfm_sim::metrics::{SubtaskRecord, score_subtask};
use cgfm_sim::scene::Scene;
use cgfm_sim::{SimConfig, Simulator};
use cgfm_stage::{Outbox, StageError};
use cgfm_wire::task::{Goal, GoalSpec as WireGoal, StopMissRecord, SubtaskResult};

use cgfm_stages::files::{append_line, write_atomic};

use crate::{EpisodeResult, NextEpisode, SimStageError};

/// Where the scores go.
#[derive(Clone, Debug, Default)]
pub(crate) struct ScoreFiles {
    /// The last episode's result, written when it ends.
    pub result_path: Option<PathBuf>,
    /// One JSON line per finished episode.
    pub episodes_path: Option<PathBuf>,
}

/// What follows a subtask that ended.
pub(crate) enum AfterSubtask {
    /// The next subtask of the same episode: its goal is current.
    NextSubtask,
    /// The episode ended and the next one starts in this simulator (new house, its start
    /// pose, its first subtask running).
    NextEpisode(Box<Simulator>),
    /// The run is over.
    Finished,
}

/// How a subtask is budgeted, for its record.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Budget {
    /// Discrete actions: the simulator counts them against the step budget.
    Steps,
    /// Continuous motion: a time per subtask; `decisions` frames were decided on.
    Time { decisions: u32 },
}

/// The running episode and its score.
pub(crate) struct Scorekeeper {
    scene: Scene,
    episode: Episode,
    subtask: usize,
    goal: Option<(Goal, String)>,
    result: EpisodeResult,
    files: ScoreFiles,
    next_episode: Option<NextEpisode>,
    episodes_done: usize,
}

impl Scorekeeper {
    /// Starts `episode` in `sim` (its scene must be `scene`).
    pub fn start(
        sim: &mut Simulator,
        scene: Scene,
        episode: Episode,
        files: ScoreFiles,
    ) -> Result<Self, SimStageError> {
        sim.start_episode(episode.clone())?;
        let mut keeper = Self {
            result: new_result(&episode, sim),
            scene,
            episode,
            subtask: 0,
            goal: None,
            files,
            next_episode: None,
            episodes_done: 0,
        };
        keeper.goal = Some(keeper.make_goal(sim)?);
        Ok(keeper)
    }

    pub fn set_next_episodes(&mut self, next: NextEpisode) {
        self.next_episode = Some(next);
    }

    /// The current subtask's goal on the wire (`None` once the run is over).
    pub fn goal(&self) -> Option<&Goal> {
        self.goal.as_ref().map(|(goal, _)| goal)
    }

    pub fn subtask(&self) -> usize {
        self.subtask
    }

    pub fn result(&self) -> &EpisodeResult {
        &self.result
    }

    /// Adds the body's position to the current subtask's trajectory.
    pub fn record_position(&mut self, p: [f64; 2]) {
        if let Some(t) = self.result.trajectories.last_mut() {
            t.push(p);
        }
    }

    /// The goal of the current subtask in both forms (wire message, summary).
    fn make_goal(&self, sim: &Simulator) -> Result<(Goal, String), SimStageError> {
        let no_goal = SimStageError::NoGoal {
            subtask: self.subtask,
        };
        let sim_goal = sim.goal().ok_or(no_goal)?;
        let goal = goal_for(
            &self.scene,
            &self.episode,
            self.subtask,
            sim.config(),
            &sim_goal,
        )
        .ok_or(SimStageError::NoGoal {
            subtask: self.subtask,
        })?;
        let summary = goal.summary();
        let spec = match goal {
            AgentGoal::Category { category } => WireGoal::Category(category),
            AgentGoal::Language { description } => WireGoal::Language(description),
            AgentGoal::Image {
                detections,
                width_px,
                height_px,
            } => WireGoal::ImageDetections {
                detections,
                width_px,
                height_px,
            },
        };
        Ok((
            Goal {
                episode_id: self.episode.episode_id.clone(),
                subtask_index: self.subtask as u32,
                spec,
            },
            summary,
        ))
    }

    /// Scores the subtask `record` ended (`sim` stands where it ended, its next subtask
    /// already running if `more` is true), publishes its `task/result`, and moves on: to
    /// the next subtask, the next episode, or the end of the run.
    pub fn subtask_ended(
        &mut self,
        sim: &Simulator,
        record: &SubtaskRecord,
        more: bool,
        budget: Budget,
        out: &mut dyn Outbox,
    ) -> Result<AfterSubtask, StageError> {
        let pose = sim.pose();
        let score = score_subtask(record);
        let goal = self
            .goal
            .as_ref()
            .map(|(_, s)| s.clone())
            .unwrap_or_default();
        let outcome = SubtaskOutcome {
            episode_id: self.episode.episode_id.clone(),
            subtask_index: record.subtask_index,
            modality: modality_of(record.modality),
            goal,
            success: score.success,
            spl: score.spl,
            actions: match budget {
                Budget::Steps => record.steps,
                Budget::Time { decisions } => decisions,
            },
            path_m: record.path_length_m,
            shortest_m: record.shortest_path_m,
            end_reason: match (record.called_stop, budget) {
                (true, _) => "stopped",
                (false, Budget::Steps) => "step budget exhausted",
                (false, Budget::Time { .. }) => "time budget exhausted",
            }
            .to_owned(),
            // Explore / retrieve needs the agent's graph, which lives in another
            // process.
            kind: None,
            goal_rejected: None,
            stop_cell_viewpoint_m: None,
            // The agent's end reason lives in another process: every stop counts as a
            // claim here.
            stop_miss: stop_miss(
                &goal_shapes(&self.scene, &self.episode, record.subtask_index),
                record,
                score.success,
                true,
                [pose.x_m, pose.y_m],
            ),
        };
        out.message(&subtask_result(&outcome))?;
        tracing::info!(
            subtask = record.subtask_index,
            success = score.success,
            spl = score.spl,
            steps = outcome.actions,
            path_m = record.path_length_m,
            "subtask ended"
        );
        self.result.outcomes.push(outcome);
        if more {
            self.subtask += 1;
            self.goal = Some(self.make_goal(sim)?);
            self.result.trajectories.push(vec![[pose.x_m, pose.y_m]]);
            self.result
                .viewpoints
                .push(self.episode.viewpoints_m(self.subtask));
            return Ok(AfterSubtask::NextSubtask);
        }
        tracing::info!(episode = %self.result.episode_id, "episode finished");
        let finished = self.result.clone();
        if let Some(next) = self.next_episode(sim.config())? {
            return Ok(AfterSubtask::NextEpisode(next));
        }
        self.goal = None;
        if let Some(path) = &self.files.result_path {
            let text = serde_json::to_string_pretty(&finished).map_err(|e| StageError::Failed {
                stage: "sim".to_owned(),
                reason: format!("encoding the result: {e}"),
            })?;
            write_atomic(path, &text).map_err(SimStageError::from)?;
        }
        Ok(AfterSubtask::Finished)
    }

    /// Writes the finished episode's line and starts the next episode, if any.
    fn next_episode(
        &mut self,
        camera_of: &SimConfig,
    ) -> Result<Option<Box<Simulator>>, StageError> {
        self.episodes_done += 1;
        if let Some(path) = &self.files.episodes_path {
            let line = serde_json::to_string(&self.result).map_err(|e| StageError::Failed {
                stage: "sim".to_owned(),
                reason: format!("encoding the result: {e}"),
            })?;
            append_line(path, &line).map_err(SimStageError::from)?;
        }
        let Some(next) = self.next_episode.as_mut() else {
            return Ok(None);
        };
        let Some((scene, episode, mut sim_config)) = next(self.episodes_done)? else {
            return Ok(None);
        };
        // The camera stays the one the run was configured with.
        sim_config.camera = camera_of.camera;
        let mut sim = Simulator::new(scene.clone(), sim_config).map_err(SimStageError::from)?;
        sim.start_episode(episode.clone())
            .map_err(SimStageError::from)?;
        tracing::info!(episode = %episode.episode_id, "next episode");
        self.result = new_result(&episode, &sim);
        self.scene = scene;
        self.episode = episode;
        self.subtask = 0;
        self.goal = Some(self.make_goal(&sim)?);
        Ok(Some(Box::new(sim)))
    }
}

fn new_result(episode: &Episode, sim: &Simulator) -> EpisodeResult {
    EpisodeResult {
        episode_id: episode.episode_id.clone(),
        outcomes: Vec::new(),
        trajectories: vec![vec![[sim.pose().x_m, sim.pose().y_m]]],
        viewpoints: vec![episode.viewpoints_m(0)],
    }
}

/// A scored subtask as `task/result` carries it.
fn subtask_result(outcome: &SubtaskOutcome) -> SubtaskResult {
    SubtaskResult {
        episode_id: outcome.episode_id.clone(),
        subtask_index: outcome.subtask_index as u32,
        modality: outcome.modality.name().to_owned(),
        goal: outcome.goal.clone(),
        success: outcome.success,
        spl: outcome.spl,
        actions: outcome.actions,
        path_m: outcome.path_m,
        shortest_m: outcome.shortest_m,
        end_reason: outcome.end_reason.clone(),
        stop_miss: outcome.stop_miss.map(|m| match m {
            StopMiss::BesideGoal { viewpoint_m } => StopMissRecord {
                beside_goal: true,
                viewpoint_m,
            },
            StopMiss::WrongObject { viewpoint_m } => StopMissRecord {
                beside_goal: false,
                viewpoint_m,
            },
        }),
    }
}
