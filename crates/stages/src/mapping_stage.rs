//! [`MappingStage`]: occupancy grid and scene graph (docs/design.md, `mapping`).
//!
//! In: `sensor/rgbd`, `perception/detections`, `sensor/odometry`, `reason/verdict`,
//! `task/goal`. Out: `map/occupancy`, `graph/delta`; serves `graph/snapshot`.
//! Per frame (once its depth, detections and odometry are there — and in lock-step the
//! verdicts of the previous frame) it runs [`MapBuilder::observe`] and publishes the grid
//! and one delta batch. The graph, the grid and the batch sequence are checkpointed, so a
//! restarted mapping continues the same sequence with nothing lost. An unusable
//! checkpoint (truncated, corrupt, other version: [`crate::CheckpointError`]) is logged
//! by name, moved aside to `<file>.rejected`, and the stage starts empty — its peers
//! resync from the snapshot; a checkpoint that cannot be written (a full disk) is
//! counted and shown in the gauges (`checkpoint_failing`) while the stage keeps mapping.

use std::path::PathBuf;

use cgfm_agent::mapping::{MapBuilder, VerdictRecord};
use cgfm_core::detection::Detection;
use cgfm_core::graph::{GraphDelta, SceneGraph};
use cgfm_core::grid::OccupancyGrid;
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::embed::EMBED_SERVICE;
use cgfm_wire::graph::{DELTA, GraphDeltaBatch, GraphSnapshot, SNAPSHOT_SERVICE, SnapshotRequest};
use cgfm_wire::map::OCCUPANCY;
use cgfm_wire::perception::{DETECTIONS, DetectionBatch};
use cgfm_wire::reason::{VERDICT, Verdict};
use cgfm_wire::sensor::{ODOMETRY, Odometry, RGBD};
use cgfm_wire::task::{GOAL, Goal};
use cgfm_wire::{Channel, decode, encode};
use serde::{Deserialize, Serialize};

use crate::StagesError;
use crate::checkpoint::{CheckpointError, Checkpointed, read_checkpoint, write_checkpoint};
use crate::frames::{FrameQueue, HeldFrame, decode_input};
use crate::latency::LatencyWindow;

/// How the mapping stage runs.
#[derive(Clone, Debug, Default)]
pub struct MappingStageConfig {
    /// Lock-step: integrate frame N + 1 only after reasoning's verdicts for frame N.
    pub lockstep: bool,
    /// Checkpoint graph, grid and sequence here, and reload them on start.
    pub checkpoint_path: Option<PathBuf>,
    /// Frames between checkpoints (0: only on shutdown). 1 loses nothing even on SIGKILL.
    pub checkpoint_every_frames: u32,
}

/// What the mapping stage checkpoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MappingCheckpoint {
    pub episode_id: Option<String>,
    /// The last batch published (sent again if its frame is).
    pub last_batch: Option<GraphDeltaBatch>,
    pub verdicts_through: Option<u64>,
    pub graph: SceneGraph,
    pub grid: Option<OccupancyGrid>,
}

impl Checkpointed for MappingCheckpoint {
    const SCHEMA_ID: u16 = 0x8001;
    const VERSION: u16 = 1;
}

impl MappingCheckpoint {
    pub fn read(path: &std::path::Path) -> Result<Option<Self>, CheckpointError> {
        read_checkpoint(path)
    }
}

/// Writes of the checkpoint that failed, and whether the last one did.
#[derive(Debug, Default)]
struct CheckpointHealth {
    failures: u64,
    failing: bool,
    /// Size of the last checkpoint written, and whether the warning that it nears the
    /// limit was logged.
    bytes: u64,
    warned_size: bool,
    /// The checkpoint found at start was unusable (and moved aside).
    rejected_at_start: bool,
}

/// Log the first failed write of a run of failures, then every this many.
const CHECKPOINT_FAILURE_LOG_EVERY: u64 = 100;

/// A checkpoint past this share of the limit is warned about once: the graph is
/// outgrowing what can be checkpointed (and sent as a snapshot).
const CHECKPOINT_WARN_SHARE: f64 = 0.75;

