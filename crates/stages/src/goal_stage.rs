//! [`GoalStage`]: operator goals on a robot (docs/robot.md, goals).
//!
//! Serves `task/command` (submit, cancel). In: `nav/destination`, `reason/verdict`. Out:
//! `task/goal`, `task/status`. Goals queue; the head of the queue is published on
//! `task/goal` as the next subtask of one lifelong episode, so the scene graph persists
//! across goals (paper §II-A). A goal ends when reasoning orders Stop for its subtask:
//! succeeded when a verification of that frame said yes (paper §II-C4), failed otherwise
//! (nothing left to explore), or failed when its time budget runs out.

use std::collections::VecDeque;
use std::time::Duration;

use cgfm_core::VerificationOutcome;
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::Channel;
use cgfm_wire::nav::{Action, DESTINATION, NavDestination, NavOrder};
use cgfm_wire::reason::{VERDICT, Verdict};
use cgfm_wire::task::{
    COMMAND_SERVICE, GOAL, Goal, GoalCommand, GoalReply, GoalSpec, GoalState, GoalStatus, STATUS,
};

use crate::frames::decode_input;

/// A Stop without its frame's verdict is judged after this long (the verdict travels on
/// another channel and may come second, or be lost with a restarting peer).
const VERDICT_GRACE: Duration = Duration::from_millis(1000);

/// How the goal stage runs.
#[derive(Clone, Debug)]
pub struct GoalStageConfig {
    /// The lifelong episode every operator goal belongs to.
    pub episode_id: String,
    /// A goal still active after this long fails.
    pub time_budget: Duration,
    /// Goals queued at most (active one excluded); more are rejected.
    pub max_queued: usize,
}

impl Default for GoalStageConfig {
    fn default() -> Self {
        Self {
            episode_id: "operator".to_owned(),
            time_budget: Duration::from_secs(600),
            max_queued: 32,
        }
    }
}

struct QueuedGoal {
    goal_id: u64,
    subtask_index: u32,
    spec: GoalSpec,
}

struct ActiveGoal {
    goal: QueuedGoal,
    started: Duration,
    /// A verification of this subtask said yes on this frame.
    verified_frames: Vec<u64>,
    /// Reasoning ordered Stop on this frame, at this time.
    stopped: Option<(u64, Duration)>,
}

/// The goal stage.
pub struct GoalStage {
    config: GoalStageConfig,
    queue: VecDeque<QueuedGoal>,
    active: Option<ActiveGoal>,
    next_goal_id: u64,
    next_subtask: u32,
    now: Duration,
    /// Transitions decided in `serve` (which has no outbox), published at the next tick.
    unsent: Vec<GoalStatus>,
    /// The active goal must be published on `task/goal`.
    announce: bool,
    finished: u64,
}

impl GoalStage {
    pub fn new(config: GoalStageConfig) -> Self {
        Self {
            config,
            queue: VecDeque::new(),
            active: None,
            next_goal_id: 1,
            next_subtask: 0,
            now: Duration::ZERO,
            unsent: Vec::new(),
            announce: false,
            finished: 0,
        }
    }

    /// Applies one operator command; the reply goes back to the operator.
    pub fn command(&mut self, command: GoalCommand) -> GoalReply {
        match command {
            GoalCommand::Submit(spec) => self.submit(spec),
            GoalCommand::Cancel(goal_id) => self.cancel(goal_id),
        }
    }

    fn submit(&mut self, spec: GoalSpec) -> GoalReply {
        if let Err(error) = spec.validate() {
            return GoalReply::Rejected {
                reason: error.to_string(),
            };
        }
        if self.queue.len() >= self.config.max_queued {
            return GoalReply::Rejected {
                reason: format!(
                    "{} goals are queued already (the most allowed)",
                    self.queue.len()
                ),
            };
        }
        let goal = QueuedGoal {
            goal_id: self.next_goal_id,
            subtask_index: self.next_subtask,
            spec,
        };
        self.next_goal_id += 1;
        self.next_subtask += 1;
        let ahead = self.queue.len() as u32 + u32::from(self.active.is_some());
        self.unsent
            .push(status(&goal, GoalState::Accepted, describe(&goal.spec)));
        let goal_id = goal.goal_id;
        self.queue.push_back(goal);
        self.start_next();
        GoalReply::Accepted { goal_id, ahead }
    }

