//! [`FieldStage`]: the semantic-frontier field of the current goal (docs/design.md,
//! `field`).
//!
//! In: `map/occupancy`, `graph/delta`, `task/goal`, `task/goal_query` (reasoning embeds
//! the goal: this stage loads no text model), `sensor/odometry`. Out:
//! `field/frontiers`. Keeps a graph replica (resynchronised from mapping's snapshot on a
//! gap or a mapping restart) and a [`FieldTracker`] updated locally per delta batch, and
//! publishes, for each frame it processed, the whole semantic-frontier field: S on the
//! frame's grid with its peak, and the frame's frontiers C_t reachable from the frame's
//! pose with their scores U_t (the navigator's own [`scored_frontiers`], so reasoning
//! explores exactly as the in-process agent does). A restarted field stage rebuilds its
//! field on the first frame; the values are the same as if it had never stopped (local
//! updates equal a rebuild).

use cgfm_agent::AgentConfig;
use cgfm_agent::field_tracker::FieldTracker;
use cgfm_agent::mapping::traversable;
use cgfm_agent::navigator::{robot_distance, scored_frontiers};
use cgfm_core::field::SemanticField;
use cgfm_core::grid::{CellRect, OccupancyGrid};
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::Channel;
use cgfm_wire::field::{FIELD, FieldFrame};
use cgfm_wire::graph::{DELTA, GraphDeltaBatch, SNAPSHOT_SERVICE};
use cgfm_wire::map::OCCUPANCY;
use cgfm_wire::sensor::{ODOMETRY, Odometry};
use cgfm_wire::task::{GOAL, GOAL_QUERY, Goal, GoalQueryMessage};

use crate::frames::{FrameQueue, decode_grid, decode_input, pose_of};
use crate::latency::LatencyWindow;
use crate::replica::{GraphReplica, Received};

/// The field stage.
pub struct FieldStage {
    /// The mask, the robot's snap radii, frontier extraction and scoring: the
    /// navigator's settings, so the frontiers are the ones it would compute.
    config: AgentConfig,
    tracker: FieldTracker,
    replica: GraphReplica,
    goal: Option<Goal>,
    /// Reasoning's query for the current goal (`task/goal_query`).
    query: Option<GoalQueryMessage>,
    /// Episode and subtask the tracker holds the goal of.
    active: Option<(String, u32)>,
    grids: FrameQueue<OccupancyGrid>,
    batches: FrameQueue<GraphDeltaBatch>,
    odometry: FrameQueue<Odometry>,
    last: Option<FieldFrame>,
    published: u64,
    /// Batches superseded by a newer one before their field was computed.
    skipped_batches: u64,
    latency: LatencyWindow,
    /// Cells changed (and growth) by batches applied since the last field.
    pending_changed: CellRect,
    pending_grew: bool,
}

impl FieldStage {
    pub fn new(config: AgentConfig) -> Self {
        Self {
            tracker: FieldTracker::new(config.field.clone()),
            config,
            replica: GraphReplica::new(),
            goal: None,
            query: None,
            active: None,
            grids: FrameQueue::new(4),
            batches: FrameQueue::new(64),
            odometry: FrameQueue::new(64),
            last: None,
            published: 0,
            skipped_batches: 0,
            latency: LatencyWindow::default(),
            pending_changed: CellRect::EMPTY,
            pending_grew: false,
        }
    }

    /// Processes every frame whose batch and grid are both here, oldest first.
    fn try_publish(&mut self, out: &mut dyn Outbox) -> Result<(), StageError> {
        while let Some(seq) = self.next_ready() {
            // Older batches waiting behind the newest are superseded (free-running): their
            // deltas and changed cells are in the replica and the pending change already.
            self.skipped_batches += self.batches.len().saturating_sub(1) as u64;
            let (Some(batch), Some(grid)) = (self.batches.take(seq), self.grids.take(seq)) else {
                return Ok(());
            };
            let Some(odometry) = self.odometry.take(seq) else {
                return Ok(());
            };
            self.process(&batch, &grid, &odometry, out)?;
            self.batches.drop_through(seq);
            self.grids.drop_through(seq);
            self.odometry.drop_through(seq);
        }
        Ok(())
    }

    /// Applies a batch to the replica at once (every batch, in order); the field follows
    /// for the newest frame.
    fn on_batch(&mut self, batch: GraphDeltaBatch, out: &mut dyn Outbox) -> Result<(), StageError> {
        let repeated = self
            .last
            .as_ref()
            .is_some_and(|l| l.frame_seq == batch.frame_seq);
        if !repeated {
            match self.replica.receive(&batch, out, "field")? {
                Received::Applied | Received::AlreadyHad => {}
                Received::OutOfSync => {
                    tracing::warn!(seq = batch.seq, "graph replica behind: field may lag");
                }
            }
            if batch.reset {
                self.tracker.reset();
                self.active = None;
            }
            self.pending_changed = self.pending_changed.union(batch.changed);
            self.pending_grew |= batch.grid_grew;
        }
        self.batches.insert(batch.frame_seq, batch);
        Ok(())
    }