/// The mapping stage.
pub struct MappingStage {
    builder: MapBuilder,
    config: MappingStageConfig,
    episode_id: Option<String>,
    /// The episode the next frame belongs to, if it differs from `episode_id`.
    next_episode: Option<String>,
    frames: FrameQueue<HeldFrame>,
    detections: FrameQueue<Vec<Detection>>,
    odometry: FrameQueue<Odometry>,
    verdicts: FrameQueue<Vec<VerdictRecord>>,
    last_batch: Option<GraphDeltaBatch>,
    /// The newest frame whose verdicts are recorded.
    verdicts_through: Option<u64>,
    frames_since_checkpoint: u32,
    rejected_frames: u64,
    non_finite_depth_px: u64,
    rejected_detections: u64,
    /// Frames superseded before they could be integrated (free-running).
    skipped_frames: u64,
    /// Nodes this process removed from the graph (pruned or merged into others), so a
    /// falling `graph_nodes` can be told from a lost graph.
    nodes_removed: u64,
    latency: LatencyWindow,
    checkpoint_health: CheckpointHealth,
    /// What the `embed/text` service answered for other stages.
    embed_served: EmbedServed,
}

/// Requests and texts the `embed/text` service answered.
#[derive(Default)]
struct EmbedServed {
    requests: u64,
    texts: u64,
}

/// The checkpoint at `path` to restore from, if there is a usable one; an unusable one is
/// logged and moved aside to `<path>.rejected`, so the stage starts empty.
fn restorable_checkpoint(
    path: &std::path::Path,
    health: &mut CheckpointHealth,
) -> Option<MappingCheckpoint> {
    match MappingCheckpoint::read(path) {
        Ok(checkpoint) => checkpoint,
        Err(error) => {
            health.rejected_at_start = true;
            let mut aside = path.as_os_str().to_owned();
            aside.push(".rejected");
            let moved = std::fs::rename(path, &aside);
            tracing::error!(
                moved_to = %std::path::Path::new(&aside).display(),
                moved = moved.is_ok(),
                "{error}; starting with an empty graph and grid (the other stages resync from the snapshot)"
            );
            None
        }
    }
}

impl MappingStage {
    /// Builds the stage; with a checkpoint path, what is found there is restored.
    pub fn new(mut builder: MapBuilder, config: MappingStageConfig) -> Result<Self, StagesError> {
        let mut episode_id = None;
        let mut last_batch = None;
        let mut verdicts_through = None;
        let mut checkpoint_health = CheckpointHealth::default();
        if let Some(path) = &config.checkpoint_path
            && let Some(checkpoint) = restorable_checkpoint(path, &mut checkpoint_health)
        {
            tracing::info!(
                nodes = checkpoint.graph.node_count(),
                seq = checkpoint.last_batch.as_ref().map(|b| b.seq),
                "restored the scene graph and grid from {}",
                path.display()
            );
            builder.restore(checkpoint.graph, checkpoint.grid);
            episode_id = checkpoint.episode_id;
            last_batch = checkpoint.last_batch;
            verdicts_through = checkpoint.verdicts_through;
        }
        Ok(Self {
            builder,
            config,
            episode_id,
            next_episode: None,
            frames: FrameQueue::new(4),
            detections: FrameQueue::new(16),
            odometry: FrameQueue::new(16),
            verdicts: FrameQueue::new(16),
            last_batch,
            verdicts_through,
            frames_since_checkpoint: 0,
            rejected_frames: 0,
            non_finite_depth_px: 0,
            rejected_detections: 0,
            skipped_frames: 0,
            nodes_removed: 0,
            latency: LatencyWindow::default(),
            checkpoint_health,
            embed_served: EmbedServed::default(),
        })
    }

    pub fn graph(&self) -> &SceneGraph {
        self.builder.graph()
    }

    /// Stage-specific counters (the heartbeat's gauges).
    pub fn counters(&self) -> Vec<(&'static str, f64)> {
        self.gauges()
    }

    /// Sequence number of the last batch published.
    pub fn seq(&self) -> u64 {
        self.last_batch.as_ref().map_or(0, |b| b.seq)
    }

    fn last_frame(&self) -> Option<u64> {
        self.last_batch.as_ref().map(|b| b.frame_seq)
    }