    fn cancel(&mut self, goal_id: Option<u64>) -> GoalReply {
        let active_id = self.active.as_ref().map(|a| a.goal.goal_id);
        let target = goal_id.or(active_id);
        let Some(target) = target else {
            return GoalReply::Rejected {
                reason: "no goal is active".to_owned(),
            };
        };
        if active_id == Some(target) {
            self.finish(GoalState::Cancelled, "cancelled by the operator".to_owned());
            return GoalReply::Cancelled {
                goal_ids: vec![target],
            };
        }
        match self.queue.iter().position(|g| g.goal_id == target) {
            Some(at) => {
                if let Some(goal) = self.queue.remove(at) {
                    self.unsent.push(status(
                        &goal,
                        GoalState::Cancelled,
                        "cancelled by the operator before it started".to_owned(),
                    ));
                }
                GoalReply::Cancelled {
                    goal_ids: vec![target],
                }
            }
            None => GoalReply::Rejected {
                reason: format!("goal {target} is neither active nor queued"),
            },
        }
    }

    /// Ends the active goal in `state` and starts the next one.
    fn finish(&mut self, state: GoalState, detail: String) {
        if let Some(active) = self.active.take() {
            self.unsent.push(status(&active.goal, state, detail));
            self.finished += 1;
        }
        self.start_next();
    }

    fn start_next(&mut self) {
        if self.active.is_some() {
            return;
        }
        let Some(goal) = self.queue.pop_front() else {
            return;
        };
        self.unsent
            .push(status(&goal, GoalState::Active, describe(&goal.spec)));
        self.active = Some(ActiveGoal {
            goal,
            started: self.now,
            verified_frames: Vec::new(),
            stopped: None,
        });
        self.announce = true;
    }

    fn on_order(&mut self, order: &NavDestination) {
        let Some(active) = self.active.as_mut() else {
            return;
        };
        if order.subtask_index == active.goal.subtask_index
            && order.order == NavOrder::Act(Action::Stop)
            && active.stopped.is_none()
        {
            active.stopped = Some((order.frame_seq, self.now));
        }
    }

    fn on_verdict(&mut self, verdict: &Verdict) {
        let Some(active) = self.active.as_mut() else {
            return;
        };
        if verdict.subtask_index == active.goal.subtask_index
            && verdict
                .records
                .iter()
                .any(|r| r.feedback.outcome == VerificationOutcome::Yes)
        {
            active.verified_frames.push(verdict.frame_seq);
        }
    }

    /// Judges a stopped goal once its frame's verdict is in (or the grace ran out), and an
    /// active one whose time budget ran out.
    fn judge(&mut self) {
        let Some(active) = self.active.as_ref() else {
            return;
        };
        if let Some((frame_seq, at)) = active.stopped {
            let verified = active.verified_frames.contains(&frame_seq);
            if verified {
                self.finish(
                    GoalState::Succeeded,
                    format!("verified on frame {frame_seq}"),
                );
            } else if self.now.saturating_sub(at) >= VERDICT_GRACE {
                self.finish(
                    GoalState::Failed,
                    "reasoning stopped without a verified target (nothing left to explore)"
                        .to_owned(),
                );
            }
        } else if self.now.saturating_sub(active.started) >= self.config.time_budget {
            let budget = self.config.time_budget.as_secs_f64();
            self.finish(
                GoalState::Failed,
                format!("not found within its time budget of {budget:.0} s"),
            );
        }
    }

