//! The persistent multimodal scene graph G_t = (V_t, E_t) of paper §II-B1.
//!
//! Every node v_i = (c_i, p_i, z_i, I_i) carries a category, a 3-D position and extent, a
//! visual-semantic feature and a bounded set of observation views, plus the verification
//! statistics per goal that CGFM adds (count, outcome, multiview feedback). Edges join
//! objects seen together within a distance and carry a geometric relation label.
//!
//! Every change is a [`GraphDelta`], and the graph changes *only* by applying its own
//! deltas ([`SceneGraph::apply`]), so a replica that applies the same deltas in order is
//! equal to the original. Rejected nodes are never deleted (§II-A): their outcome stays in
//! the node and the field suppresses them.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::detection::{Detection, ObservationView};
use crate::grid::{CellIndex, CellState, OccupancyGrid};
use crate::similarity::{cosine_similarity, normalize};

/// Stable identity of a node for the lifetime of the graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct NodeId(pub u64);

/// Identity of one subtask's goal, chosen by the agent (e.g. the subtask index in the
/// episode). Verification outcomes are kept per goal.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct GoalId(pub u64);

/// The verifier's answer after reaching a candidate (§II-C4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum VerificationOutcome {
    /// The candidate is the goal: the subtask is done.
    Yes,
    /// Not the goal from this view, but not certain: defer, keep it in the field.
    NoUncertain,
    /// Finally rejected for this goal: suppressed in the field for the rest of the goal.
    NoConfirmed,
}

/// One viewpoint's verification answer (the "multiview feedback").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewFeedback {
    /// Robot base pose when verifying: x, y (metres), yaw (radians).
    pub pose_m_rad: [f64; 3],
    pub outcome: VerificationOutcome,
    /// Short reasoning excerpt from the verifier.
    pub note: String,
}

/// A verification to record in a node: what reasoning hands mapping after verifying a
/// candidate (paper §II-C4), the arguments of [`SceneGraph::record_verification`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VerdictRecord {
    pub node: NodeId,
    pub goal: GoalId,
    pub feedback: ViewFeedback,
}

/// Verification statistics of one node for one goal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VerificationRecord {
    pub goal: GoalId,
    /// How many verifications were run for this goal.
    pub count: u32,
    /// The current outcome. `NoConfirmed` is final for the goal: a later answer is kept
    /// in `feedback` but does not lift the rejection.
    pub outcome: VerificationOutcome,
    /// The most recent per-view answers (bounded by [`GraphConfig::max_feedback`]).
    pub feedback: Vec<ViewFeedback>,
}

impl VerificationRecord {
    /// Finally rejected (No-Confirmed) for this goal.
    pub fn is_rejected(&self) -> bool {
        self.outcome == VerificationOutcome::NoConfirmed
    }
}

/// One object in the scene graph.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneNode {
    pub id: NodeId,
    /// Category c_i: the label with the largest summed detector score.
    pub category: String,
    /// Summed detector score per label seen for this node.
    pub category_votes: BTreeMap<String, f32>,
    /// Descriptive words seen with the detections (sorted, bounded).
    pub attributes: Vec<String>,
    /// p_i: centre of the object, world frame.
    pub position_m: Point3<f64>,
    /// Axis-aligned extent (full sizes along x, y, z).
    pub extent_m: Vector3<f64>,
    /// z_i: L2-normalised running mean of the detections' features (may be empty).
    pub feature: Vec<f32>,
    /// I_i: the most informative views, best first (bounded by `GraphConfig::max_views`).
    pub views: Vec<ObservationView>,
    /// Number of detections merged into this node.
    pub observation_count: u32,
    pub first_seen_seq: u64,
    pub last_seen_seq: u64,
    /// Verification statistics per goal.
    pub verification: BTreeMap<GoalId, VerificationRecord>,
}

impl SceneNode {
    /// Finally rejected for `goal` (the field's gate m_i = 0).
    pub fn is_rejected_for(&self, goal: GoalId) -> bool {
        self.verification
            .get(&goal)
            .is_some_and(VerificationRecord::is_rejected)
    }

    /// Ever rejected for any goal (such nodes are never deleted).
    pub fn was_ever_rejected(&self) -> bool {
        self.verification
            .values()
            .any(VerificationRecord::is_rejected)
    }

    /// The category is the label with the largest summed vote; ties go to the
    /// lexicographically first label (BTreeMap order).
    fn elect_category(&mut self) {
        if let Some((label, _)) = self.category_votes.iter().fold(
            None::<(&String, f32)>,
            |best, (label, &v)| match best {
                Some((_, bv)) if bv >= v => best,
                _ => Some((label, v)),
            },
        ) {
            self.category = label.clone();
        }
    }

    /// Adds attributes (sorted, deduplicated, bounded) and views (best first, bounded).
    fn add_evidence(
        &mut self,
        config: &GraphConfig,
        attributes: &[String],
        views: impl IntoIterator<Item = ObservationView>,
    ) {
        self.attributes.extend(attributes.iter().cloned());
        self.attributes.sort();
        self.attributes.dedup();
        self.attributes.truncate(config.max_attributes);
        self.views
            .extend(views.into_iter().map(|v| bounded_view(config, v)));
        self.views.sort_by(|a, b| {
            b.quality
                .total_cmp(&a.quality)
                .then(b.frame_seq.cmp(&a.frame_seq))
        });
        self.views.truncate(config.max_views);
    }

    fn min_corner(&self) -> Point3<f64> {
        self.position_m - self.extent_m * 0.5
    }
    fn max_corner(&self) -> Point3<f64> {
        self.position_m + self.extent_m * 0.5
    }
}

/// Geometric relation label of an edge, read "source <relation> target".
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum SpatialRelation {
    /// Within the co-visibility distance, no closer relation.
    Near,
    /// Source rests on top of target.
    On,
    /// Source lies (mostly) inside target's box.
    In,
    /// Footprints nearly touch at overlapping heights.
    NextTo,
}

/// A relation between two objects seen together.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneEdge {
    pub source: NodeId,
    pub target: NodeId,
    pub relation: SpatialRelation,
    /// Centre-to-centre distance when the relation was last computed.
    pub distance_m: f64,
}

impl SceneEdge {
    /// The unordered key of the pair (lower id first).
    pub fn key(&self) -> (NodeId, NodeId) {
        edge_key(self.source, self.target)
    }
}

fn edge_key(a: NodeId, b: NodeId) -> (NodeId, NodeId) {
    if a <= b { (a, b) } else { (b, a) }
}

/// One change to the graph; applying the same sequence to a replica reproduces the graph.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum GraphDelta {
    /// Insert or replace a node (full state).
    UpsertNode(SceneNode),
    /// Remove a node and its edges (never emitted for a rejected node).
    RemoveNode(NodeId),
    /// Insert or replace the edge between `source` and `target`.
    UpsertEdge(SceneEdge),
    /// Replace a node's verification record for one goal.
    VerificationUpdate {
        node: NodeId,
        record: VerificationRecord,
    },
}

/// Why a delta or an operation could not be applied.
#[derive(Debug, Error, PartialEq)]
pub enum GraphError {
    #[error("node {0:?} does not exist")]
    UnknownNode(NodeId),
    #[error("node {0:?} was rejected for a goal and is kept (rejected nodes are never deleted)")]
    RejectedNodeKept(NodeId),
    #[error("an edge needs two different nodes, got {0:?} twice")]
    SelfEdge(NodeId),
}

/// [`GraphConfig::max_crop_bytes`] by default: 8 MiB, half the checkpoint's envelope.
pub const DEFAULT_MAX_CROP_BYTES: usize = 8 << 20;