    /// Writes the checkpoint if a path is configured.
    pub fn checkpoint(&mut self) -> Result<(), StagesError> {
        let Some(path) = &self.config.checkpoint_path else {
            return Ok(());
        };
        self.frames_since_checkpoint = 0;
        let bytes = write_checkpoint(
            path,
            &MappingCheckpoint {
                episode_id: self.episode_id.clone(),
                last_batch: self.last_batch.clone(),
                verdicts_through: self.verdicts_through,
                graph: self.builder.graph().clone(),
                grid: self.builder.grid().cloned(),
            },
        )?;
        let health = &mut self.checkpoint_health;
        health.bytes = bytes;
        let limit = crate::MAX_CHECKPOINT_BYTES as f64;
        if bytes as f64 > CHECKPOINT_WARN_SHARE * limit && !health.warned_size {
            health.warned_size = true;
            tracing::warn!(
                bytes,
                limit = crate::MAX_CHECKPOINT_BYTES,
                nodes = self.builder.graph().node_count(),
                "the mapping checkpoint nears its size limit: past it, checkpoints and \
                 graph snapshots fail (fewer views per node or smaller crops: GraphConfig)"
            );
        }
        Ok(())
    }

    /// [`MappingStage::checkpoint`], with a failure (a full disk, a read-only folder)
    /// counted and logged instead of stopping the stage: mapping goes on, and the gauges
    /// show `checkpoint_failing` until a write succeeds again.
    fn checkpoint_or_report(&mut self) {
        match self.checkpoint() {
            Ok(()) => {
                if self.checkpoint_health.failing {
                    tracing::info!(
                        failures = self.checkpoint_health.failures,
                        "checkpointing works again"
                    );
                }
                self.checkpoint_health.failing = false;
            }
            Err(error) => {
                let health = &mut self.checkpoint_health;
                if !health.failing || health.failures.is_multiple_of(CHECKPOINT_FAILURE_LOG_EVERY) {
                    tracing::error!(
                        failures = health.failures + 1,
                        "{error}; mapping goes on without a checkpoint"
                    );
                }
                health.failures += 1;
                health.failing = true;
            }
        }
    }

    fn snapshot(&self) -> GraphSnapshot {
        GraphSnapshot {
            seq: self.seq(),
            frame_seq: self.last_frame(),
            episode_id: self.episode_id.clone(),
            graph: self.builder.graph().clone(),
        }
    }

    fn publish(&self, batch: &GraphDeltaBatch, out: &mut dyn Outbox) -> Result<(), StageError> {
        if let Some(grid) = self.builder.grid() {
            let mut failure = None;
            out.grid(&mut |wire| {
                if let Err(e) = wire.fill_from(grid, batch.frame_seq, batch.frame_seq) {
                    failure = Some(e);
                }
            })?;
            if let Some(e) = failure {
                return Err(StageError::Failed {
                    stage: "mapping".to_owned(),
                    reason: format!("publishing the grid: {e}"),
                });
            }
        }
        out.message(batch)
    }

    /// Integrates every frame whose parts are complete, in order.
    fn try_integrate(&mut self, out: &mut dyn Outbox) -> Result<(), StageError> {
        loop {
            let Some(seq) = self.next_ready() else {
                return Ok(());
            };
            if self.last_frame() == Some(seq) {
                // The simulator sent the frame again: its results went missing somewhere.
                self.frames.take(seq);
                if let Some(batch) = self.last_batch.clone() {
                    self.publish(&batch, out)?;
                }
                continue;
            }
            self.integrate(seq, out)?;
        }
    }

    /// The oldest frame (newer than the last one) whose depth, detections and odometry
    /// are here; in lock-step also the previous frame's verdicts.
    fn next_ready(&self) -> Option<u64> {
        let newest = self.frames.newest_seq()?;
        let last = self.last_frame();
        // The newest frame: in lock-step the simulator sends one at a time; free-running,
        // older frames are stale.
        let seq = newest;
        if last.is_some_and(|l| seq < l) {
            return None;
        }
        if self.detections.get(seq).is_none() || self.odometry.get(seq).is_none() {
            return None;
        }
        // Lock-step: reasoning's verdicts for the last frame integrated (or a later one:
        // after a restart from an older checkpoint, reasoning may be a frame ahead).
        if self.config.lockstep
            && let Some(l) = last
            && l != seq
            && self.verdicts_through.is_none_or(|t| t < l)
            && self.verdicts.newest_seq().is_none_or(|v| v < l)
        {
            return None;
        }
        Some(seq)
    }