    fn flush(&mut self, out: &mut dyn Outbox) -> Result<(), StageError> {
        if self.announce
            && let Some(active) = &self.active
        {
            out.message(&Goal {
                episode_id: self.config.episode_id.clone(),
                subtask_index: active.goal.subtask_index,
                spec: active.goal.spec.clone(),
            })?;
            self.announce = false;
        }
        for status in std::mem::take(&mut self.unsent) {
            tracing::info!(
                goal = status.goal_id,
                state = ?status.state,
                "{}",
                status.detail
            );
            out.message(&status)?;
        }
        Ok(())
    }
}

fn status(goal: &QueuedGoal, state: GoalState, detail: String) -> GoalStatus {
    GoalStatus {
        state,
        goal_id: goal.goal_id,
        subtask_index: goal.subtask_index,
        detail,
    }
}

fn describe(spec: &GoalSpec) -> String {
    match spec {
        GoalSpec::Category(c) => format!("category `{c}`"),
        GoalSpec::Language(d) => format!("description `{d}`"),
        GoalSpec::Image(crop) => format!("image {}x{} px", crop.width, crop.height),
        GoalSpec::ImageDetections {
            width_px,
            height_px,
            ..
        } => format!("image detections {width_px}x{height_px} px"),
    }
}

impl Stage for GoalStage {
    fn inputs(&self) -> Vec<Channel> {
        vec![DESTINATION, VERDICT]
    }

    fn outputs(&self) -> Vec<Channel> {
        vec![GOAL, STATUS]
    }