/// Thresholds of association, edges and bounded memories.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraphConfig {
    /// Minimum overlap (intersection volume / smaller box volume) to merge.
    pub min_overlap: f64,
    /// Minimum cosine similarity of features to merge (when both have features).
    pub min_feature_similarity: f32,
    /// Observation views kept per node (§II-B1 I_i).
    pub max_views: usize,
    /// A view's image crop is shrunk to at most this many pixels a side when the node
    /// keeps it (0: as detected). Full-resolution crops of a 640×480 camera made a
    /// house's graph outgrow the 16 MiB mapping checkpoint within one episode; 160 px is
    /// the simulator's whole 160×120 frame, so its crops are kept as they are.
    pub max_crop_side_px: u32,
    /// The image crops of the whole graph hold at most this many bytes of pixels
    /// ([`SceneGraph::bound_crops`]; 0: unbounded). Crops are what makes a graph large
    /// (up to 77 kB each, a few hundred bytes for everything else of a view): the bound
    /// keeps mapping's checkpoint and its snapshot below the 16 MiB envelope in any house.
    pub max_crop_bytes: usize,
    /// Objects seen in the same frame within this distance get an edge (MSGNav: 3.5 m).
    pub edge_max_distance_m: f64,
    /// A node's running means weigh at most this many past observations.
    pub merge_weight_cap: u32,
    /// Per-view verification answers kept per goal.
    pub max_feedback: usize,
    /// Attributes kept per node.
    pub max_attributes: usize,
    /// Box sides shorter than this count as this long in overlap tests.
    pub min_box_side_m: f64,
    /// Footprint gap below which two objects are `NextTo`.
    pub next_to_gap_m: f64,
    /// Vertical tolerance for `On`.
    pub on_tolerance_m: f64,
    /// Merge a detection into a node whose box it nearly coincides with even when their
    /// features disagree (a detector's confused label on an object already in the graph
    /// then becomes a vote, not a new node). `None`: features must always agree.
    pub geometric_merge: Option<GeometricMerge>,
    /// Boxes grow by this much on every side in the association overlap test: a small
    /// object's 10–90 % box is a few centimetres, and the centroid of the surface seen
    /// moves by as much between two views, so unpadded boxes of one mug often miss each
    /// other and the mug becomes several nodes.
    pub association_margin_m: f64,
    /// A merged detection grows the node's box to cover both (each view of a large
    /// object sees a part of it; the mean of partial boxes shrinks toward none of them).
    /// `false`: the box is the running mean of the detections' boxes.
    pub union_extent: bool,
    /// Nodes that turn out to be one object seen in parts merge ([`SceneGraph::merge_parts`]).
    /// `None`: nodes never merge.
    #[serde(default)]
    pub part_merge: Option<PartMerge>,
}

/// When two nodes are parts of one object: the same label, and boxes (padded by
/// `GraphConfig::association_margin_m`) that overlap — or, with a grid, boxes a short gap
/// apart with no observed floor in the gap.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PartMerge {
    /// Overlap (intersection / smaller padded box) at least this.
    pub min_overlap: f64,
    /// The merged box (the union) may be at most this long on its longest side: two
    /// chairs side by side are not one chair.
    pub max_side_m: f64,
    /// Parts seen apart: boxes whose padded height ranges overlap and whose gap on the
    /// floor plane is at most this (metres) and at most `gap_ratio` × the two boxes'
    /// longest horizontal side are parts of one object when the grid holds no free cell
    /// in the gap — a bed's head and foot, seen from two sides, have the bed between
    /// them; two armchairs have floor. 0: off.
    #[serde(default)]
    pub max_gap_m: f64,
    /// See `max_gap_m`: two mugs on one counter are a short gap apart too, but the gap is
    /// large against their size.
    #[serde(default)]
    pub gap_ratio: f64,
    /// A part merged across a gap grows the survivor's box to the union (else the
    /// survivor keeps its own box and takes the part's evidence).
    #[serde(default)]
    pub gap_union: bool,
}

impl Default for PartMerge {
    fn default() -> Self {
        Self {
            min_overlap: 0.2,
            max_side_m: 2.5,
            max_gap_m: 0.15,
            gap_ratio: 0.5,
            gap_union: false,
        }
    }
}

/// When boxes alone identify the object (the largest label vote names it).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeometricMerge {
    /// Overlap (intersection / smaller box) at least this…
    pub min_overlap: f64,
    /// …and the larger box at most this many times the smaller one's volume (a mug on a
    /// table overlaps the table's box but is far smaller).
    pub max_volume_ratio: f64,
}

impl Default for GeometricMerge {
    fn default() -> Self {
        Self {
            min_overlap: 0.5,
            max_volume_ratio: 3.0,
        }
    }
}

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            min_overlap: 0.2,
            min_feature_similarity: 0.75,
            max_views: 5,
            max_crop_side_px: 160,
            max_crop_bytes: DEFAULT_MAX_CROP_BYTES,
            edge_max_distance_m: 3.5,
            merge_weight_cap: 20,
            max_feedback: 8,
            max_attributes: 16,
            min_box_side_m: 0.05,
            next_to_gap_m: 0.5,
            on_tolerance_m: 0.15,
            geometric_merge: None,
            association_margin_m: 0.0,
            union_extent: false,
            part_merge: None,
        }
    }
}

/// What one call to [`SceneGraph::merge_parts`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PartMergeReport {
    /// Removals and upserts, in application order.
    pub deltas: Vec<GraphDelta>,
    /// (absorbed, survivor) in merge order; a survivor may later be absorbed itself.
    pub absorbed: Vec<(NodeId, NodeId)>,
}

impl PartMergeReport {
    /// Where `id` lives now (itself if it was not absorbed).
    pub fn resolve(&self, mut id: NodeId) -> NodeId {
        for &(absorbed, survivor) in &self.absorbed {
            if absorbed == id {
                id = survivor;
            }
        }
        id
    }
}

/// What one call to [`SceneGraph::integrate`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct IntegrationReport {
    /// Node each detection went to, in detection order.
    pub assigned: Vec<NodeId>,
    /// Nodes created by this frame.
    pub created: Vec<NodeId>,
    /// Deltas emitted (already applied to the graph).
    pub deltas: Vec<GraphDelta>,
}

/// The scene graph. Serialisable as a snapshot for late-joining replicas.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SceneGraph {
    nodes: BTreeMap<NodeId, SceneNode>,
    edges: BTreeMap<(NodeId, NodeId), SceneEdge>,
    next_id: u64,
    /// Number of deltas applied so far.
    revision: u64,
}

