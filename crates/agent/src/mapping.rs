//! [`MapBuilder`]: the mapping stage's logic (docs/design.md, `mapping`), transport-free.
//!
//! Per frame it folds the depth image into the occupancy grid, embeds the frame's
//! detections and associates them with the scene graph; before that it records the
//! verdicts that reasoning reached on the previous frame. It returns what changed — the
//! cell rectangle, whether the grid grew, the graph deltas, and which node each detection
//! went to — so that the field, reasoning and planner (in this process or in others) see
//! exactly the same world.

use std::sync::Arc;

use cgfm_core::detection::Detection;
pub use cgfm_core::graph::VerdictRecord;
use cgfm_core::graph::{GraphDelta, NodeId, SceneGraph};
use cgfm_core::grid::{CellRect, OccupancyGrid, TraversableMask, UnknownCells};
use cgfm_core::mapping::{DepthFrame, integrate_depth};
use cgfm_embed::Embed;

use crate::agent::{AgentError, AgentObservation};
use crate::config::AgentConfig;
use crate::goal::detection_text;
use crate::prune::{FrameView, MissCounter};

/// What one frame changed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MapUpdate {
    /// Cells whose occupancy changed (the whole grid after growth).
    pub changed: CellRect,
    /// The grid grew: cell indices shifted.
    pub grew: bool,
    /// Graph deltas in application order (verdicts first, then the frame's detections).
    pub deltas: Vec<GraphDelta>,
    /// This frame's detections (with features) and the node each one went to.
    pub assignments: Vec<(NodeId, Detection)>,
    /// Depth pixels not used: NaN or infinite (counted, never written into the grid).
    pub non_finite_depth_px: u64,
    /// Detections dropped for a non-finite position or extent.
    pub rejected_detections: usize,
    /// Nodes removed this frame for being in view and not detected (`crate::prune`).
    pub pruned: Vec<NodeId>,
}

/// Occupancy grid and scene graph of one robot.
pub struct MapBuilder {
    config: AgentConfig,
    embedder: Arc<dyn Embed>,
    grid: Option<OccupancyGrid>,
    mask: Option<TraversableMask>,
    graph: SceneGraph,
    misses: MissCounter,
}

impl MapBuilder {
    pub fn new(config: AgentConfig, embedder: Arc<dyn Embed>) -> Self {
        Self {
            config,
            embedder,
            grid: None,
            mask: None,
            graph: SceneGraph::new(),
            misses: MissCounter::default(),
        }
    }

    /// The text model this builder embeds detections with (mapping also serves it to the
    /// graph's other stages).
    pub fn embedder(&self) -> &Arc<dyn Embed> {
        &self.embedder
    }

    pub fn graph(&self) -> &SceneGraph {
        &self.graph
    }
    pub fn grid(&self) -> Option<&OccupancyGrid> {
        self.grid.as_ref()
    }
    pub fn mask(&self) -> Option<&TraversableMask> {
        self.mask.as_ref()
    }

    /// Forgets grid and graph (a new episode in another building).
    pub fn reset(&mut self) {
        self.grid = None;
        self.mask = None;
        self.graph = SceneGraph::new();
        self.misses.clear();
    }

    /// Restores graph and grid (from a checkpoint). Miss counts are not checkpointed:
    /// they start again from zero.
    pub fn restore(&mut self, graph: SceneGraph, grid: Option<OccupancyGrid>) {
        self.mask = grid.as_ref().map(|g| traversable(&self.config, g));
        self.grid = grid;
        self.graph = graph;
        self.misses.clear();
    }

    /// Records verdicts in their nodes; a verdict for a node that no longer exists is
    /// skipped with a warning (the graph never removes verified nodes).
    pub fn apply_verdicts(&mut self, verdicts: &[VerdictRecord]) -> Vec<GraphDelta> {
        let mut deltas = Vec::with_capacity(verdicts.len());
        for v in verdicts {
            match self.graph.record_verification(
                &self.config.graph,
                v.node,
                v.goal,
                v.feedback.clone(),
            ) {
                Ok(delta) => deltas.push(delta),
                Err(error) => tracing::warn!(node = v.node.0, "verdict not recorded: {error}"),
            }
        }
        deltas
    }