    fn integrate(&mut self, seq: u64, out: &mut dyn Outbox) -> Result<(), StageError> {
        let (Some(frame), Some(detections), Some(odometry)) = (
            self.frames.take(seq),
            self.detections.take(seq),
            self.odometry.take(seq),
        ) else {
            return Ok(());
        };
        let mut verdicts = Vec::new();
        for (frame_seq, records) in self.verdicts.drain_all() {
            verdicts.extend(records);
            self.verdicts_through = Some(frame_seq);
        }
        let reset = match self.next_episode.take() {
            Some(episode) => {
                let known = self.episode_id.is_some();
                tracing::info!(episode = %episode, "new episode: a new map and graph");
                if !verdicts.is_empty() {
                    // Reasoning's verdicts of the last episode's last frame (the one
                    // that ended it): they name nodes of the graph being dropped.
                    tracing::debug!(
                        verdicts = verdicts.len(),
                        "verdicts of the previous episode dropped"
                    );
                    verdicts.clear();
                }
                self.builder.reset();
                self.episode_id = Some(episode);
                known
            }
            None => false,
        };
        let update = self
            .builder
            .observe(&frame.observation(&odometry, &detections), &verdicts)
            .map_err(StagesError::from)?;
        self.non_finite_depth_px += update.non_finite_depth_px;
        self.rejected_detections += update.rejected_detections as u64;
        self.nodes_removed += update
            .deltas
            .iter()
            .filter(|d| matches!(d, GraphDelta::RemoveNode(_)))
            .count() as u64;
        let batch = GraphDeltaBatch {
            seq: self.seq() + 1,
            frame_seq: seq,
            stamp_ns: frame.stamp_ns,
            subtask_index: odometry.subtask_index,
            reset,
            deltas: update.deltas,
            assignments: update.assignments,
            image_width_px: frame.intrinsics.width,
            image_height_px: frame.intrinsics.height,
            changed: update.changed,
            grid_grew: update.grew,
            node_count: self.builder.graph().node_count() as u64,
        };
        if let Some(last) = self.last_frame() {
            self.skipped_frames += seq.saturating_sub(last + 1);
        }
        self.last_batch = Some(batch.clone());
        self.frames.drop_through(seq);
        self.detections.drop_through(seq);
        self.odometry.drop_through(seq);
        self.frames_since_checkpoint += 1;
        let every = self.config.checkpoint_every_frames;
        // Checkpoint before publishing: whatever a consumer has seen, a restarted mapping
        // has too (no batch sequence number is ever issued twice for different content).
        if every > 0 && self.frames_since_checkpoint >= every {
            self.checkpoint_or_report();
        }
        self.publish(&batch, out)?;
        self.latency.record(batch.stamp_ns);
        Ok(())
    }
}

impl Drop for MappingStage {
    fn drop(&mut self) {
        if let Err(error) = self.checkpoint() {
            tracing::warn!("checkpoint on shutdown: {error}");
        }
    }
}

impl Stage for MappingStage {
    fn inputs(&self) -> Vec<Channel> {
        vec![GOAL, VERDICT, DETECTIONS, ODOMETRY, RGBD]
    }

    fn outputs(&self) -> Vec<Channel> {
        vec![OCCUPANCY, DELTA]
    }