impl SceneGraph {
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of deltas applied so far (a snapshot plus the deltas after its revision
    /// rebuild the graph).
    pub fn revision(&self) -> u64 {
        self.revision
    }

    pub fn node(&self, id: NodeId) -> Option<&SceneNode> {
        self.nodes.get(&id)
    }

    /// Nodes in id order.
    pub fn nodes(&self) -> impl Iterator<Item = &SceneNode> {
        self.nodes.values()
    }

    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Edges in key order.
    pub fn edges(&self) -> impl Iterator<Item = &SceneEdge> {
        self.edges.values()
    }

    pub fn edge_count(&self) -> usize {
        self.edges.len()
    }

    /// The edge between two nodes, if any (either direction).
    pub fn edge(&self, a: NodeId, b: NodeId) -> Option<&SceneEdge> {
        self.edges.get(&edge_key(a, b))
    }

    /// One-hop neighbours of a node, in id order.
    pub fn neighbours(&self, id: NodeId) -> Vec<NodeId> {
        let mut out: Vec<NodeId> = self
            .edges
            .keys()
            .filter_map(|&(a, b)| {
                if a == id {
                    Some(b)
                } else if b == id {
                    Some(a)
                } else {
                    None
                }
            })
            .collect();
        out.sort();
        out.dedup();
        out
    }

    /// Apply one delta. Upserts are idempotent; edges and verification updates need their
    /// nodes to exist.
    pub fn apply(&mut self, delta: &GraphDelta) -> Result<(), GraphError> {
        match delta {
            GraphDelta::UpsertNode(node) => {
                self.next_id = self.next_id.max(node.id.0.saturating_add(1));
                self.nodes.insert(node.id, node.clone());
            }
            GraphDelta::RemoveNode(id) => {
                let node = self.nodes.get(id).ok_or(GraphError::UnknownNode(*id))?;
                if node.was_ever_rejected() {
                    return Err(GraphError::RejectedNodeKept(*id));
                }
                self.nodes.remove(id);
                self.edges.retain(|&(a, b), _| a != *id && b != *id);
            }
            GraphDelta::UpsertEdge(edge) => {
                if edge.source == edge.target {
                    return Err(GraphError::SelfEdge(edge.source));
                }
                for id in [edge.source, edge.target] {
                    if !self.nodes.contains_key(&id) {
                        return Err(GraphError::UnknownNode(id));
                    }
                }
                self.edges.insert(edge.key(), *edge);
            }
            GraphDelta::VerificationUpdate { node, record } => {
                let n = self
                    .nodes
                    .get_mut(node)
                    .ok_or(GraphError::UnknownNode(*node))?;
                n.verification.insert(record.goal, record.clone());
            }
        }
        self.revision += 1;
        Ok(())
    }

    /// Associate one frame's detections (§II-B1): each detection merges into the best
    /// existing node whose box overlaps it enough and whose feature is similar enough
    /// (same category when either feature is missing), or becomes a new node. Then every
    /// pair of nodes seen in this frame within `edge_max_distance_m` gets its edge
    /// (re)labelled. Detections with non-finite geometry are skipped.
    pub fn integrate(
        &mut self,
        config: &GraphConfig,
        frame_seq: u64,
        detections: &[Detection],
    ) -> IntegrationReport {
        let mut report = IntegrationReport::default();
        let mut touched: BTreeMap<NodeId, SceneNode> = BTreeMap::new();
        let mut next_id = self.next_id;
        for det in detections {
            if !(det.centroid_world.coords.iter().all(|v| v.is_finite())
                && det
                    .extent_world_m
                    .iter()
                    .all(|v| v.is_finite() && *v >= 0.0))
            {
                continue;
            }
            let best = self
                .nodes
                .keys()
                .chain(touched.keys())
                .collect::<BTreeSet<_>>()
                .into_iter()
                .filter_map(|id| {
                    let node = touched.get(id).or_else(|| self.nodes.get(id))?;
                    association_score(config, node, det).map(|s| (*id, s))
                })
                .fold(None::<(NodeId, f64)>, |best, (id, s)| match best {
                    Some((_, bs)) if bs >= s => best,
                    _ => Some((id, s)),
                });
            let id = match best {
                Some((id, _)) => {
                    let node = touched
                        .remove(&id)
                        .or_else(|| self.nodes.get(&id).cloned())
                        .unwrap_or_else(|| new_node(config, id, det, frame_seq));
                    let merged = merge_detection(config, node, det, frame_seq);
                    touched.insert(id, merged);
                    id
                }
                None => {
                    let id = NodeId(next_id);
                    next_id += 1;
                    let mut node = new_node(config, id, det, frame_seq);
                    node.views.truncate(config.max_views);
                    touched.insert(id, node);
                    report.created.push(id);
                    id
                }
            };
            report.assigned.push(id);
        }
        let seen: Vec<SceneNode> = touched.into_values().collect();
        for node in &seen {
            report.deltas.push(GraphDelta::UpsertNode(node.clone()));
        }
        for (i, a) in seen.iter().enumerate() {
            for b in &seen[i + 1..] {
                let distance_m = (a.position_m - b.position_m).norm();
                if distance_m > config.edge_max_distance_m {
                    continue;
                }
                let (source, target, relation) = relation_between(config, a, b);
                let edge = SceneEdge {
                    source,
                    target,
                    relation,
                    distance_m,
                };
                if self.edge(a.id, b.id) != Some(&edge) {
                    report.deltas.push(GraphDelta::UpsertEdge(edge));
                }
            }
        }
        for delta in &report.deltas {
            // Nodes were upserted before the edges that reference them.
            let applied = self.apply(delta);
            debug_assert!(applied.is_ok(), "{applied:?}");
        }
        report
    }

    /// Record one verification answer for `node` and `goal` (§II-C4). A rejection
    /// (No-Confirmed) is final for the goal.
    pub fn record_verification(
        &mut self,
        config: &GraphConfig,
        node: NodeId,
        goal: GoalId,
        feedback: ViewFeedback,
    ) -> Result<GraphDelta, GraphError> {
        let n = self.nodes.get(&node).ok_or(GraphError::UnknownNode(node))?;
        let mut record = n
            .verification
            .get(&goal)
            .cloned()
            .unwrap_or(VerificationRecord {
                goal,
                count: 0,
                outcome: feedback.outcome,
                feedback: Vec::new(),
            });
        record.count = record.count.saturating_add(1);
        if !record.is_rejected() {
            record.outcome = feedback.outcome;
        }
        record.feedback.push(feedback);
        let excess = record.feedback.len().saturating_sub(config.max_feedback);
        record.feedback.drain(..excess);
        let delta = GraphDelta::VerificationUpdate { node, record };
        self.apply(&delta)?;
        Ok(delta)
    }

    /// Merges nodes that are parts of one object (see [`PartMerge`]): each node in
    /// `touched` (e.g. the nodes a frame's detections went to) absorbs every other node
    /// with its label whose padded box overlaps its own, when the union stays within
    /// `max_side_m`. Of two, the node with more observations survives (the lower id on a
    /// tie); it takes the union box, the summed votes and counts, the views and the
    /// observation-weighted feature. A node with a verification record is never absorbed
    /// (its evidence stays where reasoning recorded it). Returns the deltas applied: the
    /// survivor's upsert after each removal, and which node went into which.
    pub fn merge_parts(
        &mut self,
        config: &GraphConfig,
        touched: &[NodeId],
        grid: Option<&OccupancyGrid>,
    ) -> PartMergeReport {
        let mut report = PartMergeReport::default();
        let Some(rule) = config.part_merge else {
            return report;
        };
        let mut queue: Vec<NodeId> = touched.to_vec();
        queue.sort();
        queue.dedup();
        while let Some(id) = queue.pop() {
            let Some(node) = self.nodes.get(&id) else {
                continue;
            };
            let partner = self
                .nodes
                .values()
                .filter(|other| other.id != id && other.category == node.category)
                .find_map(|other| {
                    parts_of_one(config, &rule, node, other, grid).map(|kind| (other.id, kind))
                });
            let Some((other, kind)) = partner else {
                continue;
            };
            let (a, b) = (&self.nodes[&id], &self.nodes[&other]);
            // The verified one (at most one is: `parts_of_one`) survives, else the
            // better observed.
            let a_wins = (
                !a.verification.is_empty(),
                a.observation_count,
                std::cmp::Reverse(a.id),
            ) >= (
                !b.verification.is_empty(),
                b.observation_count,
                std::cmp::Reverse(b.id),
            );
            let (keep, absorb) = if a_wins { (id, other) } else { (other, id) };
            let union = kind == PartsSeen::Overlapping || rule.gap_union;
            let merged = absorb_node(config, &self.nodes[&keep], &self.nodes[&absorb], union);
            let removal = GraphDelta::RemoveNode(absorb);
            let upsert = GraphDelta::UpsertNode(merged);
            if self.apply(&removal).is_ok() && self.apply(&upsert).is_ok() {
                report.deltas.push(removal);
                report.deltas.push(upsert);
                report.absorbed.push((absorb, keep));
                // The grown box may now meet further parts.
                queue.push(keep);
            }
        }
        report
    }

    /// Bytes of pixels in every view's crop.
    pub fn crop_bytes(&self) -> usize {
        self.nodes
            .values()
            .flat_map(|n| &n.views)
            .filter_map(|v| v.crop.as_ref())
            .map(|c| c.rgb.len())
            .sum()
    }

    /// Drops crops until the graph's crops fit [`GraphConfig::max_crop_bytes`]; returns
    /// the upserts of the nodes that lost one (applied). The views themselves stay (pose,
    /// box, quality). The first to go are the views of lowest rank in their node (a
    /// node's fifth view before any node's fourth, …, its best view last), the oldest
    /// first among equals, then the lower node id: every node keeps its best view's
    /// picture for as long as the budget allows, and the order depends on nothing but
    /// the graph.
    pub fn bound_crops(&mut self, config: &GraphConfig) -> Vec<GraphDelta> {
        let budget = config.max_crop_bytes;
        let mut total = self.crop_bytes();
        if budget == 0 || total <= budget {
            return Vec::new();
        }
        let mut candidates: Vec<(std::cmp::Reverse<usize>, u64, NodeId, usize, usize)> = self
            .nodes
            .values()
            .flat_map(|node| {
                node.views
                    .iter()
                    .enumerate()
                    .filter_map(move |(rank, view)| {
                        let bytes = view.crop.as_ref()?.rgb.len();
                        Some((
                            std::cmp::Reverse(rank),
                            view.frame_seq,
                            node.id,
                            rank,
                            bytes,
                        ))
                    })
            })
            .collect();
        candidates.sort();
        let mut stripped: BTreeMap<NodeId, SceneNode> = BTreeMap::new();
        for (_, _, id, rank, bytes) in candidates {
            if total <= budget {
                break;
            }
            let node = match stripped.entry(id) {
                std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
                std::collections::btree_map::Entry::Vacant(e) => match self.nodes.get(&id) {
                    Some(node) => e.insert(node.clone()),
                    None => continue,
                },
            };
            if let Some(view) = node.views.get_mut(rank) {
                view.crop = None;
                total -= bytes;
            }
        }
        let deltas: Vec<GraphDelta> = stripped.into_values().map(GraphDelta::UpsertNode).collect();
        for delta in &deltas {
            let applied = self.apply(delta);
            debug_assert!(applied.is_ok(), "{applied:?}");
        }
        deltas
    }

    /// Remove a node (e.g. a spurious detection) and its edges. Refused for a node that
    /// was ever rejected: its evidence must stay.
    pub fn remove_node(&mut self, id: NodeId) -> Result<GraphDelta, GraphError> {
        let delta = GraphDelta::RemoveNode(id);
        self.apply(&delta)?;
        Ok(delta)
    }
}

/// Same object seen in parts: padded boxes overlap enough and the union is not too long.
fn parts_of_one(
    config: &GraphConfig,
    rule: &PartMerge,
    a: &SceneNode,
    b: &SceneNode,
    grid: Option<&OccupancyGrid>,
) -> Option<PartsSeen> {
    if !a.verification.is_empty() && !b.verification.is_empty() {
        // Neither may be absorbed.
        return None;
    }
    let (lo, hi) = union_corners(a, b);
    if (hi - lo).max() > rule.max_side_m {
        return None;
    }
    let margin = config.association_margin_m.max(0.0);
    let pad = Vector3::repeat(2.0 * margin);
    let overlap = box_overlap(
        config,
        a.position_m,
        a.extent_m + pad,
        b.position_m,
        b.extent_m + pad,
    );
    if overlap >= rule.min_overlap {
        Some(PartsSeen::Overlapping)
    } else if grid.is_some_and(|grid| parts_across_a_gap(rule, margin, a, b, grid)) {
        Some(PartsSeen::AcrossAGap)
    } else {
        None
    }
}

/// Lower and upper corner of the box around both nodes' boxes.
fn union_corners(a: &SceneNode, b: &SceneNode) -> (Vector3<f64>, Vector3<f64>) {
    (
        a.min_corner().coords.inf(&b.min_corner().coords),
        a.max_corner().coords.sup(&b.max_corner().coords),
    )
}

/// How [`parts_of_one`] found two nodes to be one object.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum PartsSeen {
    Overlapping,
    AcrossAGap,
}