    fn services(&self) -> Vec<&'static str> {
        vec![COMMAND_SERVICE]
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("goals_queued", self.queue.len() as f64),
            ("goal_active", f64::from(u8::from(self.active.is_some()))),
            ("goals_finished", self.finished as f64),
        ]
    }

    fn serve(&mut self, service: &str, request: &[u8]) -> Result<Vec<u8>, StageError> {
        let command = cgfm_wire::decode::<GoalCommand>(request)
            .map_err(|e| StageError::bad_input(service, e))?;
        let reply = self.command(command);
        cgfm_wire::encode(&reply).map_err(|e| StageError::Failed {
            stage: "goals".to_owned(),
            reason: format!("encoding the reply: {e}"),
        })
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        if let Input::Message { channel, bytes } = input {
            if channel == DESTINATION {
                self.on_order(&decode_input::<NavDestination>(DESTINATION, bytes)?);
            } else if channel == VERDICT {
                self.on_verdict(&decode_input::<Verdict>(VERDICT, bytes)?);
            }
        }
        self.judge();
        self.flush(out)
    }

    fn tick(&mut self, now: Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        self.now = now;
        self.judge();
        self.flush(out)
    }

    fn peer_restarted(&mut self, _peer: &str, _out: &mut dyn Outbox) -> Result<(), StageError> {
        // A restarted mapping, field or reasoning lost the goal: send it again.
        self.announce = self.active.is_some();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recorder::Recorder as MemoryOutbox;
    use cgfm_core::graph::{GoalId, NodeId, VerdictRecord, ViewFeedback};

    fn stop(subtask_index: u32, frame_seq: u64) -> NavDestination {
        NavDestination {
            frame_seq,
            stamp_ns: 0,
            attempt: 0,
            subtask_index,
            order: NavOrder::Act(Action::Stop),
        }
    }

    fn yes(subtask_index: u32, frame_seq: u64) -> Verdict {
        Verdict {
            frame_seq,
            subtask_index,
            records: vec![VerdictRecord {
                node: NodeId(1),
                goal: GoalId(u64::from(subtask_index)),
                feedback: ViewFeedback {
                    pose_m_rad: [0.0; 3],
                    outcome: VerificationOutcome::Yes,
                    note: "a sofa".into(),
                },
            }],
        }
    }

    fn statuses(out: &MemoryOutbox) -> Vec<(u64, GoalState)> {
        out.decoded::<GoalStatus>()
            .into_iter()
            .map(|s| (s.goal_id, s.state))
            .collect()
    }

    #[test]
    fn goals_queue_and_walk_their_lifecycle() {
        let mut stage = GoalStage::new(GoalStageConfig::default());
        let mut out = MemoryOutbox::default();
        let first = stage.command(GoalCommand::Submit(GoalSpec::Category("sofa".into())));
        let second = stage.command(GoalCommand::Submit(GoalSpec::Language("a red mug".into())));
        assert_eq!(
            first,
            GoalReply::Accepted {
                goal_id: 1,
                ahead: 0
            }
        );
        assert_eq!(
            second,
            GoalReply::Accepted {
                goal_id: 2,
                ahead: 1
            }
        );
        stage.tick(Duration::from_millis(100), &mut out).unwrap();
        let goals = out.decoded::<Goal>();
        assert_eq!(goals.len(), 1, "only the head of the queue is pursued");
        assert_eq!(goals[0].subtask_index, 0);

        // Stop with a yes verdict on the same frame: succeeded; the next goal starts in the
        // same episode (the scene graph persists).
        stage.on_order(&stop(0, 40));
        stage.on_verdict(&yes(0, 40));
        stage.tick(Duration::from_millis(200), &mut out).unwrap();
        let goals = out.decoded::<Goal>();
        assert_eq!(goals.len(), 2);
        assert_eq!(goals[1].subtask_index, 1);
        assert_eq!(goals[1].episode_id, goals[0].episode_id);

        // A Stop with no verification fails after the grace.
        stage.on_order(&stop(1, 90));
        stage.tick(Duration::from_millis(300), &mut out).unwrap();
        assert!(stage.active.is_some(), "still waiting for the verdict");
        stage.tick(Duration::from_millis(1400), &mut out).unwrap();
        assert_eq!(
            statuses(&out),
            vec![
                (1, GoalState::Accepted),
                (1, GoalState::Active),
                (2, GoalState::Accepted),
                (1, GoalState::Succeeded),
                (2, GoalState::Active),
                (2, GoalState::Failed),
            ]
        );
    }

    #[test]
    fn cancel_ends_the_active_or_a_queued_goal_and_bad_goals_are_rejected() {
        let mut stage = GoalStage::new(GoalStageConfig::default());
        let mut out = MemoryOutbox::default();
        assert!(matches!(
            stage.command(GoalCommand::Cancel(None)),
            GoalReply::Rejected { .. }
        ));
        let GoalReply::Rejected { reason } =
            stage.command(GoalCommand::Submit(GoalSpec::Category(" ".into())))
        else {
            panic!("an empty goal is rejected");
        };
        assert!(reason.contains("empty"), "{reason}");
        stage.command(GoalCommand::Submit(GoalSpec::Category("bed".into())));
        stage.command(GoalCommand::Submit(GoalSpec::Category("tv".into())));
        assert_eq!(
            stage.command(GoalCommand::Cancel(Some(2))),
            GoalReply::Cancelled { goal_ids: vec![2] }
        );
        assert_eq!(
            stage.command(GoalCommand::Cancel(None)),
            GoalReply::Cancelled { goal_ids: vec![1] }
        );
        stage.tick(Duration::from_millis(100), &mut out).unwrap();
        let states = statuses(&out);
        assert!(states.contains(&(2, GoalState::Cancelled)));
        assert!(states.contains(&(1, GoalState::Cancelled)));
        assert!(stage.active.is_none() && stage.queue.is_empty());
    }

    #[test]
    fn a_goal_past_its_time_budget_fails() {
        let mut stage = GoalStage::new(GoalStageConfig {
            time_budget: Duration::from_secs(5),
            ..GoalStageConfig::default()
        });
        let mut out = MemoryOutbox::default();
        stage.command(GoalCommand::Submit(GoalSpec::Category("bed".into())));
        stage.tick(Duration::from_secs(4), &mut out).unwrap();
        assert!(stage.active.is_some());
        stage.tick(Duration::from_secs(6), &mut out).unwrap();
        assert_eq!(statuses(&out).last(), Some(&(1, GoalState::Failed)));
    }
}