    fn next_ready(&self) -> Option<u64> {
        let seq = self.batches.newest_seq()?;
        self.grids.get(seq)?;
        // The frame's pose, for the frontiers' travel distances (mapping integrated the
        // frame with the same odometry).
        self.odometry.get(seq)?;
        let goal = self.goal.as_ref()?;
        let batch = self.batches.get(seq)?;
        let query = self.query.as_ref()?;
        // The goal's query must be the goal's (it comes from reasoning, a hop later).
        (goal.subtask_index == batch.subtask_index
            && query.episode_id == goal.episode_id
            && query.subtask_index == goal.subtask_index)
            .then_some(seq)
    }

    fn process(
        &mut self,
        batch: &GraphDeltaBatch,
        grid: &OccupancyGrid,
        odometry: &Odometry,
        out: &mut dyn Outbox,
    ) -> Result<(), StageError> {
        if self
            .last
            .as_ref()
            .is_some_and(|l| l.frame_seq == batch.frame_seq)
        {
            // The same frame again (a stage downstream restarted): send the same field.
            if let Some(last) = &self.last {
                out.message(last)?;
            }
            return Ok(());
        }
        let Some(goal) = self.goal.clone() else {
            return Ok(());
        };
        let key = (goal.episode_id.clone(), goal.subtask_index);
        if self.active.as_ref() != Some(&key) {
            let Some(query) = self
                .query
                .as_ref()
                .filter(|q| q.episode_id == key.0 && q.subtask_index == key.1)
            else {
                return Ok(());
            };
            self.tracker.set_goal(query.query.clone());
            self.active = Some(key);
        }
        self.tracker.observe(
            self.replica.graph(),
            std::mem::replace(&mut self.pending_changed, CellRect::EMPTY),
            std::mem::take(&mut self.pending_grew),
        );
        let has_goal = self.tracker.query().is_some();
        let field = self.tracker.sync(grid);
        let current = has_goal && field.dimensions() == Some((grid.width(), grid.height()));
        let values = if current {
            field.values().to_vec()
        } else {
            vec![0.0; grid.len()]
        };
        // Scored under the values as published (zero without a goal), as reasoning would.
        let mask = traversable(&self.config, grid);
        let frontiers =
            robot_distance(grid, &mask, pose_of(odometry), &self.config).map(|distance| {
                let zero;
                let scored_under = if current {
                    field
                } else {
                    zero = SemanticField::new(self.config.field.clone());
                    &zero
                };
                scored_frontiers(grid, &mask, &distance, scored_under, &self.config)
            });
        let frame = FieldFrame {
            frame_seq: batch.frame_seq,
            stamp_ns: batch.stamp_ns,
            subtask_index: batch.subtask_index,
            delta_seq: self.replica.seq(),
            has_goal,
            origin_x_m: grid.origin_x_m(),
            origin_y_m: grid.origin_y_m(),
            resolution_m: grid.resolution_m(),
            width: grid.width(),
            height: grid.height(),
            values,
            peak: field.peak().map(|(c, v)| (c.col, c.row, v)),
            frontiers,
        };
        out.message(&frame)?;
        self.latency.record(frame.stamp_ns);
        self.published += 1;
        self.last = Some(frame);
        Ok(())
    }
}

impl Stage for FieldStage {
    fn inputs(&self) -> Vec<Channel> {
        vec![GOAL, GOAL_QUERY, DELTA, OCCUPANCY, ODOMETRY]
    }

    fn outputs(&self) -> Vec<Channel> {
        vec![FIELD]
    }

    fn clients(&self) -> Vec<&'static str> {
        vec![SNAPSHOT_SERVICE]
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        let mut gauges = self.replica.gauges();
        gauges.push(("skipped_batches", self.skipped_batches as f64));
        gauges.extend(self.latency.gauges());
        gauges
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        match input {
            Input::Grid(grid) => {
                let core = decode_grid(grid)?;
                self.grids.insert(grid.header.seq, core);
            }
            Input::Message { channel, bytes } if channel == GOAL => {
                let goal = decode_input::<Goal>(GOAL, bytes)?;
                self.goal = Some(goal);
            }
            Input::Message { channel, bytes } if channel == DELTA => {
                let batch = decode_input::<GraphDeltaBatch>(DELTA, bytes)?;
                self.on_batch(batch, out)?;
            }
            Input::Message { channel, bytes } if channel == GOAL_QUERY => {
                let query = decode_input::<GoalQueryMessage>(GOAL_QUERY, bytes)?;
                self.query = Some(query);
            }
            Input::Message { channel, bytes } if channel == ODOMETRY => {
                let odometry = decode_input::<Odometry>(ODOMETRY, bytes)?;
                self.odometry.insert(odometry.frame_seq, odometry);
            }
            _ => {}
        }
        self.try_publish(out)
    }

    fn tick(&mut self, _now: std::time::Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        self.try_publish(out)
    }

    fn peer_restarted(&mut self, peer: &str, _out: &mut dyn Outbox) -> Result<(), StageError> {
        match peer {
            "mapping" => self.replica.invalidate(),
            "sim" => {
                self.batches.clear();
                self.grids.clear();
                self.odometry.clear();
                self.last = None;
            }
            _ => {}
        }
        Ok(())
    }
}