/// [`PartMerge::max_gap_m`]: the boxes a short gap apart on the floor plane, at heights
/// that meet, and no cell of the gap observed free.
fn parts_across_a_gap(
    rule: &PartMerge,
    margin: f64,
    a: &SceneNode,
    b: &SceneNode,
    grid: &OccupancyGrid,
) -> bool {
    if rule.max_gap_m <= 0.0 {
        return false;
    }
    let (a_lo, a_hi, b_lo, b_hi) = (
        a.min_corner(),
        a.max_corner(),
        b.min_corner(),
        b.max_corner(),
    );
    if a_lo.z.max(b_lo.z) > a_hi.z.min(b_hi.z) + 2.0 * margin {
        return false;
    }
    // Per floor axis: the interval between the boxes, or their common part if they meet.
    let between = |k: usize| {
        let (inner, outer) = (a_hi[k].min(b_hi[k]), a_lo[k].max(b_lo[k]));
        (inner.min(outer), inner.max(outer), (outer - inner).max(0.0))
    };
    let ((x0, x1, gap_x), (y0, y1, gap_y)) = (between(0), between(1));
    let side = a
        .extent_m
        .x
        .max(a.extent_m.y)
        .max(b.extent_m.x)
        .max(b.extent_m.y);
    if gap_x.hypot(gap_y) > rule.max_gap_m.min(rule.gap_ratio * side) {
        return false;
    }
    // Half a cell more on each side: a gap narrower than a cell still has cells.
    let half = grid.resolution_m() / 2.0;
    let rect = grid.world_rect_to_cells(x0 - half, y0 - half, x1 + half, y1 + half);
    !rect.is_empty()
        && (rect.row0..rect.row1).all(|row| {
            (rect.col0..rect.col1)
                .all(|col| grid.get(CellIndex::new(col, row)) != Some(CellState::Free))
        })
}

/// `keep` with `absorb` folded in (see [`SceneGraph::merge_parts`]).
fn absorb_node(
    config: &GraphConfig,
    keep: &SceneNode,
    absorb: &SceneNode,
    union: bool,
) -> SceneNode {
    let mut node = keep.clone();
    if union {
        let (lo, hi) = union_corners(keep, absorb);
        node.position_m = Point3::from((lo + hi) * 0.5);
        node.extent_m = hi - lo;
    }
    for (label, votes) in &absorb.category_votes {
        *node.category_votes.entry(label.clone()).or_insert(0.0) += votes;
    }
    node.elect_category();
    if keep.feature.len() == absorb.feature.len() && !keep.feature.is_empty() {
        let (wa, wb) = (
            keep.observation_count.max(1) as f32,
            absorb.observation_count.max(1) as f32,
        );
        let mut feature: Vec<f32> = keep
            .feature
            .iter()
            .zip(&absorb.feature)
            .map(|(a, b)| a * wa + b * wb)
            .collect();
        if normalize(&mut feature) {
            node.feature = feature;
        }
    } else if keep.feature.is_empty() {
        node.feature = absorb.feature.clone();
    }
    node.add_evidence(config, &absorb.attributes, absorb.views.iter().cloned());
    node.observation_count = keep
        .observation_count
        .saturating_add(absorb.observation_count);
    node.first_seen_seq = keep.first_seen_seq.min(absorb.first_seen_seq);
    node.last_seen_seq = keep.last_seen_seq.max(absorb.last_seen_seq);
    node
}

/// `view` with its crop within [`GraphConfig::max_crop_side_px`].
fn bounded_view(config: &GraphConfig, mut view: ObservationView) -> ObservationView {
    if let Some(crop) = &view.crop
        && config.max_crop_side_px > 0
        && crop.width.max(crop.height) > config.max_crop_side_px
    {
        view.crop = Some(crop.fitted(config.max_crop_side_px));
    }
    view
}

fn new_node(config: &GraphConfig, id: NodeId, det: &Detection, frame_seq: u64) -> SceneNode {
    let mut feature = det.feature.clone();
    if !normalize(&mut feature) {
        feature.clear();
    }
    let mut attributes = det.attributes.clone();
    attributes.sort();
    attributes.dedup();
    SceneNode {
        id,
        category: det.category.clone(),
        category_votes: BTreeMap::from([(det.category.clone(), det.score.max(0.0))]),
        attributes,
        position_m: det.centroid_world,
        extent_m: det.extent_world_m,
        feature,
        views: vec![bounded_view(config, det.view.clone())],
        observation_count: 1,
        first_seen_seq: frame_seq,
        last_seen_seq: frame_seq,
        verification: BTreeMap::new(),
    }
}