    fn services(&self) -> Vec<&'static str> {
        vec![SNAPSHOT_SERVICE, EMBED_SERVICE]
    }

    fn serve(&mut self, service: &str, request: &[u8]) -> Result<Vec<u8>, StageError> {
        if service == EMBED_SERVICE {
            let texts =
                cgfm_stage::answer_embed_request(self.builder.embedder().as_ref(), request)?;
            self.embed_served.requests += 1;
            self.embed_served.texts += texts.texts as u64;
            return Ok(texts.reply);
        }
        if service != SNAPSHOT_SERVICE {
            return Err(StageError::Failed {
                stage: "mapping".to_owned(),
                reason: format!("no service `{service}`"),
            });
        }
        let request = decode::<SnapshotRequest>(request)
            .map_err(|e| StageError::bad_input(SNAPSHOT_SERVICE, e))?;
        let snapshot = self.snapshot();
        tracing::info!(
            requester = request.requester_pid,
            seq = snapshot.seq,
            nodes = snapshot.graph.node_count(),
            "serving a graph snapshot"
        );
        encode(&snapshot).map_err(|e| StageError::Failed {
            stage: "mapping".to_owned(),
            reason: format!("encoding the snapshot: {e}"),
        })
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("graph_nodes", self.builder.graph().node_count() as f64),
            ("delta_seq", self.seq() as f64),
            ("rejected_frames", self.rejected_frames as f64),
            ("non_finite_depth_px", self.non_finite_depth_px as f64),
            ("rejected_detections", self.rejected_detections as f64),
            ("skipped_frames", self.skipped_frames as f64),
            ("nodes_removed", self.nodes_removed as f64),
            ("embed_requests", self.embed_served.requests as f64),
            ("embed_texts", self.embed_served.texts as f64),
            (
                "checkpoint_failing",
                f64::from(u8::from(self.checkpoint_health.failing)),
            ),
            (
                "checkpoint_failures",
                self.checkpoint_health.failures as f64,
            ),
            ("checkpoint_bytes", self.checkpoint_health.bytes as f64),
            (
                "checkpoint_rejected",
                f64::from(u8::from(self.checkpoint_health.rejected_at_start)),
            ),
        ]
        .into_iter()
        .chain(self.latency.gauges())
        .collect()
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        match input {
            Input::Frame(frame) => match HeldFrame::from_wire(frame) {
                Ok(held) => self.frames.insert(held.seq, held),
                Err(reason) => {
                    self.rejected_frames += 1;
                    return Err(StageError::bad_input(RGBD.name, reason));
                }
            },
            Input::Grid(_) => {}
            Input::Message { channel, bytes } if channel == GOAL => {
                let goal = decode_input::<Goal>(GOAL, bytes)?;
                if self.episode_id.as_deref() != Some(goal.episode_id.as_str()) {
                    self.next_episode = Some(goal.episode_id);
                }
            }
            Input::Message { channel, bytes } if channel == DETECTIONS => {
                let batch = decode_input::<DetectionBatch>(DETECTIONS, bytes)?;
                self.detections.insert(batch.frame_seq, batch.detections);
            }
            Input::Message { channel, bytes } if channel == ODOMETRY => {
                let odometry = decode_input::<Odometry>(ODOMETRY, bytes)?;
                self.odometry.insert(odometry.frame_seq, odometry);
            }
            Input::Message { channel, bytes } if channel == VERDICT => {
                let verdict = decode_input::<Verdict>(VERDICT, bytes)?;
                // A batch sent again after a restart may already be recorded.
                if self.verdicts_through.is_none_or(|t| verdict.frame_seq > t) {
                    self.verdicts.insert(verdict.frame_seq, verdict.records);
                }
            }
            Input::Message { .. } => {}
        }
        self.try_integrate(out)
    }

    fn tick(&mut self, _now: std::time::Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        self.try_integrate(out)
    }

    /// A restarted simulator numbers frames from scratch; a restarted reasoning sends its
    /// last verdicts again (see [`crate::ReasoningStage`]).
    fn peer_restarted(&mut self, peer: &str, out: &mut dyn Outbox) -> Result<(), StageError> {
        match peer {
            "sim" => {
                tracing::info!("simulator restarted: frame sequence numbers reset");
                self.frames.clear();
                self.detections.clear();
                self.odometry.clear();
                self.verdicts.clear();
            }
            "reasoning" => {
                // In lock-step the next frame waits for the last frame's verdicts. A
                // reasoning that died between its order and its verdicts (the planner
                // already acted on the order) will never send them: the restarted one
                // knows nothing of that frame, and it waits for the next frame's delta.
                // Waiting on would hold the graph forever; the lost verdicts are lost.
                if let Some(last) = self.last_frame()
                    && self.verdicts_through.is_none_or(|t| t < last)
                    && self.verdicts.newest_seq().is_none_or(|v| v < last)
                {
                    tracing::warn!(
                        frame = last,
                        "reasoning restarted before its verdicts for the last frame came: \
                         integrating on without them"
                    );
                    self.verdicts_through = Some(last);
                    self.try_integrate(out)?;
                }
            }
            _ => {}
        }
        Ok(())
    }
}