    /// Folds one frame in: `verdicts` of the previous frame, then depth, then detections.
    pub fn observe(
        &mut self,
        obs: &AgentObservation<'_>,
        verdicts: &[VerdictRecord],
    ) -> Result<MapUpdate, AgentError> {
        let mut update = MapUpdate {
            deltas: self.apply_verdicts(verdicts),
            ..MapUpdate::default()
        };
        self.update_grid(obs, &mut update)?;
        self.update_graph(obs, &mut update)?;
        Ok(update)
    }

    fn update_grid(
        &mut self,
        obs: &AgentObservation<'_>,
        update: &mut MapUpdate,
    ) -> Result<(), AgentError> {
        let grid = match self.grid.as_mut() {
            Some(grid) => grid,
            None => {
                let side = self.config.initial_grid_m;
                let cells = (side / self.config.resolution_m).ceil() as u32;
                let grid = OccupancyGrid::new(
                    obs.x_m - side / 2.0,
                    obs.y_m - side / 2.0,
                    self.config.resolution_m,
                    cells,
                    cells,
                )?;
                update.grew = true;
                self.grid.insert(grid)
            }
        };
        let report = integrate_depth(
            grid,
            &self.config.depth,
            DepthFrame {
                intrinsics: obs.intrinsics,
                t_world_camera: obs.t_world_camera,
                depth_m: obs.depth_m,
            },
        )?;
        update.grew |= report.growth.grew;
        update.non_finite_depth_px = report.skipped_nan + report.skipped_infinite;
        match self.mask.as_mut() {
            Some(mask) if !update.grew => {
                mask.update_region(grid, report.changed);
            }
            _ => self.mask = Some(traversable(&self.config, grid)),
        }
        update.changed = if update.grew {
            grid.bounds()
        } else {
            report.changed
        };
        Ok(())
    }

    fn update_graph(
        &mut self,
        obs: &AgentObservation<'_>,
        update: &mut MapUpdate,
    ) -> Result<(), AgentError> {
        let mut detections: Vec<Detection> = obs
            .detections
            .iter()
            .filter(|d| {
                d.centroid_world.coords.iter().all(|v| v.is_finite())
                    && d.extent_world_m.iter().all(|v| v.is_finite() && *v >= 0.0)
            })
            .cloned()
            .collect();
        update.rejected_detections = obs.detections.len() - detections.len();
        let texts: Vec<String> = detections
            .iter()
            .map(|d| detection_text(&d.category, &d.attributes))
            .collect();
        let refs: Vec<&str> = texts.iter().map(String::as_str).collect();
        let features = self.embedder.embed_batch(&refs)?;
        for (d, f) in detections.iter_mut().zip(features) {
            d.feature = f;
        }
        let report = self
            .graph
            .integrate(&self.config.graph, obs.frame_seq, &detections);
        update.deltas.extend(report.deltas);
        let merged =
            self.graph
                .merge_parts(&self.config.graph, &report.assigned, self.grid.as_ref());
        update.deltas.extend(merged.deltas.iter().cloned());
        let assigned: Vec<NodeId> = report
            .assigned
            .iter()
            .map(|&id| merged.resolve(id))
            .collect();
        if let Some(prune) = &self.config.prune {
            let detected = assigned.iter().copied().collect();
            let view = FrameView {
                t_world_camera: obs.t_world_camera,
                intrinsics: obs.intrinsics,
                depth_m: obs.depth_m,
            };
            for id in self
                .misses
                .observe(&self.graph, &view, obs.frame_seq, &detected, prune)
            {
                match self.graph.remove_node(id) {
                    Ok(delta) => {
                        update.deltas.push(delta);
                        update.pruned.push(id);
                    }
                    Err(error) => tracing::warn!(node = id.0, "node not pruned: {error}"),
                }
            }
        }
        // Pictures are the graph's bulk: keep them within their budget.
        update
            .deltas
            .extend(self.graph.bound_crops(&self.config.graph));
        update.assignments = assigned.into_iter().zip(detections).collect();
        Ok(())
    }
}

/// The traversable mask every stage derives from a grid (the same inflation everywhere).
pub fn traversable(config: &AgentConfig, grid: &OccupancyGrid) -> TraversableMask {
    grid.traversable(config.robot_radius_m, UnknownCells::Blocked)
}