/// Overlap of two axis-aligned boxes: intersection volume / smaller volume.
fn box_overlap(
    config: &GraphConfig,
    a_center: Point3<f64>,
    a_extent: Vector3<f64>,
    b_center: Point3<f64>,
    b_extent: Vector3<f64>,
) -> f64 {
    let side = |e: f64| e.max(config.min_box_side_m);
    let mut inter = 1.0;
    let (mut va, mut vb) = (1.0, 1.0);
    for k in 0..3 {
        let (ea, eb) = (side(a_extent[k]), side(b_extent[k]));
        let lo = (a_center[k] - ea / 2.0).max(b_center[k] - eb / 2.0);
        let hi = (a_center[k] + ea / 2.0).min(b_center[k] + eb / 2.0);
        inter *= (hi - lo).max(0.0);
        va *= ea;
        vb *= eb;
    }
    inter / va.min(vb)
}

/// Association score of a detection with a node, `None` if a gate fails.
fn association_score(config: &GraphConfig, node: &SceneNode, det: &Detection) -> Option<f64> {
    let pad = Vector3::repeat(2.0 * config.association_margin_m.max(0.0));
    let overlap = box_overlap(
        config,
        node.position_m,
        node.extent_m + pad,
        det.centroid_world,
        det.extent_world_m + pad,
    );
    if overlap < config.min_overlap {
        return None;
    }
    let similarity = match cosine_similarity(&node.feature, &det.feature) {
        Some(s) if s >= config.min_feature_similarity => f64::from(s),
        None if node.category == det.category => 1.0,
        // Disagreeing features: only a near-coincident box of a similar size merges, and
        // it ranks below every node whose features agree.
        _ => match config.geometric_merge {
            Some(g)
                if overlap >= g.min_overlap
                    && volume_ratio(config, node.extent_m, det.extent_world_m)
                        <= g.max_volume_ratio =>
            {
                0.0
            }
            _ => return None,
        },
    };
    Some(overlap + similarity)
}

/// Larger box volume over the smaller one (sides at least `min_box_side_m`).
fn volume_ratio(config: &GraphConfig, a: Vector3<f64>, b: Vector3<f64>) -> f64 {
    let volume = |e: Vector3<f64>| {
        e.iter()
            .map(|v| v.max(config.min_box_side_m))
            .product::<f64>()
    };
    let (va, vb) = (volume(a), volume(b));
    va.max(vb) / va.min(vb)
}

fn merge_detection(
    config: &GraphConfig,
    mut node: SceneNode,
    det: &Detection,
    frame_seq: u64,
) -> SceneNode {
    let w = f64::from(node.observation_count.min(config.merge_weight_cap).max(1));
    if config.union_extent {
        let lo = (node.position_m - node.extent_m * 0.5)
            .coords
            .inf(&(det.centroid_world - det.extent_world_m * 0.5).coords);
        let hi = (node.position_m + node.extent_m * 0.5)
            .coords
            .sup(&(det.centroid_world + det.extent_world_m * 0.5).coords);
        node.position_m = Point3::from((lo + hi) * 0.5);
        node.extent_m = hi - lo;
    } else {
        node.position_m =
            Point3::from((node.position_m.coords * w + det.centroid_world.coords) / (w + 1.0));
        node.extent_m = (node.extent_m * w + det.extent_world_m) / (w + 1.0);
    }
    let mut det_feature = det.feature.clone();
    // A detection merged by geometry alone (another label) votes but does not pull the
    // node's feature toward its label; the feature follows the winning label instead.
    let agrees = match cosine_similarity(&node.feature, &det.feature) {
        Some(s) => s >= config.min_feature_similarity,
        None => true,
    };
    let previous_category = node.category.clone();
    if agrees && normalize(&mut det_feature) {
        if node.feature.len() == det_feature.len() {
            let wf = w as f32;
            for (z, x) in node.feature.iter_mut().zip(&det_feature) {
                *z = (*z * wf + x) / (wf + 1.0);
            }
            if !normalize(&mut node.feature) {
                node.feature = det_feature;
            }
        } else if node.feature.is_empty() {
            node.feature = det_feature;
        }
    }
    *node
        .category_votes
        .entry(det.category.clone())
        .or_insert(0.0) += det.score.max(0.0);
    node.elect_category();
    if !agrees && node.category != previous_category && node.category == det.category {
        // The votes now name the detection's label: take its feature.
        let mut feature = det.feature.clone();
        if normalize(&mut feature) {
            node.feature = feature;
        }
    }
    node.add_evidence(config, &det.attributes, std::iter::once(det.view.clone()));
    node.observation_count = node.observation_count.saturating_add(1);
    node.first_seen_seq = node.first_seen_seq.min(frame_seq);
    node.last_seen_seq = node.last_seen_seq.max(frame_seq);
    node
}

/// Label a pair by geometry: `In` (mostly inside the other's box), `On` (bottom at the
/// other's top, centre over its footprint), `NextTo` (footprints within a small gap at
/// overlapping heights), else `Near`. Returns (source, target, relation).
fn relation_between(
    config: &GraphConfig,
    a: &SceneNode,
    b: &SceneNode,
) -> (NodeId, NodeId, SpatialRelation) {
    let volume = |n: &SceneNode| {
        n.extent_m
            .iter()
            .map(|e| e.max(config.min_box_side_m))
            .product::<f64>()
    };
    let inside = |s: &SceneNode, t: &SceneNode| {
        volume(s) < volume(t)
            && box_overlap(config, s.position_m, s.extent_m, t.position_m, t.extent_m) >= 0.8
    };
    let on = |s: &SceneNode, t: &SceneNode| {
        let (s_min, t_min, t_max) = (s.min_corner(), t.min_corner(), t.max_corner());
        (s_min.z - t_max.z).abs() <= config.on_tolerance_m
            && s.position_m.x >= t_min.x
            && s.position_m.x <= t_max.x
            && s.position_m.y >= t_min.y
            && s.position_m.y <= t_max.y
    };
    for (s, t) in [(a, b), (b, a)] {
        if inside(s, t) {
            return (s.id, t.id, SpatialRelation::In);
        }
    }
    for (s, t) in [(a, b), (b, a)] {
        if on(s, t) {
            return (s.id, t.id, SpatialRelation::On);
        }
    }
    let (a_min, a_max, b_min, b_max) = (
        a.min_corner(),
        a.max_corner(),
        b.min_corner(),
        b.max_corner(),
    );
    let gap = |lo1: f64, hi1: f64, lo2: f64, hi2: f64| (lo2 - hi1).max(lo1 - hi2).max(0.0);
    let gap_xy =
        gap(a_min.x, a_max.x, b_min.x, b_max.x).hypot(gap(a_min.y, a_max.y, b_min.y, b_max.y));
    let z_overlap = a_min.z < b_max.z && b_min.z < a_max.z;
    let relation = if gap_xy <= config.next_to_gap_m && z_overlap {
        SpatialRelation::NextTo
    } else {
        SpatialRelation::Near
    };
    (a.id, b.id, relation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::t_world_camera;
    use crate::detection::ImageCrop;
    use proptest::prelude::*;

    fn det(
        category: &str,
        x: f64,
        y: f64,
        z: f64,
        size: f64,
        feature: Vec<f32>,
        seq: u64,
    ) -> Detection {
        Detection {
            category: category.into(),
            attributes: vec![],
            score: 0.9,
            centroid_world: Point3::new(x, y, z),
            extent_world_m: Vector3::new(size, size, size),
            feature,
            view: ObservationView {
                frame_seq: seq,
                t_world_camera: t_world_camera(0.0, 0.0, 0.0, 1.2),
                bbox_px: [0, 0, 10, 10],
                quality: (seq % 7) as f32,
                crop: None,
            },
        }
    }

    #[test]
    fn kept_views_carry_crops_of_at_most_max_crop_side_px() {
        let cfg = GraphConfig::default();
        let crop = |w: u32, h: u32| ImageCrop {
            width: w,
            height: h,
            rgb: vec![200; (w * h * 3) as usize],
        };
        let mut big = det("sofa", 1.0, 1.0, 0.4, 0.8, vec![1.0, 0.0], 1);
        big.view.crop = Some(crop(400, 300));
        let mut g = SceneGraph::new();
        let report = g.integrate(&cfg, 1, &[big.clone()]);
        let id = report.created[0];
        let kept = g.node(id).expect("node").views[0]
            .crop
            .clone()
            .expect("crop");
        assert_eq!((kept.width, kept.height), (160, 120));
        assert!(kept.rgb.iter().all(|&v| v == 200), "a flat crop stays flat");
        // A merged view is bounded too; a small one is kept exactly.
        let mut again = big.clone();
        again.view.frame_seq = 2;
        again.view.quality = 9.0;
        again.view.crop = Some(crop(640, 100));
        let mut small = big;
        small.view.frame_seq = 3;
        small.view.quality = 8.0;
        small.view.crop = Some(crop(90, 60));
        g.integrate(&cfg, 2, &[again]);
        g.integrate(&cfg, 3, &[small]);
        let sizes: Vec<(u32, u32)> = g
            .node(id)
            .expect("node")
            .views
            .iter()
            .filter_map(|v| v.crop.as_ref().map(|c| (c.width, c.height)))
            .collect();
        assert_eq!(sizes, vec![(160, 25), (90, 60), (160, 120)]);
        // 0 keeps crops as detected.
        let raw = GraphConfig {
            max_crop_side_px: 0,
            ..GraphConfig::default()
        };
        let mut whole = det("bed", 4.0, 4.0, 0.4, 0.8, vec![0.0, 1.0], 4);
        whole.view.crop = Some(crop(400, 300));
        let mut g = SceneGraph::new();
        let id = g.integrate(&raw, 4, &[whole]).created[0];
        let kept = g.node(id).expect("node").views[0]
            .crop
            .clone()
            .expect("crop");
        assert_eq!((kept.width, kept.height), (400, 300));
    }

    #[test]
    fn the_graphs_crops_stay_within_their_budget_lowest_ranked_views_first() {
        // 10×10 crops: 300 bytes each. Two nodes with three views each: 1 800 bytes.
        let cfg = GraphConfig {
            max_crop_bytes: 1000,
            ..GraphConfig::default()
        };
        let crop = || ImageCrop {
            width: 10,
            height: 10,
            rgb: vec![7; 300],
        };
        let mut g = SceneGraph::new();
        let unbounded = GraphConfig {
            max_crop_bytes: 0,
            ..cfg.clone()
        };
        for seq in 1..=3u64 {
            let mut sofa = det("sofa", 1.0, 1.0, 0.4, 0.8, vec![1.0, 0.0], seq);
            let mut lamp = det("lamp", 3.0, 1.0, 0.4, 0.3, vec![0.0, 1.0], seq);
            sofa.view.quality = seq as f32;
            lamp.view.quality = seq as f32;
            sofa.view.crop = Some(crop());
            lamp.view.crop = Some(crop());
            g.integrate(&unbounded, seq, &[sofa, lamp]);
        }
        assert_eq!(g.crop_bytes(), 1800);
        assert!(g.bound_crops(&unbounded).is_empty(), "0 is no bound");
        let mut replica = g.clone();
        let deltas = g.bound_crops(&cfg);
        // 1 800 → 1 200 (both third views) → 900 (the older second view: the sofa's, id 0).
        assert_eq!(g.crop_bytes(), 900);
        let with_crops = |g: &SceneGraph, id: u64| -> Vec<bool> {
            g.node(NodeId(id))
                .expect("node")
                .views
                .iter()
                .map(|v| v.crop.is_some())
                .collect()
        };
        assert_eq!(with_crops(&g, 0), [true, false, false]);
        assert_eq!(with_crops(&g, 1), [true, true, false]);
        assert_eq!(
            g.node(NodeId(0)).expect("sofa").views.len(),
            3,
            "views stay"
        );
        // The upserts carry the change to a replica.
        assert_eq!(deltas.len(), 2);
        for delta in &deltas {
            replica.apply(delta).expect("applies");
        }
        assert!(replica.nodes().eq(g.nodes()));
        // Within budget nothing more happens; a tiny budget strips even the best views.
        assert!(g.bound_crops(&cfg).is_empty());
        let tiny = GraphConfig {
            max_crop_bytes: 1,
            ..cfg
        };
        g.bound_crops(&tiny);
        assert_eq!(g.crop_bytes(), 0);
    }

    #[test]
    fn parts_seen_apart_merge_when_no_floor_lies_between() {
        let cfg = GraphConfig {
            part_merge: Some(PartMerge::default()),
            ..GraphConfig::default()
        };
        // Two faces of one bed, 0.6 m boxes whose padded boxes do not meet: centres 0.72 m
        // apart leave a 0.12 m gap.
        let parts = |g: &mut SceneGraph, label: &str, size: f64, gap: f64| {
            // The first part is detected twice (it survives), the second once.
            for seq in 1..=2 {
                g.integrate(
                    &cfg,
                    seq,
                    &[det(label, 1.0, 1.0, 0.3, size, vec![1.0, 0.0], seq)],
                );
            }
            g.integrate(
                &cfg,
                3,
                &[det(
                    label,
                    1.0 + size + gap,
                    1.0,
                    0.3,
                    size,
                    vec![0.0, 1.0],
                    3,
                )],
            )
            .assigned
        };
        let grid_with_gap = |state: CellState| {
            let mut grid = OccupancyGrid::new(0.0, 0.0, 0.05, 60, 60).unwrap();
            grid.fill_world_rect(0.0, 0.0, 3.0, 3.0, CellState::Obstacle);
            grid.fill_world_rect(1.25, 0.0, 1.4, 3.0, state);
            grid
        };
        let mut g = SceneGraph::new();
        let touched = parts(&mut g, "bed", 0.6, 0.12);
        assert_eq!(g.node_count(), 2);
        assert!(
            g.merge_parts(&cfg, &touched, None).absorbed.is_empty(),
            "without a grid only overlapping boxes merge"
        );
        let report = g.merge_parts(&cfg, &touched, Some(&grid_with_gap(CellState::Obstacle)));
        assert_eq!(report.absorbed.len(), 1, "the bed lies in the gap");
        let n = g.nodes().next().unwrap();
        assert_eq!(n.observation_count, 3);
        // The survivor keeps its own box (`gap_union` off).
        assert!((n.position_m.x - 1.0).abs() < 1e-9 && (n.extent_m.x - 0.6).abs() < 1e-9);
        // Unknown cells in the gap (nothing seen there) do not separate either.
        let mut g = SceneGraph::new();
        let touched = parts(&mut g, "bed", 0.6, 0.12);
        let unknown = OccupancyGrid::new(0.0, 0.0, 0.05, 60, 60).unwrap();
        assert_eq!(
            g.merge_parts(&cfg, &touched, Some(&unknown)).absorbed.len(),
            1
        );
        // Two armchairs with floor seen between them stay two.
        let mut g = SceneGraph::new();
        let touched = parts(&mut g, "armchair", 0.6, 0.12);
        let free = grid_with_gap(CellState::Free);
        assert!(
            g.merge_parts(&cfg, &touched, Some(&free))
                .absorbed
                .is_empty()
        );
        // A gap wider than `max_gap_m`, or wide against the boxes (two mugs on one
        // counter): no merge.
        let solid = grid_with_gap(CellState::Obstacle);
        let mut g = SceneGraph::new();
        let touched = parts(&mut g, "bed", 0.6, 0.25);
        assert!(
            g.merge_parts(&cfg, &touched, Some(&solid))
                .absorbed
                .is_empty()
        );
        let mut g = SceneGraph::new();
        let touched = parts(&mut g, "mug", 0.08, 0.1);
        assert!(
            g.merge_parts(&cfg, &touched, Some(&solid))
                .absorbed
                .is_empty()
        );
        // With `gap_union` the survivor grows to the union.
        let union = GraphConfig {
            part_merge: Some(PartMerge {
                gap_union: true,
                ..PartMerge::default()
            }),
            ..cfg.clone()
        };
        let mut g = SceneGraph::new();
        let touched = parts(&mut g, "bed", 0.6, 0.12);
        assert_eq!(
            g.merge_parts(&union, &touched, Some(&solid)).absorbed.len(),
            1
        );
        let n = g.nodes().next().unwrap();
        assert!((n.extent_m.x - 1.32).abs() < 1e-9, "{}", n.extent_m.x);
    }

    #[test]
    fn parts_of_one_object_merge_and_separate_objects_do_not() {
        let cfg = GraphConfig {
            part_merge: Some(PartMerge::default()),
            ..GraphConfig::default()
        };
        let mut g = SceneGraph::new();
        // Two faces of one desk seen in two frames: boxes 0.6 m apart in x: they overlap
        // by a quarter, but their features disagree, so association keeps them apart, each 0.8 m wide.
        let a = g.integrate(
            &cfg,
            1,
            &[det("desk", 1.0, 1.0, 0.4, 0.8, vec![1.0, 0.0], 1)],
        );
        let b = g.integrate(
            &cfg,
            2,
            &[det("desk", 1.6, 1.0, 0.4, 0.8, vec![0.0, 1.0], 2)],
        );
        assert_eq!(g.node_count(), 2, "features disagree: two nodes at first");
        // A third view sees more of the first part: that node now has two observations.
        g.integrate(
            &cfg,
            3,
            &[det("desk", 1.0, 1.0, 0.4, 0.8, vec![1.0, 0.0], 3)],
        );
        let (first, second) = (a.created[0], b.created[0]);
        let report = g.merge_parts(&cfg, &[second], None);
        assert_eq!(
            report.absorbed,
            vec![(second, first)],
            "the better observed survives"
        );
        assert_eq!(report.resolve(second), first);
        assert_eq!(report.resolve(first), first);
        assert_eq!(g.node_count(), 1);
        let n = g.node(first).unwrap();
        assert_eq!(n.observation_count, 3);
        // The union box: x from 0.6 to 2.0.
        assert!((n.extent_m.x - 1.4).abs() < 1e-9 && (n.position_m.x - 1.3).abs() < 1e-9);
        assert!(matches!(report.deltas[0], GraphDelta::RemoveNode(id) if id == second));
        assert!(matches!(&report.deltas[1], GraphDelta::UpsertNode(n) if n.id == first));
        // Another label, or a union longer than max_side_m, or disjoint boxes: no merge.
        let mut h = SceneGraph::new();
        h.integrate(
            &cfg,
            1,
            &[det("chair", 1.0, 1.0, 0.4, 0.5, vec![1.0, 0.0], 1)],
        );
        let t = h.integrate(
            &cfg,
            2,
            &[det("desk", 1.3, 1.0, 0.4, 0.5, vec![0.0, 1.0], 2)],
        );
        assert!(h.merge_parts(&cfg, &t.assigned, None).absorbed.is_empty());
        let long = GraphConfig {
            part_merge: Some(PartMerge {
                max_side_m: 1.0,
                ..PartMerge::default()
            }),
            ..cfg.clone()
        };
        let mut k = SceneGraph::new();
        k.integrate(
            &long,
            1,
            &[det("sofa", 1.0, 1.0, 0.4, 0.8, vec![1.0, 0.0], 1)],
        );
        let t = k.integrate(
            &long,
            2,
            &[det("sofa", 1.6, 1.0, 0.4, 0.8, vec![0.0, 1.0], 2)],
        );
        assert!(k.merge_parts(&long, &t.assigned, None).absorbed.is_empty());
        let t = k.integrate(
            &long,
            3,
            &[det("sofa", 5.0, 1.0, 0.4, 0.8, vec![1.0, 0.0], 3)],
        );
        assert!(k.merge_parts(&long, &t.assigned, None).absorbed.is_empty());
        // Off by default.
        let mut off = SceneGraph::new();
        off.integrate(
            &GraphConfig::default(),
            1,
            &[det("desk", 1.0, 1.0, 0.4, 0.8, vec![1.0, 0.0], 1)],
        );
        let t = off.integrate(
            &GraphConfig::default(),
            2,
            &[det("desk", 1.6, 1.0, 0.4, 0.8, vec![0.0, 1.0], 2)],
        );
        assert_eq!(
            off.merge_parts(&GraphConfig::default(), &t.assigned, None),
            PartMergeReport::default()
        );
    }

    #[test]
    fn a_verified_part_survives_and_two_verified_parts_stay_apart() {
        let cfg = GraphConfig {
            part_merge: Some(PartMerge::default()),
            ..GraphConfig::default()
        };
        let feedback = |outcome| ViewFeedback {
            pose_m_rad: [0.0, 0.0, 0.0],
            outcome,
            note: String::new(),
        };
        let mut g = SceneGraph::new();
        let a = g.integrate(
            &cfg,
            1,
            &[det("bed", 1.0, 1.0, 0.4, 0.8, vec![1.0, 0.0], 1)],
        );
        g.integrate(
            &cfg,
            2,
            &[det("bed", 1.0, 1.0, 0.4, 0.8, vec![1.0, 0.0], 2)],
        );
        let b = g.integrate(
            &cfg,
            3,
            &[det("bed", 1.6, 1.0, 0.4, 0.8, vec![0.0, 1.0], 3)],
        );
        let (seen_twice, verified) = (a.created[0], b.created[0]);
        g.record_verification(
            &cfg,
            verified,
            GoalId(1),
            feedback(VerificationOutcome::NoUncertain),
        )
        .unwrap();
        let report = g.merge_parts(&cfg, &[seen_twice], None);
        assert_eq!(
            report.absorbed,
            vec![(seen_twice, verified)],
            "the verified one keeps its id"
        );
        assert!(
            g.node(verified)
                .unwrap()
                .verification
                .contains_key(&GoalId(1))
        );
        // Both verified: neither is absorbed.
        let mut h = SceneGraph::new();
        let a = h.integrate(
            &cfg,
            1,
            &[det("bed", 1.0, 1.0, 0.4, 0.8, vec![1.0, 0.0], 1)],
        );
        let b = h.integrate(
            &cfg,
            2,
            &[det("bed", 1.6, 1.0, 0.4, 0.8, vec![0.0, 1.0], 2)],
        );
        for id in [a.created[0], b.created[0]] {
            h.record_verification(
                &cfg,
                id,
                GoalId(1),
                feedback(VerificationOutcome::NoConfirmed),
            )
            .unwrap();
        }
        assert!(h.merge_parts(&cfg, &b.assigned, None).absorbed.is_empty());
        assert_eq!(h.node_count(), 2);
    }

    #[test]
    fn association_merges_overlapping_similar_detections() {
        let cfg = GraphConfig::default();
        let mut g = SceneGraph::new();
        let r1 = g.integrate(
            &cfg,
            1,
            &[det("chair", 1.0, 1.0, 0.5, 0.6, vec![1.0, 0.0], 1)],
        );
        assert_eq!(r1.created, vec![NodeId(0)]);
        let r2 = g.integrate(
            &cfg,
            2,
            &[det("chair", 1.1, 1.0, 0.5, 0.6, vec![0.9, 0.1], 2)],
        );
        assert!(r2.created.is_empty());
        assert_eq!(r2.assigned, vec![NodeId(0)]);
        let n = g.node(NodeId(0)).unwrap();
        assert_eq!(n.observation_count, 2);
        assert!((n.position_m.x - 1.05).abs() < 1e-9);
        // Dissimilar feature at the same place: a new node.
        let r3 = g.integrate(
            &cfg,
            3,
            &[det("plant", 1.0, 1.0, 0.5, 0.6, vec![0.0, 1.0], 3)],
        );
        assert_eq!(r3.created, vec![NodeId(1)]);
        // Far away: a new node.
        let r4 = g.integrate(
            &cfg,
            4,
            &[det("chair", 5.0, 1.0, 0.5, 0.6, vec![1.0, 0.0], 4)],
        );
        assert_eq!(r4.created, vec![NodeId(2)]);
    }

    #[test]
    fn co_visible_objects_get_labelled_edges() {
        let cfg = GraphConfig::default();
        let mut g = SceneGraph::new();
        let table = Detection {
            extent_world_m: Vector3::new(1.2, 0.8, 0.75),
            ..det("table", 2.0, 2.0, 0.375, 1.0, vec![1.0, 0.0, 0.0], 1)
        };
        let mug = det("mug", 2.1, 2.0, 0.80, 0.1, vec![0.0, 1.0, 0.0], 1);
        let chair = det("chair", 2.0, 2.85, 0.45, 0.5, vec![0.0, 0.0, 1.0], 1);
        let far = det("sofa", 9.0, 2.0, 0.4, 1.0, vec![0.5, 0.5, 0.0], 1);
        g.integrate(&cfg, 1, &[table, mug, chair, far]);
        let on = g.edge(NodeId(0), NodeId(1)).unwrap();
        assert_eq!(
            (on.source, on.target, on.relation),
            (NodeId(1), NodeId(0), SpatialRelation::On)
        );
        assert_eq!(
            g.edge(NodeId(0), NodeId(2)).unwrap().relation,
            SpatialRelation::NextTo
        );
        assert!(g.edge(NodeId(0), NodeId(3)).is_none(), "beyond 3.5 m");
        assert_eq!(g.neighbours(NodeId(0)), vec![NodeId(1), NodeId(2)]);
    }

    #[test]
    fn rejection_is_final_and_rejected_nodes_are_kept() {
        let cfg = GraphConfig::default();
        let mut g = SceneGraph::new();
        g.integrate(&cfg, 1, &[det("bed", 1.0, 1.0, 0.3, 1.0, vec![], 1)]);
        let fb = |outcome| ViewFeedback {
            pose_m_rad: [0.0, 0.0, 0.0],
            outcome,
            note: String::new(),
        };
        g.record_verification(
            &cfg,
            NodeId(0),
            GoalId(1),
            fb(VerificationOutcome::NoUncertain),
        )
        .unwrap();
        assert!(!g.node(NodeId(0)).unwrap().is_rejected_for(GoalId(1)));
        g.record_verification(
            &cfg,
            NodeId(0),
            GoalId(1),
            fb(VerificationOutcome::NoConfirmed),
        )
        .unwrap();
        g.record_verification(&cfg, NodeId(0), GoalId(1), fb(VerificationOutcome::Yes))
            .unwrap();
        let n = g.node(NodeId(0)).unwrap();
        assert!(n.is_rejected_for(GoalId(1)));
        assert!(!n.is_rejected_for(GoalId(2)));
        assert_eq!(n.verification[&GoalId(1)].count, 3);
        assert_eq!(
            g.remove_node(NodeId(0)),
            Err(GraphError::RejectedNodeKept(NodeId(0)))
        );
        assert!(g.node(NodeId(0)).is_some());
        assert_eq!(
            g.record_verification(&cfg, NodeId(9), GoalId(1), fb(VerificationOutcome::Yes)),
            Err(GraphError::UnknownNode(NodeId(9)))
        );
    }

    #[test]
    fn a_confused_label_on_the_same_box_votes_instead_of_splitting_the_node() {
        let mug = vec![1.0, 0.0];
        let sofa = vec![0.0, 1.0];
        let on = GraphConfig {
            geometric_merge: Some(GeometricMerge::default()),
            ..GraphConfig::default()
        };
        for (config, nodes) in [(GraphConfig::default(), 2), (on, 1)] {
            let mut g = SceneGraph::new();
            for seq in 0..3 {
                g.integrate(
                    &config,
                    seq,
                    &[det("mug", 1.0, 1.0, 0.9, 0.1, mug.clone(), seq)],
                );
            }
            g.integrate(
                &config,
                3,
                &[det("sofa", 1.01, 1.0, 0.9, 0.1, sofa.clone(), 3)],
            );
            assert_eq!(g.node_count(), nodes);
            let n = g.node(NodeId(0)).unwrap();
            assert_eq!(n.category, "mug");
            // The confused label's feature does not pull the node's.
            assert_eq!(n.feature, mug);
        }
        // A mug on a table overlaps the table's box but is far smaller: two nodes.
        let mut g = SceneGraph::new();
        let config = GraphConfig {
            geometric_merge: Some(GeometricMerge::default()),
            ..GraphConfig::default()
        };
        g.integrate(
            &config,
            0,
            &[det("table", 1.0, 1.0, 0.5, 1.0, sofa.clone(), 0)],
        );
        g.integrate(
            &config,
            1,
            &[det("mug", 1.0, 1.0, 0.9, 0.1, mug.clone(), 1)],
        );
        assert_eq!(g.node_count(), 2);
    }

    #[test]
    fn views_are_bounded_and_best_first() {
        let cfg = GraphConfig {
            max_views: 3,
            ..GraphConfig::default()
        };
        let mut g = SceneGraph::new();
        for seq in 0..10 {
            g.integrate(&cfg, seq, &[det("tv", 1.0, 1.0, 1.0, 0.5, vec![1.0], seq)]);
        }
        let n = g.node(NodeId(0)).unwrap();
        let q: Vec<f32> = n.views.iter().map(|v| v.quality).collect();
        assert_eq!(q, vec![6.0, 5.0, 4.0]);
        assert_eq!(n.observation_count, 10);
    }

    #[derive(Clone, Debug)]
    enum Op {
        Frame(Vec<(u8, u8, u8, u8)>),
        Verify(u8, u8, u8),
        Remove(u8),
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            4 => proptest::collection::vec((0u8..4, 0u8..20, 0u8..20, 0u8..3), 0..5).prop_map(Op::Frame),
            1 => (0u8..12, 0u8..3, 0u8..3).prop_map(|(n, g, o)| Op::Verify(n, g, o)),
            1 => (0u8..12).prop_map(Op::Remove),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn replica_from_deltas_equals_original(ops in proptest::collection::vec(op(), 1..25)) {
            let cfg = GraphConfig::default();
            let categories = ["chair", "table", "mug", "plant"];
            let mut original = SceneGraph::new();
            let mut deltas = Vec::new();
            for (seq, op) in ops.into_iter().enumerate() {
                match op {
                    Op::Frame(items) => {
                        let dets: Vec<Detection> = items.iter().map(|&(c, x, y, f)| {
                            let mut feature = vec![0.1f32; 3];
                            feature[f as usize] = 1.0;
                            det(categories[c as usize], f64::from(x) * 0.3, f64::from(y) * 0.3, 0.4, 0.5, feature, seq as u64)
                        }).collect();
                        deltas.extend(original.integrate(&cfg, seq as u64, &dets).deltas);
                    }
                    Op::Verify(n, goal, o) => {
                        let outcome = [VerificationOutcome::Yes, VerificationOutcome::NoUncertain, VerificationOutcome::NoConfirmed][o as usize];
                        let fb = ViewFeedback { pose_m_rad: [0.0, 0.0, 0.0], outcome, note: format!("v{seq}") };
                        if let Ok(d) = original.record_verification(&cfg, NodeId(u64::from(n)), GoalId(u64::from(goal)), fb) {
                            deltas.push(d);
                        }
                    }
                    Op::Remove(n) => {
                        let id = NodeId(u64::from(n));
                        let rejected = original.node(id).is_some_and(SceneNode::was_ever_rejected);
                        match original.remove_node(id) {
                            Ok(d) => deltas.push(d),
                            Err(GraphError::RejectedNodeKept(_)) => prop_assert!(rejected),
                            Err(_) => prop_assert!(original.node(id).is_none()),
                        }
                    }
                }
            }
            let mut replica = SceneGraph::new();
            for d in &deltas {
                replica.apply(d).unwrap();
            }
            prop_assert_eq!(&replica, &original);
            // The deltas survive a serialisation round trip too (what the bus carries).
            let bytes = serde_json::to_vec(&deltas).unwrap();
            let decoded: Vec<GraphDelta> = serde_json::from_slice(&bytes).unwrap();
            let mut replica2 = SceneGraph::new();
            for d in &decoded {
                replica2.apply(d).unwrap();
            }
            prop_assert_eq!(replica2.node_count(), original.node_count());
            prop_assert_eq!(replica2.edge_count(), original.edge_count());
        }
    }
}
