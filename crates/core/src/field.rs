//! The goal-conditioned semantic-frontier field S_t(x | q) of paper §II-B2, eq. (1):
//!
//! S_t(x | q) = Σ_{i ∈ TopK_{K_s}(x)} s_i(q) · w_i(x),
//! s_i(q) = max(0, sim(z_i, q) − b(q)) · m_i,   w_i(x) = exp(−d_geo(x, p_i) / λ) if d_geo < R else 0,
//!
//! with m_i = 0 only for a node finally rejected (No-Confirmed) for the current goal.
//! Relevance diffuses through observed non-obstacle cells only (state `Free`; not
//! inflated, so objects against walls still radiate). A node's own centre usually lies
//! inside its obstacle footprint, so its wave may first cross any cell within
//! `source_escape_m` of the centre; beyond that only free cells carry it.
//!
//! Local update (§II-B2): each source keeps its contribution map (a rectangle of
//! s_i·w_i values) and every cell keeps its current top-K_s (value, node) list. When a
//! source appears, moves, changes relevance or disappears, only cells of its old and new
//! contribution maps are touched: its old entries leave the top-K lists, its new ones
//! enter; a cell whose full top-K lost an entry is re-ranked from the contribution maps
//! that cover it. Full rebuild and local update run the same contribution and ranking
//! code, so they agree cell for cell (property-tested).
//!
//! The background baseline b(q) is an input: embeddings are computed outside the core,
//! so the caller supplies b(q), e.g. the mean similarity of the goal embedding to a fixed
//! list of generic indoor words (docs/design.md, §II-B2).

use std::collections::BTreeMap;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::geodesic::{GeodesicScratch, padded_dijkstra};
use crate::graph::{GoalId, NodeId, SceneGraph, SceneNode};
use crate::grid::{CellIndex, CellRect, CellState, OccupancyGrid};
use crate::similarity::cosine_similarity;

/// Field parameters (defaults in docs/design.md, §II-B2: λ = 1.5 m, R = 4 m, K_s = 3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FieldConfig {
    /// λ: geodesic decay length of w_i.
    pub decay_length_m: f64,
    /// R: cutoff radius; w_i = 0 at geodesic distance ≥ R.
    pub cutoff_radius_m: f64,
    /// K_s: how many of the largest contributions are summed at each cell.
    pub top_k: usize,
    /// A source's wave may cross any cell this close to its centre (its own footprint).
    pub source_escape_m: f64,
    /// w_c: weight of the room-context relevance ([`RoomContext`]) in the field's
    /// sources, s_i = max(direct, w_c · max(0, c_i − β)); 0 turns it off (the paper's s_i).
    pub context_weight: f32,
    /// T: temperature of the softmax that turns similarities to room words into a
    /// distribution over rooms.
    pub context_temperature: f32,
    /// β: room-context similarity c_i below this adds nothing.
    pub context_floor: f32,
}

impl Default for FieldConfig {
    fn default() -> Self {
        Self {
            decay_length_m: 1.5,
            cutoff_radius_m: 4.0,
            top_k: 3,
            source_escape_m: 0.6,
            context_weight: 0.0,
            context_temperature: 0.05,
            context_floor: 0.3,
        }
    }
}

/// The current goal q as the field sees it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GoalQuery {
    pub goal: GoalId,
    /// Goal embedding, in the same space as the nodes' features.
    pub feature: Vec<f32>,
    /// Background baseline b(q), supplied by the caller.
    pub baseline: f32,
    /// Embeddings of room words (kitchen, bathroom, …) in the same space, for the
    /// room-context relevance; empty: direct similarity only.
    #[serde(default)]
    pub rooms: Vec<Vec<f32>>,
}

/// s_i(q) = max(0, sim(z_i, q) − b(q)) · m_i. A node without a comparable feature has
/// relevance 0; m_i = 0 only when the node is No-Confirmed for this goal.
pub fn relevance(node: &SceneNode, goal: &GoalQuery) -> f32 {
    if node.is_rejected_for(goal.goal) {
        return 0.0;
    }
    match cosine_similarity(&node.feature, &goal.feature) {
        Some(sim) if (sim - goal.baseline).is_finite() => (sim - goal.baseline).max(0.0),
        _ => 0.0,
    }
}

/// Room-context relevance: which room a goal and a node belong in, compared.
///
/// MiniLM puts any two indoor words near 0.3–0.5 in cosine, so direct similarity says
/// little about where an unseen goal is ("toilet" is 0.49 from "bathtub" and 0.42 from
/// "bed"). Through rooms it says more: P(r | x) = softmax_r(sim(x, room_r) / T) over a
/// fixed list of room words, and c_i = Σ_r P(r | z_i) · P(r | q) is the chance that the
/// node and the goal belong in the same room (toilet–bathtub 0.97, toilet–bed 0.01).
/// This is the co-occurrence prior SG-Nav asks an LLM for, read from the same text
/// encoder; it only shapes the field (exploration), never what is verified.
#[derive(Clone, Debug, PartialEq)]
pub struct RoomContext {
    goal_rooms: Vec<f32>,
    temperature: f32,
    weight: f32,
    floor: f32,
}

impl RoomContext {
    /// The goal's room distribution; `None` when the context is off or the goal has no
    /// room words or no comparable feature.
    pub fn of(goal: &GoalQuery, config: &FieldConfig) -> Option<Self> {
        if !(config.context_weight > 0.0 && config.context_temperature > 0.0) {
            return None;
        }
        let goal_rooms = room_distribution(&goal.feature, &goal.rooms, config.context_temperature)?;
        Some(Self {
            goal_rooms,
            temperature: config.context_temperature,
            weight: config.context_weight,
            floor: config.context_floor,
        })
    }

    /// c = Σ_r P(r | feature) · P(r | q), in 0..=1; `None` without a comparable feature.
    pub fn similarity(&self, feature: &[f32], rooms: &[Vec<f32>]) -> Option<f32> {
        let p = room_distribution(feature, rooms, self.temperature)?;
        Some(self.similarity_to(&p))
    }

    fn similarity_to(&self, node_rooms: &[f32]) -> f32 {
        node_rooms
            .iter()
            .zip(&self.goal_rooms)
            .map(|(a, b)| a * b)
            .sum()
    }

    /// w_c · max(0, c − β) for a node (0 when rejected for the goal).
    pub fn relevance(&self, node: &SceneNode, goal: &GoalQuery) -> f32 {
        self.relevance_with(node, goal, &mut RoomDistributions::default())
    }

    /// [`RoomContext::relevance`] with the node's P(r | z_i) from `cache`.
    pub fn relevance_with(
        &self,
        node: &SceneNode,
        goal: &GoalQuery,
        cache: &mut RoomDistributions,
    ) -> f32 {
        cache.use_rooms(&goal.rooms, self.temperature);
        self.relevance_prepared(node, goal, cache)
    }

    /// [`RoomContext::relevance_with`] once `cache` is set to the goal's room words and
    /// this temperature ([`RoomDistributions::use_rooms`]).
    fn relevance_prepared(
        &self,
        node: &SceneNode,
        goal: &GoalQuery,
        cache: &mut RoomDistributions,
    ) -> f32 {
        if node.is_rejected_for(goal.goal) {
            return 0.0;
        }
        let c = cache.of(node).map(|p| self.similarity_to(p));
        match c {
            Some(c) if c.is_finite() => self.weight * (c - self.floor).max(0.0),
            _ => 0.0,
        }
    }
}

/// The nodes' room distributions P(r | z_i), kept from frame to frame. A node's feature
/// changes only when a detection merges into it, while [`field_sources`] asks for every
/// node's distribution every frame, and the softmax over the room words was a tenth of
/// an evaluation's time. An entry is used only while the node's feature, the room words
/// and the temperature are exactly those it was computed from, so a cached value is the
/// value [`room_distribution`] would return.
#[derive(Clone, Debug, Default)]
pub struct RoomDistributions {
    temperature: f32,
    rooms: Vec<Vec<f32>>,
    by_node: BTreeMap<NodeId, (Vec<f32>, Option<Vec<f32>>)>,
}

impl RoomDistributions {
    /// Distributions over `rooms` at `temperature` from now on: the entries of other
    /// room words or another temperature are dropped.
    pub fn use_rooms(&mut self, rooms: &[Vec<f32>], temperature: f32) {
        if self.temperature.to_bits() != temperature.to_bits() || self.rooms != rooms {
            self.temperature = temperature;
            self.rooms = rooms.to_vec();
            self.by_node.clear();
        }
    }

    /// P(r | z_i) of `node` (see [`room_distribution`]) over the rooms of the last
    /// [`RoomDistributions::use_rooms`].
    pub fn of(&mut self, node: &SceneNode) -> Option<&[f32]> {
        let entry = self
            .by_node
            .entry(node.id)
            .or_insert_with(|| (Vec::new(), None));
        // A fresh entry has no feature and no distribution: right for a node without one.
        if entry.0 != node.feature {
            entry.1 = room_distribution(&node.feature, &self.rooms, self.temperature);
            entry.0.clone_from(&node.feature);
        }
        entry.1.as_deref()
    }

    /// Drops the entries of nodes `graph` no longer has.
    pub fn retain_nodes_of(&mut self, graph: &SceneGraph) {
        self.by_node.retain(|id, _| graph.node(*id).is_some());
    }

    /// How many nodes have an entry.
    pub fn len(&self) -> usize {
        self.by_node.len()
    }

    pub fn is_empty(&self) -> bool {
        self.by_node.is_empty()
    }
}

/// softmax_r(sim(feature, room_r) / T); `None` without rooms or a comparable feature.
pub fn room_distribution(
    feature: &[f32],
    rooms: &[Vec<f32>],
    temperature: f32,
) -> Option<Vec<f32>> {
    if rooms.is_empty() || temperature.is_nan() || temperature <= 0.0 {
        return None;
    }
    let sims: Vec<f32> = rooms
        .iter()
        .map(|r| cosine_similarity(feature, r))
        .collect::<Option<_>>()?;
    let max = sims.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let weights: Vec<f64> = sims
        .iter()
        .map(|s| (f64::from(s - max) / f64::from(temperature)).exp())
        .collect();
    let total: f64 = weights.iter().sum();
    (total.is_finite() && total > 0.0).then(|| weights.iter().map(|w| (w / total) as f32).collect())
}

/// The relevance a node radiates in the field: s_i(q), or its room-context relevance
/// where that is larger ([`RoomContext`]; `context` from [`RoomContext::of`]).
pub fn field_relevance(node: &SceneNode, goal: &GoalQuery, context: Option<&RoomContext>) -> f32 {
    let mut cache = RoomDistributions::default();
    if let Some(c) = context {
        cache.use_rooms(&goal.rooms, c.temperature);
    }
    prepared_field_relevance(node, goal, context, &mut cache)
}

/// [`field_relevance`] with `cache` set to the context's rooms and temperature.
fn prepared_field_relevance(
    node: &SceneNode,
    goal: &GoalQuery,
    context: Option<&RoomContext>,
    cache: &mut RoomDistributions,
) -> f32 {
    let direct = relevance(node, goal);
    match context {
        Some(c) => direct.max(c.relevance_prepared(node, goal, cache)),
        None => direct,
    }
}

/// One point source of the field: a node's floor position and its relevance.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldSource {
    pub id: NodeId,
    pub x_m: f64,
    pub y_m: f64,
    /// s_i(q) ≥ 0.
    pub relevance: f32,
}

/// Every node of the graph as a field source for `goal`, in id order, with
/// [`field_relevance`] under `config`'s room context.
pub fn field_sources(
    graph: &SceneGraph,
    goal: &GoalQuery,
    config: &FieldConfig,
) -> Vec<FieldSource> {
    field_sources_with(graph, goal, config, &mut RoomDistributions::default())
}

/// [`field_sources`] with the nodes' room distributions from `cache` (the same values,
/// without recomputing those of unchanged nodes).
pub fn field_sources_with(
    graph: &SceneGraph,
    goal: &GoalQuery,
    config: &FieldConfig,
    cache: &mut RoomDistributions,
) -> Vec<FieldSource> {
    let context = RoomContext::of(goal, config);
    if let Some(c) = &context {
        cache.use_rooms(&goal.rooms, c.temperature);
    }
    if cache.len() > 2 * graph.node_count() + 64 {
        cache.retain_nodes_of(graph);
    }
    graph
        .nodes()
        .map(|n| FieldSource {
            id: n.id,
            x_m: n.position_m.x,
            y_m: n.position_m.y,
            relevance: prepared_field_relevance(n, goal, context.as_ref(), cache),
        })
        .collect()
}

/// Default bound of a field's window cache, in bytes (64 MiB; docs/core.md, "Window
/// cache"). 200 nodes at 5 cm with R = 4 m need at most ≈ 26 MiB.
pub const DEFAULT_WINDOW_CACHE_BYTES: usize = 64 << 20;

/// The id of an empty entry of a top-K list (its value is 0).
const EMPTY_ID: u32 = u32::MAX;

/// What a window depends on besides the grid, derived from the config and the grid's
/// resolution (shared by the cached engine and the baseline).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct WindowParams {
    pub(crate) resolution_bits: u64,
    /// R in cells: cells at d_geo ≥ this are not entered.
    pub(crate) cutoff_cells: f32,
    /// Half-size of the search area in cells (R rounded up, plus the blocked border).
    pub(crate) reach: i64,
    /// A cell within √escape_sq cells of the centre may be crossed whatever its state.
    pub(crate) escape_sq: i64,
    /// res / λ: w = exp(−d_cells · decay).
    pub(crate) decay: f32,
}

impl WindowParams {
    /// `None` when the field has no wave at all (R or λ not positive and finite).
    pub(crate) fn of(config: &FieldConfig, resolution_m: f64) -> Option<Self> {
        let cutoff_cells = (config.cutoff_radius_m / resolution_m) as f32;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(f64::from(cutoff_cells)) || !positive(config.decay_length_m) {
            return None;
        }
        let escape_cells = config.source_escape_m / resolution_m;
        Some(Self {
            resolution_bits: resolution_m.to_bits(),
            cutoff_cells,
            reach: cutoff_cells.ceil() as i64 + 1,
            escape_sq: (escape_cells * escape_cells).floor() as i64,
            decay: (resolution_m / config.decay_length_m) as f32,
        })
    }

    /// The search area around `center` on a `width × height` grid: every cell with
    /// d_geo < R lies within R cells of the centre; clipped to the grid.
    /// (col0, row0, columns, rows).
    pub(crate) fn search_area(
        &self,
        center: CellIndex,
        width: u32,
        height: u32,
    ) -> (i64, i64, usize, usize) {
        let (cc, cr) = (i64::from(center.col), i64::from(center.row));
        let col0 = (cc - self.reach).max(0);
        let row0 = (cr - self.reach).max(0);
        let col1 = cc.saturating_add(self.reach + 1).min(i64::from(width));
        let row1 = cr.saturating_add(self.reach + 1).min(i64::from(height));
        (col0, row0, (col1 - col0) as usize, (row1 - row0) as usize)
    }
}

/// One node's geodesic window, independent of the goal: the weights
/// w = exp(−d_geo / λ) over the bounding box of the cells its wave reaches, together
/// with the only grid input they depend on (which cells of the search area are `Free`).
/// Coordinates are relative to the centre cell, so the window answers for any grid (the
/// same one, or one grown around it) whose search area around the centre has the same
/// extent and the same free cells: then the search is the same, and so is its result.
#[derive(Clone, Debug)]
struct Window {
    resolution_bits: u64,
    /// The search area: `left` columns left of the centre, `below` rows below it,
    /// `cols × rows` cells.
    left: u32,
    below: u32,
    cols: u32,
    rows: u32,
    /// 1 where the search area's cell is `Free`, row-major.
    free: Vec<u8>,
    /// Bounding box of the reached cells inside the search area (offsets, size).
    box_col: u32,
    box_row: u32,
    box_cols: u32,
    box_rows: u32,
    /// w per cell of the box, row-major; 0 where not reached.
    weights: Vec<f32>,
    /// Per row of the box, the columns `[start, end)` (in the box) outside which w = 0.
    spans: Vec<(u32, u32)>,
}

impl Window {
    /// Bytes held (buffers and the struct).
    fn bytes(&self) -> usize {
        std::mem::size_of::<Self>()
            + self.free.capacity()
            + 4 * self.weights.capacity()
            + 8 * self.spans.capacity()
    }

    /// Computes the window of a source at `center` on `grid` (one bounded Dijkstra).
    fn compute(
        grid: &OccupancyGrid,
        center: CellIndex,
        p: &WindowParams,
        scratch: &mut GeodesicScratch,
    ) -> Self {
        let (col0, row0, ww, wh) = p.search_area(center, grid.width(), grid.height());
        let (cc, cr) = (i64::from(center.col), i64::from(center.row));
        let pw = ww + 2;
        scratch.reset(pw * (wh + 2));
        let width = grid.width() as usize;
        let cells = grid.cells();
        let mut free = Vec::with_capacity(ww * wh);
        // Cells the source may cross whatever their state lie within `escape` of it.
        let escape = if p.escape_sq > 0 {
            (p.escape_sq as f64).sqrt().ceil() as i64 + 1
        } else {
            0
        };
        for r in 0..wh {
            let row = row0 + r as i64;
            let src = row as usize * width + col0 as usize;
            free.extend(
                cells[src..src + ww]
                    .iter()
                    .map(|&c| u8::from(c == CellState::Free)),
            );
            let dst = (r + 1) * pw + 1;
            // §II-B2: diffuse through observed non-obstacle cells; the source first
            // escapes its own footprint.
            for (d, &f) in scratch.dist[dst..dst + ww]
                .iter_mut()
                .zip(&free[r * ww..r * ww + ww])
            {
                if f != 0 {
                    *d = f32::INFINITY;
                }
            }
            let dr = row - cr;
            if dr.abs() <= escape {
                let lo = (cc - escape).max(col0);
                let hi = (cc + escape + 1).min(col0 + ww as i64);
                for col in lo..hi {
                    let dc = col - cc;
                    if dc * dc + dr * dr <= p.escape_sq {
                        scratch.dist[dst + (col - col0) as usize] = f32::INFINITY;
                    }
                }
            }
        }
        let seed_index = ((cr - row0) as usize + 1) * pw + (cc - col0) as usize + 1;
        padded_dijkstra(pw, &[(seed_index, 0.0)], p.cutoff_cells, scratch);
        // Bounding box of the reached cells, then w over it.
        let (mut bc0, mut br0, mut bc1, mut br1) = (usize::MAX, usize::MAX, 0usize, 0usize);
        let reached = |d: &f32| d.is_finite() && *d >= 0.0;
        for r in 0..wh {
            let line = &scratch.dist[(r + 1) * pw + 1..(r + 1) * pw + 1 + ww];
            if let Some(first) = line.iter().position(reached) {
                let last = line.iter().rposition(reached).unwrap_or(first);
                bc0 = bc0.min(first);
                bc1 = bc1.max(last + 1);
                br0 = br0.min(r);
                br1 = br1.max(r + 1);
            }
        }
        let mut window = Self {
            resolution_bits: p.resolution_bits,
            left: (cc - col0) as u32,
            below: (cr - row0) as u32,
            cols: ww as u32,
            rows: wh as u32,
            free,
            box_col: 0,
            box_row: 0,
            box_cols: 0,
            box_rows: 0,
            weights: Vec::new(),
            spans: Vec::new(),
        };
        if bc0 >= bc1 {
            return window;
        }
        let rw = bc1 - bc0;
        let mut weights = Vec::with_capacity(rw * (br1 - br0));
        for r in br0..br1 {
            let start = (r + 1) * pw + 1 + bc0;
            weights.extend(scratch.dist[start..start + rw].iter().map(|&d| {
                if reached(&d) {
                    (-d * p.decay).exp()
                } else {
                    0.0
                }
            }));
        }
        window.spans = weights
            .chunks_exact(rw)
            .map(|line| {
                let start = line.iter().position(|&w| w > 0.0).unwrap_or(0);
                let end = line.iter().rposition(|&w| w > 0.0).map_or(start, |e| e + 1);
                (start as u32, end as u32)
            })
            .collect();
        window.box_col = bc0 as u32;
        window.box_row = br0 as u32;
        window.box_cols = rw as u32;
        window.box_rows = (br1 - br0) as u32;
        window.weights = weights;
        window
    }

    /// Whether this window is what [`Window::compute`] would return for `center` on
    /// `grid`: same resolution, same search extent, same free cells.
    fn answers_for(&self, grid: &OccupancyGrid, center: CellIndex, p: &WindowParams) -> bool {
        if self.resolution_bits != p.resolution_bits {
            return false;
        }
        let (col0, row0, ww, wh) = p.search_area(center, grid.width(), grid.height());
        if i64::from(self.left) != i64::from(center.col) - col0
            || i64::from(self.below) != i64::from(center.row) - row0
            || self.cols as usize != ww
            || self.rows as usize != wh
        {
            return false;
        }
        let width = grid.width() as usize;
        let cells = grid.cells();
        (0..wh).all(|r| {
            let src = (row0 as usize + r) * width + col0 as usize;
            // A branch-free fold, so the comparison vectorises.
            let diff = cells[src..src + ww]
                .iter()
                .zip(&self.free[r * ww..r * ww + ww])
                .fold(0u8, |acc, (&c, &f)| {
                    acc | (u8::from(c == CellState::Free) ^ f)
                });
            diff == 0
        })
    }

    /// The reached box in grid cells for a window centred at `center`.
    fn rect_at(&self, center: CellIndex) -> CellRect {
        if self.weights.is_empty() {
            return CellRect::EMPTY;
        }
        let col0 = center.col - self.left + self.box_col;
        let row0 = center.row - self.below + self.box_row;
        CellRect {
            col0,
            row0,
            col1: col0 + self.box_cols,
            row1: row0 + self.box_rows,
        }
    }

    /// The search area in grid cells for a window centred at `center`.
    fn search_at(&self, center: CellIndex) -> CellRect {
        let col0 = center.col - self.left;
        let row0 = center.row - self.below;
        CellRect {
            col0,
            row0,
            col1: col0 + self.cols,
            row1: row0 + self.rows,
        }
    }
}

#[derive(Clone, Debug)]
struct CacheEntry {
    window: Arc<Window>,
    last_used: u64,
    /// Where the window was last used, for eager invalidation ([`SemanticField::refresh_region`]).
    center: CellIndex,
    geometry: Geometry,
}

/// Counters and size of a field's window cache ([`SemanticField::cache_stats`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WindowCacheStats {
    /// Nodes with a cached window.
    pub entries: usize,
    /// Bytes of all windows the field holds ([`SemanticField::cache_bytes`]).
    pub bytes: usize,
    /// The bound on windows kept beyond the live sources' own.
    pub cap_bytes: usize,
    /// Lookups answered from the cache (no geodesic computed).
    pub hits: u64,
    /// Lookups that computed a geodesic window.
    pub misses: u64,
    /// Windows dropped to stay under the cap.
    pub evictions: u64,
    /// Windows dropped because a changed grid region touched them.
    pub invalidations: u64,
}

/// The nodes' geodesic windows, one per node, kept across goals (a window does not
/// depend on the goal). A cached window is used only when it answers for the current
/// grid ([`Window::answers_for`]), so using it gives the bits computing it would.
#[derive(Clone, Debug)]
struct WindowCache {
    cap_bytes: usize,
    entries: BTreeMap<NodeId, CacheEntry>,
    bytes: usize,
    clock: u64,
    hits: u64,
    misses: u64,
    evictions: u64,
    invalidations: u64,
}

impl WindowCache {
    fn new(cap_bytes: usize) -> Self {
        Self {
            cap_bytes,
            entries: BTreeMap::new(),
            bytes: 0,
            clock: 0,
            hits: 0,
            misses: 0,
            evictions: 0,
            invalidations: 0,
        }
    }

    /// The window of node `id` at `center` on `grid`: the cached one if it answers for
    /// this grid, else a new one (cached, then the cache is trimmed to its cap).
    fn window(
        &mut self,
        id: NodeId,
        center: CellIndex,
        grid: &OccupancyGrid,
        p: &WindowParams,
        scratch: &mut GeodesicScratch,
    ) -> Arc<Window> {
        self.clock += 1;
        let geometry = Geometry::of(grid);
        if let Some(e) = self.entries.get_mut(&id)
            && e.window.answers_for(grid, center, p)
        {
            e.last_used = self.clock;
            e.center = center;
            e.geometry = geometry;
            self.hits += 1;
            return Arc::clone(&e.window);
        }
        self.misses += 1;
        let window = Arc::new(Window::compute(grid, center, p, scratch));
        self.bytes += window.bytes();
        let entry = CacheEntry {
            window: Arc::clone(&window),
            last_used: self.clock,
            center,
            geometry,
        };
        if let Some(old) = self.entries.insert(id, entry) {
            self.bytes -= old.window.bytes();
        }
        self.trim();
        window
    }

    /// Evict least recently used windows no source holds until the cache fits its cap
    /// (windows held by sources stay: they are the field's contribution maps).
    fn trim(&mut self) {
        while self.bytes > self.cap_bytes {
            let victim = self
                .entries
                .iter()
                .filter(|(_, e)| Arc::strong_count(&e.window) == 1)
                .min_by_key(|(_, e)| e.last_used)
                .map(|(id, _)| *id);
            let Some(id) = victim else { break };
            if let Some(e) = self.entries.remove(&id) {
                self.bytes -= e.window.bytes();
                self.evictions += 1;
            }
        }
    }

    fn remove(&mut self, id: NodeId) {
        if let Some(e) = self.entries.remove(&id) {
            self.bytes -= e.window.bytes();
        }
    }

    /// Drop the windows whose search area (where last used on a grid of `geometry`)
    /// meets `changed` and no longer answers for `grid`.
    fn invalidate(&mut self, grid: &OccupancyGrid, changed: CellRect, p: &WindowParams) {
        let geometry = Geometry::of(grid);
        let stale: Vec<NodeId> = self
            .entries
            .iter()
            .filter(|(_, e)| {
                e.geometry == geometry
                    && e.window.search_at(e.center).intersects(&changed)
                    && !e.window.answers_for(grid, e.center, p)
            })
            .map(|(id, _)| *id)
            .collect();
        for id in stale {
            self.remove(id);
            self.invalidations += 1;
        }
    }
}

/// A source's entry in the top-K lists: s_i · w over the reached box of its window.
#[derive(Clone, Debug)]
struct Contribution {
    rect: CellRect,
    relevance: f32,
    window: Arc<Window>,
}

impl Contribution {
    /// The weights of grid row `row` (inside `rect`).
    #[inline]
    fn weights_of_row(&self, row: u32) -> &[f32] {
        let rw = self.window.box_cols as usize;
        let start = (row - self.rect.row0) as usize * rw;
        &self.window.weights[start..start + rw]
    }

    /// The weights of grid row `row` from its first to its last non-zero one, with the
    /// offset of the first from `rect.col0`.
    #[inline]
    fn nonzero_of_row(&self, row: u32) -> (usize, &[f32]) {
        let r = (row - self.rect.row0) as usize;
        let (start, end) = self.window.spans.get(r).copied().unwrap_or((0, 0));
        let line = self.weights_of_row(row);
        (start as usize, &line[start as usize..end as usize])
    }

    /// Call `f(col, row, grid_index, value)` for every positive value, row by row.
    #[inline]
    fn for_each_positive(&self, grid_width: usize, mut f: impl FnMut(u32, u32, usize, f32)) {
        for row in self.rect.row0..self.rect.row1 {
            let base = row as usize * grid_width + self.rect.col0 as usize;
            for (c, &w) in self.weights_of_row(row).iter().enumerate() {
                let v = self.relevance * w;
                if v > 0.0 {
                    f(self.rect.col0 + c as u32, row, base + c, v);
                }
            }
        }
    }

    #[inline]
    fn at(&self, col: u32, row: u32) -> f32 {
        self.relevance * self.weights_of_row(row)[(col - self.rect.col0) as usize]
    }
}

#[derive(Clone, Debug)]
struct SourceState {
    source: FieldSource,
    /// Dense index used in the per-cell top-K lists (stable while the source lives).
    slot: u32,
    cell: Option<CellIndex>,
    /// `None`: the source adds nothing (no relevance, outside the grid, no wave).
    contribution: Option<Contribution>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Geometry {
    origin_x_m: f64,
    origin_y_m: f64,
    resolution_m: f64,
    width: u32,
    height: u32,
}

impl Geometry {
    fn of(grid: &OccupancyGrid) -> Self {
        Self {
            origin_x_m: grid.origin_x_m(),
            origin_y_m: grid.origin_y_m(),
            resolution_m: grid.resolution_m(),
            width: grid.width(),
            height: grid.height(),
        }
    }
}

/// What a [`SemanticField::sync`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FieldSyncReport {
    pub rebuilt: bool,
    pub sources_updated: usize,
    pub sources_removed: usize,
}

/// The semantic field: per-source contributions (s_i times the node's cached geodesic
/// window) and per-cell top-K lists.
///
/// The top-K lists are struct-of-arrays: K planes of one value (and one slot id) per
/// cell, plane j holding every cell's j-th largest entry, so merging a window row into
/// them is K passes of branch-free element-wise selects over contiguous memory.
#[derive(Clone, Debug)]
pub struct SemanticField {
    config: FieldConfig,
    geometry: Option<Geometry>,
    sources: BTreeMap<NodeId, SourceState>,
    k: usize,
    /// Plane-major: entry j of cell c at `j * cells + c`; empty = (0, `EMPTY_ID`).
    top_values: Vec<f32>,
    top_ids: Vec<u32>,
    free_slots: Vec<u32>,
    next_slot: u32,
    values: Vec<f32>,
    dirty: Vec<bool>,
    scratch: GeodesicScratch,
    cache: WindowCache,
    carry_values: Vec<f32>,
    carry_ids: Vec<u32>,
}

impl SemanticField {
    /// An empty field; `top_k` is clamped to 1..=32. Its window cache is bounded by
    /// [`DEFAULT_WINDOW_CACHE_BYTES`].
    pub fn new(config: FieldConfig) -> Self {
        let k = config.top_k.clamp(1, 32);
        Self {
            config,
            geometry: None,
            sources: BTreeMap::new(),
            k,
            top_values: Vec::new(),
            top_ids: Vec::new(),
            free_slots: Vec::new(),
            next_slot: 0,
            values: Vec::new(),
            dirty: Vec::new(),
            scratch: GeodesicScratch::default(),
            cache: WindowCache::new(DEFAULT_WINDOW_CACHE_BYTES),
            carry_values: Vec::new(),
            carry_ids: Vec::new(),
        }
    }

    pub fn config(&self) -> &FieldConfig {
        &self.config
    }

    /// Bound the window cache to `bytes` (windows beyond it, least recently used first,
    /// are dropped and recomputed when needed; windows of the current sources are kept).
    pub fn set_cache_cap_bytes(&mut self, bytes: usize) {
        self.cache.cap_bytes = bytes;
        self.cache.trim();
    }

    /// Bytes of every geodesic window the field holds: the cache and any window a
    /// source still uses after the cache replaced it.
    pub fn cache_bytes(&self) -> usize {
        let extra: usize = self
            .sources
            .iter()
            .filter_map(|(id, s)| {
                let c = s.contribution.as_ref()?;
                match self.cache.entries.get(id) {
                    Some(e) if Arc::ptr_eq(&e.window, &c.window) => None,
                    _ => Some(c.window.bytes()),
                }
            })
            .sum();
        self.cache.bytes + extra
    }

    /// The window cache's size and counters.
    pub fn cache_stats(&self) -> WindowCacheStats {
        WindowCacheStats {
            entries: self.cache.entries.len(),
            bytes: self.cache_bytes(),
            cap_bytes: self.cache.cap_bytes,
            hits: self.cache.hits,
            misses: self.cache.misses,
            evictions: self.cache.evictions,
            invalidations: self.cache.invalidations,
        }
    }

    /// Forget every cached window (the next build computes all geodesics).
    pub fn clear_cache(&mut self) {
        self.cache.entries.clear();
        self.cache.bytes = 0;
    }

    /// The state of [`SemanticField::new`] (no grid, no sources, no values), keeping the
    /// window cache: a later goal on the same map reuses the windows.
    pub fn clear(&mut self) {
        self.geometry = None;
        self.sources.clear();
        self.top_values.clear();
        self.top_ids.clear();
        self.free_slots.clear();
        self.next_slot = 0;
        self.values.clear();
        self.dirty.clear();
    }

    /// A field known only by its values for `grid` (e.g. as the field stage published
    /// it): `value`, `peak`, `values` and `dimensions` answer as on the field it came
    /// from; it holds no sources, so only [`SemanticField::rebuild`] updates it. `None`
    /// when `values` does not have one entry per cell.
    pub fn from_values(
        config: FieldConfig,
        grid: &OccupancyGrid,
        values: Vec<f32>,
    ) -> Option<Self> {
        if values.len() != grid.len() {
            return None;
        }
        let mut field = Self::new(config);
        field.geometry = Some(Geometry::of(grid));
        field.values = values;
        Some(field)
    }

    /// Width and height of the grid the field was last built on.
    pub fn dimensions(&self) -> Option<(u32, u32)> {
        self.geometry.map(|g| (g.width, g.height))
    }

    /// S(x | q) for every cell, row-major like the grid (empty before the first build).
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// S at one cell (0 outside).
    pub fn value(&self, cell: CellIndex) -> f32 {
        match self.geometry {
            Some(g) if cell.col < g.width && cell.row < g.height => self
                .values
                .get(cell.row as usize * g.width as usize + cell.col as usize)
                .copied()
                .unwrap_or(0.0),
            _ => 0.0,
        }
    }

    /// The largest field value and its cell (lowest index on ties), `None` if all zero.
    pub fn peak(&self) -> Option<(CellIndex, f32)> {
        let g = self.geometry?;
        let (i, &v) = self.values.iter().enumerate().fold(
            None::<(usize, &f32)>,
            |best, (i, v)| match best {
                Some((_, b)) if b >= v => best,
                _ => Some((i, v)),
            },
        )?;
        (v > 0.0).then(|| {
            let w = g.width as usize;
            (CellIndex::new((i % w) as u32, (i / w) as u32), v)
        })
    }

    /// Sources currently held, in id order.
    pub fn sources(&self) -> impl Iterator<Item = &FieldSource> {
        self.sources.values().map(|s| &s.source)
    }

    /// Recompute everything for `grid` and `sources`. Geodesic windows come from the
    /// cache where they answer for this grid (a new goal on an unchanged map computes
    /// none); the result is the same bits as computing every window.
    pub fn rebuild(&mut self, grid: &OccupancyGrid, sources: &[FieldSource]) {
        let geometry = Geometry::of(grid);
        let n = grid.len();
        self.geometry = Some(geometry);
        let k = self.k;
        self.top_values.clear();
        self.top_values.resize(n * k, 0.0);
        self.top_ids.clear();
        self.top_ids.resize(n * k, EMPTY_ID);
        self.values.clear();
        self.values.resize(n, 0.0);
        self.dirty.clear();
        self.dirty.resize(n, false);
        // Release the old contributions first, so the cache may reuse their memory.
        self.sources.clear();
        self.free_slots.clear();
        let mut ordered: Vec<FieldSource> = sources.to_vec();
        ordered.sort_by_key(|s| s.id);
        ordered.dedup_by_key(|s| s.id);
        self.next_slot = 0;
        for source in ordered {
            let slot = self.next_slot;
            self.next_slot += 1;
            let state = self.compute_source(grid, source, slot);
            self.sources.insert(source.id, state);
        }
        // Enter all contributions band by band, so the band's top-K planes stay in
        // cache while every contribution crossing it is merged, a row at a time.
        const BAND_ROWS: u32 = 16;
        let w = geometry.width as usize;
        let widest = self
            .sources
            .values()
            .filter_map(|s| s.contribution.as_ref())
            .map(|c| c.window.box_cols as usize)
            .max()
            .unwrap_or(0);
        self.carry_values.resize(widest, 0.0);
        self.carry_ids.resize(widest, EMPTY_ID);
        let (top_values, top_ids) = (&mut self.top_values, &mut self.top_ids);
        let (carry_values, carry_ids) = (&mut self.carry_values, &mut self.carry_ids);
        let mut row0 = 0;
        while row0 < geometry.height {
            let row1 = (row0 + BAND_ROWS).min(geometry.height);
            for state in self.sources.values() {
                let Some(c) = &state.contribution else {
                    continue;
                };
                let (first, last) = (row0.max(c.rect.row0), row1.min(c.rect.row1));
                for row in first..last {
                    let (start, weights) = c.nonzero_of_row(row);
                    merge_row(
                        top_values,
                        top_ids,
                        n,
                        k,
                        row as usize * w + c.rect.col0 as usize + start,
                        weights,
                        c.relevance,
                        state.slot,
                        carry_values,
                        carry_ids,
                    );
                }
            }
            row0 = row1;
        }
        let all = grid.bounds();
        self.refresh_values(all);
        self.cache.trim();
    }

    /// Bring the field in line with `sources` on `grid`: a full rebuild when the grid's
    /// geometry changed, else local updates for sources that are new, moved to another
    /// cell or changed relevance, and removal of sources that are gone.
    pub fn sync(&mut self, grid: &OccupancyGrid, sources: &[FieldSource]) -> FieldSyncReport {
        if self.geometry != Some(Geometry::of(grid)) {
            self.rebuild(grid, sources);
            return FieldSyncReport {
                rebuilt: true,
                sources_updated: sources.len(),
                sources_removed: 0,
            };
        }
        let mut report = FieldSyncReport::default();
        let mut wanted: BTreeMap<NodeId, FieldSource> = BTreeMap::new();
        for s in sources {
            wanted.insert(s.id, *s);
        }
        let gone: Vec<NodeId> = self
            .sources
            .keys()
            .filter(|id| !wanted.contains_key(id))
            .copied()
            .collect();
        for id in gone {
            self.remove_source(grid, id);
            report.sources_removed += 1;
        }
        for (id, s) in wanted {
            let cell = grid.world_to_cell(s.x_m, s.y_m);
            let unchanged = self.sources.get(&id).is_some_and(|old| {
                old.cell == cell && old.source.relevance.to_bits() == s.relevance.to_bits()
            });
            if !unchanged {
                self.update_source(grid, s);
                report.sources_updated += 1;
            } else if let Some(old) = self.sources.get_mut(&id) {
                old.source = s;
            }
        }
        report
    }

    /// Local update for one source that appeared, moved or changed relevance
    /// (§II-B2: only cells around its old and new centre are recomputed). The grid must
    /// have the geometry of the last build (else this rebuilds).
    pub fn update_source(&mut self, grid: &OccupancyGrid, source: FieldSource) {
        if self.geometry != Some(Geometry::of(grid)) {
            let mut all: Vec<FieldSource> = self
                .sources()
                .copied()
                .filter(|s| s.id != source.id)
                .collect();
            all.push(source);
            self.rebuild(grid, &all);
            return;
        }
        let old = self.sources.remove(&source.id);
        let slot = match &old {
            Some(o) => o.slot,
            None => self.free_slots.pop().unwrap_or_else(|| {
                self.next_slot += 1;
                self.next_slot - 1
            }),
        };
        let new = self.compute_source(grid, source, slot);
        self.replace_contribution(
            slot,
            old.as_ref().and_then(|o| o.contribution.as_ref()),
            new.contribution.as_ref(),
        );
        self.sources.insert(source.id, new);
        // The old window may have become unused.
        drop(old);
        self.cache.trim();
    }

    /// Local update for a source that disappeared (its cached window goes too).
    pub fn remove_source(&mut self, grid: &OccupancyGrid, id: NodeId) {
        if self.geometry != Some(Geometry::of(grid)) {
            let all: Vec<FieldSource> = self.sources().copied().filter(|s| s.id != id).collect();
            self.rebuild(grid, &all);
            self.cache.remove(id);
            return;
        }
        if let Some(old) = self.sources.remove(&id) {
            self.replace_contribution(old.slot, old.contribution.as_ref(), None);
            self.free_slots.push(old.slot);
        }
        self.cache.remove(id);
    }

    /// The occupancy changed inside `changed`: drop the cached windows the change made
    /// stale, and recompute every source whose wave could reach a cell there (centre
    /// within R + escape of the rectangle; a source whose window still answers for the
    /// grid gets it back from the cache). Returns how many sources were recomputed.
    pub fn refresh_region(&mut self, grid: &OccupancyGrid, changed: CellRect) -> usize {
        if self.geometry != Some(Geometry::of(grid)) {
            let all: Vec<FieldSource> = self.sources().copied().collect();
            self.rebuild(grid, &all);
            return all.len();
        }
        if changed.is_empty() {
            return 0;
        }
        if let Some(p) = WindowParams::of(&self.config, grid.resolution_m()) {
            self.cache.invalidate(grid, changed, &p);
        }
        let reach = self.reach_cells(grid.resolution_m());
        let affected: Vec<FieldSource> = self
            .sources
            .values()
            .filter(|s| {
                s.cell.is_some_and(|c| {
                    CellRect {
                        col0: c.col,
                        row0: c.row,
                        col1: c.col + 1,
                        row1: c.row + 1,
                    }
                    .expanded(reach, grid.width(), grid.height())
                    .intersects(&changed)
                })
            })
            .map(|s| s.source)
            .collect();
        for s in &affected {
            self.update_source(grid, *s);
        }
        affected.len()
    }

    fn reach_cells(&self, resolution_m: f64) -> u32 {
        ((self.config.cutoff_radius_m.max(self.config.source_escape_m) / resolution_m).ceil()
            as u32)
            .saturating_add(1)
    }

    /// s_i · w_i over the cells the source's wave reaches (shared by rebuild and
    /// update), with w_i from the node's cached window.
    fn compute_source(
        &mut self,
        grid: &OccupancyGrid,
        source: FieldSource,
        slot: u32,
    ) -> SourceState {
        let cell = grid.world_to_cell(source.x_m, source.y_m);
        let mut state = SourceState {
            source,
            slot,
            cell,
            contribution: None,
        };
        let (Some(center), true) = (cell, source.relevance > 0.0 && source.relevance.is_finite())
        else {
            return state;
        };
        let Some(p) = WindowParams::of(&self.config, grid.resolution_m()) else {
            return state;
        };
        let window = self
            .cache
            .window(source.id, center, grid, &p, &mut self.scratch);
        let rect = window.rect_at(center);
        if !rect.is_empty() {
            state.contribution = Some(Contribution {
                rect,
                relevance: source.relevance,
                window,
            });
        }
        state
    }

    /// Swap a source's contribution in the top-K lists and refresh the touched values.
    fn replace_contribution(
        &mut self,
        slot: u32,
        old: Option<&Contribution>,
        new: Option<&Contribution>,
    ) {
        let Some(g) = self.geometry else {
            return;
        };
        let w = g.width as usize;
        let n = g.width as usize * g.height as usize;
        let k = self.k;
        let mut dirty_cells: Vec<usize> = Vec::new();
        let mut dirty_rect = CellRect::EMPTY;
        if let Some(old) = old {
            let (top_values, top_ids, dirty) =
                (&mut self.top_values, &mut self.top_ids, &mut self.dirty);
            old.for_each_positive(w, |col, row, cell, _| {
                let was_full = top_ids[(k - 1) * n + cell] != EMPTY_ID;
                if remove_top(top_values, top_ids, n, k, cell, slot) && was_full && !dirty[cell] {
                    // A full list lost an entry: the next best may be any covering source.
                    dirty[cell] = true;
                    dirty_cells.push(cell);
                    dirty_rect = dirty_rect.including(CellIndex::new(col, row));
                }
            });
        }
        if let Some(new) = new {
            let (top_values, top_ids, dirty) =
                (&mut self.top_values, &mut self.top_ids, &self.dirty);
            new.for_each_positive(w, |_, _, cell, v| {
                if !dirty[cell] {
                    insert_top(top_values, top_ids, n, k, cell, v, slot);
                }
            });
        }
        if !dirty_cells.is_empty() {
            for &cell in &dirty_cells {
                for j in 0..k {
                    self.top_values[j * n + cell] = 0.0;
                    self.top_ids[j * n + cell] = EMPTY_ID;
                }
            }
            // Re-rank dirty cells from every contribution covering them (the new one of
            // this slot included; the caller inserts it into `sources` afterwards).
            let mut covering: Vec<(u32, &Contribution)> = self
                .sources
                .values()
                .filter_map(|s| s.contribution.as_ref().map(|c| (s.slot, c)))
                .filter(|(_, c)| c.rect.intersects(&dirty_rect))
                .collect();
            if let Some(new) = new
                && new.rect.intersects(&dirty_rect)
            {
                covering.push((slot, new));
            }
            for (sid, c) in covering {
                let r = CellRect {
                    col0: c.rect.col0.max(dirty_rect.col0),
                    row0: c.rect.row0.max(dirty_rect.row0),
                    col1: c.rect.col1.min(dirty_rect.col1),
                    row1: c.rect.row1.min(dirty_rect.row1),
                };
                for row in r.row0..r.row1 {
                    for col in r.col0..r.col1 {
                        let cell = row as usize * w + col as usize;
                        if !self.dirty[cell] {
                            continue;
                        }
                        let v = c.at(col, row);
                        if v > 0.0 {
                            insert_top(&mut self.top_values, &mut self.top_ids, n, k, cell, v, sid);
                        }
                    }
                }
            }
            for &cell in &dirty_cells {
                self.dirty[cell] = false;
            }
        }
        let old_rect = old.map_or(CellRect::EMPTY, |c| c.rect);
        let new_rect = new.map_or(CellRect::EMPTY, |c| c.rect);
        if old_rect.intersects(&new_rect) {
            // Overlapping maps (a small move): one pass over their union.
            self.refresh_values(old_rect.union(new_rect));
        } else {
            self.refresh_values(old_rect);
            self.refresh_values(new_rect);
        }
    }

    /// S = Σ of the top-K list, summed largest first, for every cell of `rect` (empty
    /// entries are +0 and leave the sum's bits unchanged).
    fn refresh_values(&mut self, rect: CellRect) {
        let Some(g) = self.geometry else {
            return;
        };
        if rect.is_empty() {
            return;
        }
        let w = g.width as usize;
        let n = w * g.height as usize;
        let (c0, c1) = (
            rect.col0.min(g.width) as usize,
            rect.col1.min(g.width) as usize,
        );
        if c0 >= c1 {
            return;
        }
        for row in rect.row0..rect.row1.min(g.height) {
            let base = row as usize * w;
            let out = &mut self.values[base + c0..base + c1];
            out.fill(0.0);
            for j in 0..self.k {
                let plane = &self.top_values[j * n + base + c0..j * n + base + c1];
                for (o, &v) in out.iter_mut().zip(plane) {
                    *o += v;
                }
            }
        }
    }
}

/// Merge one row of a contribution (s · weights, entering as `slot`) into the top-K
/// planes at grid indices `base..base + weights.len()`: every value is a carry that
/// goes down the K planes, swapping with each entry it outranks (value descending, slot
/// ascending on ties), so a plane pass is branch-free element-wise selects.
#[allow(clippy::too_many_arguments)]
#[inline]
fn merge_row(
    top_values: &mut [f32],
    top_ids: &mut [u32],
    n: usize,
    k: usize,
    base: usize,
    weights: &[f32],
    relevance: f32,
    slot: u32,
    carry_values: &mut [f32],
    carry_ids: &mut [u32],
) {
    let len = weights.len();
    if k == 3 {
        merge_row_3(top_values, top_ids, n, base, weights, relevance, slot);
        return;
    }
    let (cv, ci) = (&mut carry_values[..len], &mut carry_ids[..len]);
    for ((v, i), &w) in cv.iter_mut().zip(ci.iter_mut()).zip(weights) {
        let x = relevance * w;
        *v = x;
        *i = if x > 0.0 { slot } else { EMPTY_ID };
    }
    for j in 0..k {
        let off = j * n + base;
        let pv = &mut top_values[off..off + len];
        let pi = &mut top_ids[off..off + len];
        for x in 0..len {
            let (tv, ti, v, i) = (pv[x], pi[x], cv[x], ci[x]);
            let beats = v > tv || (v == tv && i < ti);
            pv[x] = if beats { v } else { tv };
            pi[x] = if beats { i } else { ti };
            cv[x] = if beats { tv } else { v };
            ci[x] = if beats { ti } else { i };
        }
    }
}

/// [`merge_row`] for K = 3 (the default): one pass, the three planes in registers.
#[inline]
fn merge_row_3(
    top_values: &mut [f32],
    top_ids: &mut [u32],
    n: usize,
    base: usize,
    weights: &[f32],
    relevance: f32,
    slot: u32,
) {
    let len = weights.len();
    let (v0, rest) = top_values.split_at_mut(n);
    let (v1, v2) = rest.split_at_mut(n);
    let (i0, rest) = top_ids.split_at_mut(n);
    let (i1, i2) = rest.split_at_mut(n);
    let r = base..base + len;
    let (v0, v1, v2) = (&mut v0[r.clone()], &mut v1[r.clone()], &mut v2[r.clone()]);
    let (i0, i1, i2) = (&mut i0[r.clone()], &mut i1[r.clone()], &mut i2[..][r]);
    for x in 0..len {
        let v = relevance * weights[x];
        let i = slot;
        let (t0, t1, t2) = (v0[x], v1[x], v2[x]);
        let (d0, d1, d2) = (i0[x], i1[x], i2[x]);
        // Slots enter in ascending order, so a tie in value never outranks (the entry
        // there has a lower slot) and 0 outranks nothing: rank by value alone.
        let b0 = v > t0;
        let b1 = v > t1;
        let b2 = v > t2;
        // Flat selects (no branches), so the loop vectorises.
        let (m0, m1) = (if b0 { t0 } else { v }, if b1 { t1 } else { v });
        let (e0, e1) = (if b0 { d0 } else { i }, if b1 { d1 } else { i });
        v2[x] = if b2 { m1 } else { t2 };
        i2[x] = if b2 { e1 } else { d2 };
        v1[x] = if b1 { m0 } else { t1 };
        i1[x] = if b1 { e0 } else { d1 };
        v0[x] = if b0 { v } else { t0 };
        i0[x] = if b0 { i } else { d0 };
    }
}

/// Insert (v, id) into a cell's list sorted by value descending, ties by id ascending.
#[inline]
fn insert_top(
    values: &mut [f32],
    ids: &mut [u32],
    n: usize,
    k: usize,
    cell: usize,
    v: f32,
    id: u32,
) {
    let (mut cv, mut ci) = (v, id);
    for j in 0..k {
        let p = j * n + cell;
        let (tv, ti) = (values[p], ids[p]);
        if cv > tv || (cv == tv && ci < ti) {
            values[p] = cv;
            ids[p] = ci;
            if ti == EMPTY_ID {
                return;
            }
            cv = tv;
            ci = ti;
        }
    }
}

/// Remove `id` from a cell's list; says whether it was there.
#[inline]
fn remove_top(
    values: &mut [f32],
    ids: &mut [u32],
    n: usize,
    k: usize,
    cell: usize,
    id: u32,
) -> bool {
    if id == EMPTY_ID {
        return false;
    }
    let Some(pos) = (0..k).find(|&j| ids[j * n + cell] == id) else {
        return false;
    };
    for j in pos..k - 1 {
        values[j * n + cell] = values[(j + 1) * n + cell];
        ids[j * n + cell] = ids[(j + 1) * n + cell];
    }
    values[(k - 1) * n + cell] = 0.0;
    ids[(k - 1) * n + cell] = EMPTY_ID;
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::t_world_camera;
    use crate::detection::{Detection, ObservationView};
    use crate::graph::{GraphConfig, VerificationOutcome, ViewFeedback};
    use nalgebra::{Point3, Vector3};
    use proptest::prelude::*;

    fn open_grid(w: u32, h: u32, res: f64) -> OccupancyGrid {
        let mut g = OccupancyGrid::new(0.0, 0.0, res, w, h).unwrap();
        g.fill_rect(g.bounds(), CellState::Free);
        g
    }

    fn src(id: u64, x: f64, y: f64, s: f32) -> FieldSource {
        FieldSource {
            id: NodeId(id),
            x_m: x,
            y_m: y,
            relevance: s,
        }
    }

    #[test]
    fn single_source_decays_geodesically_and_vanishes_beyond_r() {
        let g = open_grid(100, 100, 0.1);
        let mut f = SemanticField::new(FieldConfig::default());
        f.rebuild(&g, &[src(0, 5.05, 5.05, 0.5)]);
        let at = |x: f64, y: f64| f.value(g.world_to_cell(x, y).unwrap());
        assert!((at(5.05, 5.05) - 0.5).abs() < 1e-6);
        let expected = 0.5 * (-2.0f32 / 1.5).exp();
        assert!(
            (at(7.05, 5.05) - expected).abs() < 1e-5,
            "{}",
            at(7.05, 5.05)
        );
        assert!(at(8.95, 5.05) > 0.0);
        assert_eq!(at(9.15, 5.05), 0.0, "beyond R = 4 m");
        assert_eq!(f.peak().map(|p| p.0), g.world_to_cell(5.05, 5.05));
    }

    #[test]
    fn field_does_not_pass_through_walls() {
        let mut g = open_grid(100, 60, 0.1);
        // Wall at x = 6 m spanning the whole height: nothing behind it.
        g.fill_rect(
            CellRect {
                col0: 60,
                row0: 0,
                col1: 61,
                row1: 60,
            },
            CellState::Obstacle,
        );
        let mut f = SemanticField::new(FieldConfig::default());
        f.rebuild(&g, &[src(0, 4.95, 3.05, 1.0)]);
        let behind = g.world_to_cell(6.55, 3.05).unwrap();
        assert_eq!(
            f.value(behind),
            0.0,
            "1.6 m away in Euclidean terms, but walled off"
        );
        assert!(f.value(g.world_to_cell(5.85, 3.05).unwrap()) > 0.0);
        // Unknown space does not carry the field either.
        let mut g2 = open_grid(100, 60, 0.1);
        g2.fill_rect(
            CellRect {
                col0: 60,
                row0: 0,
                col1: 100,
                row1: 60,
            },
            CellState::Unknown,
        );
        f.rebuild(&g2, &[src(0, 4.95, 3.05, 1.0)]);
        assert_eq!(f.value(g2.world_to_cell(6.55, 3.05).unwrap()), 0.0);
    }

    #[test]
    fn top_k_sums_only_the_largest_contributions() {
        let g = open_grid(60, 60, 0.1);
        let cfg = FieldConfig {
            top_k: 2,
            ..FieldConfig::default()
        };
        let mut f = SemanticField::new(cfg);
        let sources = [
            src(0, 3.05, 3.05, 0.3),
            src(1, 3.05, 3.05, 0.2),
            src(2, 3.05, 3.05, 0.1),
        ];
        f.rebuild(&g, &sources);
        assert!((f.value(g.world_to_cell(3.05, 3.05).unwrap()) - 0.5).abs() < 1e-6);
        f.remove_source(&g, NodeId(0));
        assert!((f.value(g.world_to_cell(3.05, 3.05).unwrap()) - 0.3).abs() < 1e-6);
    }

    /// A detection at the place and with the feature of `graph`'s only node.
    fn detection_of(graph: &SceneGraph) -> Detection {
        let n = graph.nodes().next().unwrap();
        Detection {
            category: n.category.clone(),
            attributes: vec![],
            score: 0.9,
            centroid_world: n.position_m,
            extent_world_m: Vector3::new(1.0, 1.0, 0.6),
            feature: n.feature.clone(),
            view: ObservationView {
                frame_seq: 0,
                t_world_camera: t_world_camera(0.0, 0.0, 0.0, 1.0),
                bbox_px: [0, 0, 1, 1],
                quality: 1.0,
                crop: None,
            },
        }
    }

    fn node_with(feature: Vec<f32>) -> (SceneGraph, NodeId) {
        let mut graph = SceneGraph::new();
        let det = Detection {
            category: "bed".into(),
            attributes: vec![],
            score: 0.9,
            centroid_world: Point3::new(2.0, 2.0, 0.3),
            extent_world_m: Vector3::new(1.0, 1.0, 0.6),
            feature,
            view: ObservationView {
                frame_seq: 0,
                t_world_camera: t_world_camera(0.0, 0.0, 0.0, 1.0),
                bbox_px: [0, 0, 1, 1],
                quality: 1.0,
                crop: None,
            },
        };
        let r = graph.integrate(&GraphConfig::default(), 0, &[det]);
        (graph, r.assigned[0])
    }

    #[test]
    fn rejected_node_contributes_nothing_but_uncertain_one_does() {
        let (mut graph, id) = node_with(vec![1.0, 0.0]);
        let goal = GoalQuery {
            goal: GoalId(7),
            feature: vec![1.0, 0.2],
            baseline: 0.5,
            rooms: Vec::new(),
        };
        let s = relevance(graph.node(id).unwrap(), &goal);
        assert!((s - (1.0 / 1.04f32.sqrt() - 0.5)).abs() < 1e-5, "{s}");
        let fb = |outcome| ViewFeedback {
            pose_m_rad: [0.0, 0.0, 0.0],
            outcome,
            note: String::new(),
        };
        let cfg = GraphConfig::default();
        let g = open_grid(80, 80, 0.1);
        let mut f = SemanticField::new(FieldConfig::default());
        graph
            .record_verification(&cfg, id, GoalId(7), fb(VerificationOutcome::NoUncertain))
            .unwrap();
        f.sync(&g, &field_sources(&graph, &goal, &FieldConfig::default()));
        assert!(f.peak().is_some(), "No-Uncertain does not suppress");
        graph
            .record_verification(&cfg, id, GoalId(7), fb(VerificationOutcome::NoConfirmed))
            .unwrap();
        let report = f.sync(&g, &field_sources(&graph, &goal, &FieldConfig::default()));
        assert_eq!(report.sources_updated, 1);
        assert!(
            f.values().iter().all(|&v| v == 0.0),
            "No-Confirmed gates to zero"
        );
        // The rejection is per goal: another goal still sees the node.
        let other = GoalQuery {
            goal: GoalId(8),
            ..goal.clone()
        };
        f.sync(&g, &field_sources(&graph, &other, &FieldConfig::default()));
        assert!(f.peak().is_some());
        // Below the baseline: no source.
        let unrelated = GoalQuery {
            goal: GoalId(8),
            feature: vec![0.0, 1.0],
            baseline: 0.1,
            rooms: Vec::new(),
        };
        assert_eq!(relevance(graph.node(id).unwrap(), &unrelated), 0.0);
    }

    /// Room words and a goal in 3-D features: axis 0 "bathroom-ness", axis 1
    /// "bedroom-ness", axis 2 other. The goal ("toilet") is bathroom-like but far from
    /// the test nodes directly.
    fn bathroom_goal() -> (Vec<Vec<f32>>, GoalQuery) {
        let rooms = vec![vec![1.0, 0.0, 0.0], vec![0.0, 1.0, 0.0]];
        let goal = GoalQuery {
            goal: GoalId(1),
            feature: vec![0.6, 0.0, 0.8],
            baseline: 0.9,
            rooms: rooms.clone(),
        };
        (rooms, goal)
    }

    #[test]
    fn room_context_lights_a_node_of_the_goals_room_and_not_of_another() {
        let (rooms, goal) = bathroom_goal();
        let (bath_graph, bath) = node_with(vec![0.5, 0.0, -0.866]);
        let (bed_graph, bed) = node_with(vec![0.0, 0.6, -0.8]);
        let (bath, bed) = (bath_graph.node(bath).unwrap(), bed_graph.node(bed).unwrap());
        assert_eq!(relevance(bath, &goal), 0.0, "below b(q) directly");
        assert_eq!(field_relevance(bath, &goal, None), 0.0, "context off");
        let config = FieldConfig {
            context_weight: 0.5,
            context_temperature: 0.05,
            context_floor: 0.3,
            ..FieldConfig::default()
        };
        let context = RoomContext::of(&goal, &config).expect("context on");
        let c_bath = context.similarity(&bath.feature, &rooms).unwrap();
        let c_bed = context.similarity(&bed.feature, &rooms).unwrap();
        assert!(c_bath > 0.99 && c_bed < 0.01, "{c_bath} {c_bed}");
        let s_bath = field_relevance(bath, &goal, Some(&context));
        assert!((s_bath - 0.5 * (c_bath - 0.3)).abs() < 1e-6, "{s_bath}");
        assert_eq!(field_relevance(bed, &goal, Some(&context)), 0.0);
        // Off without room words, or with weight 0.
        let no_rooms = GoalQuery {
            rooms: Vec::new(),
            ..goal.clone()
        };
        assert!(RoomContext::of(&no_rooms, &config).is_none());
        assert!(RoomContext::of(&goal, &FieldConfig::default()).is_none());
        // A feature of another length has no distribution (no panic, no relevance).
        assert!(room_distribution(&[1.0, 0.0], &rooms, 0.05).is_none());
    }

    #[test]
    fn cached_room_distributions_give_the_uncached_relevance_bit_for_bit() {
        let (_, goal) = bathroom_goal();
        let config = FieldConfig {
            context_weight: 0.5,
            ..FieldConfig::default()
        };
        let (mut graph, id) = node_with(vec![0.5, 0.0, -0.866]);
        let mut cache = RoomDistributions::default();
        let bits =
            |s: Vec<FieldSource>| s.iter().map(|s| s.relevance.to_bits()).collect::<Vec<_>>();
        let first = field_sources_with(&graph, &goal, &config, &mut cache);
        assert!(first[0].relevance > 0.0);
        let first_bits = bits(first);
        assert_eq!(first_bits, bits(field_sources(&graph, &goal, &config)));
        assert_eq!(cache.len(), 1);
        // The node's feature changes (a detection merged into it): the entry is renewed,
        // not served stale.
        let before = graph.node(id).unwrap().feature.clone();
        let (other, _) = node_with(vec![0.4, 0.3, -0.866]);
        let mut detection = detection_of(&other);
        detection.view.frame_seq = 1;
        graph.integrate(&GraphConfig::default(), 1, &[detection]);
        assert_eq!(graph.node_count(), 1, "merged into the node");
        assert_ne!(graph.node(id).unwrap().feature, before);
        let changed = field_sources_with(&graph, &goal, &config, &mut cache);
        assert_ne!(changed[0].relevance.to_bits(), first_bits[0]);
        assert_eq!(bits(changed), bits(field_sources(&graph, &goal, &config)));
        // Other room words or another temperature empty the cache.
        let hotter = FieldConfig {
            context_temperature: 0.5,
            ..config.clone()
        };
        assert_eq!(
            bits(field_sources_with(&graph, &goal, &hotter, &mut cache)),
            bits(field_sources(&graph, &goal, &hotter))
        );
    }

    #[derive(Clone, Debug)]
    enum Op {
        Upsert(u8, u8, u8, u8),
        Remove(u8),
        Wall(u8, u8, u8, bool),
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            6 => (0u8..12, 0u8..40, 0u8..40, 0u8..5).prop_map(|(i, x, y, s)| Op::Upsert(i, x, y, s)),
            2 => (0u8..12).prop_map(Op::Remove),
            2 => (0u8..40, 0u8..40, 1u8..8, any::<bool>()).prop_map(|(c, r, l, v)| Op::Wall(c, r, l, v)),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// §II-B2: any sequence of local updates equals a full rebuild, cell for cell.
        #[test]
        fn local_updates_equal_full_rebuild(
            obstacles in proptest::collection::vec(proptest::bool::weighted(0.15), 40 * 40),
            unknown in proptest::collection::vec(proptest::bool::weighted(0.05), 40 * 40),
            ops in proptest::collection::vec(op(), 1..30),
            top_k in 1usize..4,
        ) {
            let cells = obstacles.iter().zip(&unknown).map(|(&o, &u)| {
                if o { CellState::Obstacle } else if u { CellState::Unknown } else { CellState::Free }
            }).collect();
            let mut g = OccupancyGrid::from_cells(0.0, 0.0, 0.1, 40, 40, cells).unwrap();
            let cfg = FieldConfig { decay_length_m: 0.6, cutoff_radius_m: 1.2, top_k, source_escape_m: 0.25, ..FieldConfig::default() };
            let mut local = SemanticField::new(cfg.clone());
            local.rebuild(&g, &[]);
            let mut current: BTreeMap<NodeId, FieldSource> = BTreeMap::new();
            for op in ops {
                match op {
                    Op::Upsert(i, x, y, s) => {
                        // Relevance levels include ties and zero.
                        let s = [0.0, 0.1, 0.25, 0.25, 0.6][s as usize];
                        let fs = src(u64::from(i), f64::from(x) * 0.1 + 0.05, f64::from(y) * 0.1 + 0.05, s);
                        current.insert(fs.id, fs);
                        local.update_source(&g, fs);
                    }
                    Op::Remove(i) => {
                        current.remove(&NodeId(u64::from(i)));
                        local.remove_source(&g, NodeId(u64::from(i)));
                    }
                    Op::Wall(c, r, len, vertical) => {
                        let (c, r, len) = (u32::from(c), u32::from(r), u32::from(len));
                        let rect = if vertical {
                            CellRect { col0: c, row0: r, col1: c + 1, row1: (r + len).min(40) }
                        } else {
                            CellRect { col0: c, row0: r, col1: (c + len).min(40), row1: r + 1 }
                        };
                        g.fill_rect(rect, CellState::Obstacle);
                        local.refresh_region(&g, rect);
                    }
                }
            }
            let all: Vec<FieldSource> = current.values().copied().collect();
            let mut full = SemanticField::new(cfg);
            full.rebuild(&g, &all);
            for (i, (a, b)) in local.values().iter().zip(full.values()).enumerate() {
                prop_assert!(a.to_bits() == b.to_bits(), "cell {}: local {} vs full {}", i, a, b);
            }
            // And sync from scratch agrees too.
            let mut synced = SemanticField::new(full.config().clone());
            synced.rebuild(&g, &[]);
            synced.sync(&g, &all);
            prop_assert_eq!(synced.values(), full.values());
            // The engine before the window cache gives the same bits.
            let old = crate::field_baseline::rebuild_values(full.config(), &g, &all);
            prop_assert!(bits(&old) == bits(full.values()), "baseline differs");
            // A goal switch on the warm cache of the locally updated field (windows
            // computed before walls went up included) equals a cold rebuild.
            let switched: Vec<FieldSource> = all
                .iter()
                .map(|s| FieldSource { relevance: [0.6, 0.0, 0.25, 0.1][(s.id.0 % 4) as usize], ..*s })
                .collect();
            local.rebuild(&g, &switched);
            let mut cold = SemanticField::new(full.config().clone());
            cold.rebuild(&g, &switched);
            prop_assert!(bits(local.values()) == bits(cold.values()), "goal switch on a warm cache");
            prop_assert_eq!(cold.cache_stats().hits, 0);
        }

        /// Grid changes the field is not told about (no `refresh_region`) and grid
        /// growth: a rebuild on the warm cache equals a cold one, and only windows whose
        /// search area changed are recomputed.
        #[test]
        fn warm_cache_rebuild_after_grid_changes_equals_cold(
            obstacles in proptest::collection::vec(proptest::bool::weighted(0.15), 40 * 40),
            positions in proptest::collection::vec((0u8..40, 0u8..40), 1..12),
            walls in proptest::collection::vec((0u8..40, 0u8..40, 1u8..8, any::<bool>()), 0..4),
            grow in proptest::option::of((0u8..4, 0u8..4)),
        ) {
            let cells = obstacles.iter().map(|&o| if o { CellState::Obstacle } else { CellState::Free }).collect();
            let mut g = OccupancyGrid::from_cells(0.0, 0.0, 0.1, 40, 40, cells).unwrap();
            let cfg = FieldConfig { decay_length_m: 0.6, cutoff_radius_m: 1.2, source_escape_m: 0.25, ..FieldConfig::default() };
            let sources: Vec<FieldSource> = positions
                .iter()
                .enumerate()
                .map(|(i, &(x, y))| src(i as u64, f64::from(x) * 0.1 + 0.05, f64::from(y) * 0.1 + 0.05, 0.5))
                .collect();
            let mut warm = SemanticField::new(cfg.clone());
            warm.rebuild(&g, &sources);
            for &(c, r, len, vertical) in &walls {
                let (c, r, len) = (u32::from(c), u32::from(r), u32::from(len));
                let rect = if vertical {
                    CellRect { col0: c, row0: r, col1: c + 1, row1: (r + len).min(40) }
                } else {
                    CellRect { col0: c, row0: r, col1: (c + len).min(40), row1: r + 1 }
                };
                g.fill_rect(rect, CellState::Obstacle);
            }
            if let Some((left, bottom)) = grow {
                // Grow by whole cells on the low sides (and 2 m on the others).
                g.grow_to_include(-f64::from(left) * 0.1, -f64::from(bottom) * 0.1, 4.0, 4.0, 0.0, 2.0).unwrap();
            }
            let misses = warm.cache_stats().misses;
            let switched: Vec<FieldSource> = sources.iter().map(|s| FieldSource { relevance: 0.3, ..*s }).collect();
            warm.rebuild(&g, &switched);
            let mut cold = SemanticField::new(cfg);
            cold.rebuild(&g, &switched);
            prop_assert!(bits(warm.values()) == bits(cold.values()));
            if walls.is_empty() {
                // Nothing changed around any node: no geodesic recomputed (growth moves
                // windows with the cells, only those cut by the old edge are redone).
                if grow.is_none() {
                    prop_assert_eq!(warm.cache_stats().misses, misses);
                }
            }
        }
    }

    fn bits(values: &[f32]) -> Vec<u32> {
        values.iter().map(|v| v.to_bits()).collect()
    }

    /// The synthetic house's field with its sources scaled: another goal.
    fn house_and_goals() -> (
        crate::synthetic::SyntheticHouse,
        Vec<FieldSource>,
        Vec<FieldSource>,
    ) {
        let house = crate::synthetic::SyntheticHouse::generate(&crate::synthetic::HouseSpec {
            sources: 40,
            ..crate::synthetic::HouseSpec::default()
        });
        let a = house.sources.clone();
        let b: Vec<FieldSource> = a
            .iter()
            .enumerate()
            .map(|(i, s)| FieldSource {
                relevance: [0.9, 0.0, 0.3, 0.55][i % 4],
                ..*s
            })
            .collect();
        (house, a, b)
    }

    #[test]
    fn goal_switch_with_a_warm_cache_computes_no_geodesic_and_matches_cold() {
        let (house, a, b) = house_and_goals();
        let g = &house.truth;
        let mut f = SemanticField::new(FieldConfig::default());
        f.rebuild(g, &a);
        let warmed = f.cache_stats();
        assert_eq!(warmed.hits, 0);
        assert!(warmed.misses > 0 && warmed.entries as u64 == warmed.misses);
        assert!(f.cache_bytes() > 0 && f.cache_bytes() == warmed.bytes);
        for goal in [&b, &a, &b] {
            f.rebuild(g, goal);
            let mut cold = SemanticField::new(FieldConfig::default());
            cold.rebuild(g, goal);
            assert_eq!(bits(f.values()), bits(cold.values()));
            assert_eq!(
                bits(f.values()),
                bits(&crate::field_baseline::rebuild_values(f.config(), g, goal))
            );
        }
        assert_eq!(
            f.cache_stats().misses,
            warmed.misses,
            "no geodesic recomputed"
        );
        // `clear` (a goal without a query) keeps the cache.
        f.clear();
        assert!(f.values().is_empty() && f.dimensions().is_none());
        f.rebuild(g, &a);
        assert_eq!(f.cache_stats().misses, warmed.misses);
        // Sync with new relevances at the same cells is a local update from the cache.
        f.sync(g, &b);
        assert_eq!(f.cache_stats().misses, warmed.misses);
        let mut cold = SemanticField::new(FieldConfig::default());
        cold.rebuild(g, &b);
        assert_eq!(bits(f.values()), bits(cold.values()));
    }

    #[test]
    fn refresh_region_invalidates_only_windows_the_change_touches() {
        let (house, a, _) = house_and_goals();
        let mut g = house.truth.clone();
        let mut f = SemanticField::new(FieldConfig::default());
        f.rebuild(&g, &a);
        let before = f.cache_stats();
        // A wall segment across a free cell about 1 m from the first source.
        let centre = g.world_to_cell(a[0].x_m, a[0].y_m).unwrap();
        let c = (0..g.len())
            .map(|i| g.cell_at(i))
            .find(|c| {
                let (dc, dr) = (
                    i64::from(c.col) - i64::from(centre.col),
                    i64::from(c.row) - i64::from(centre.row),
                );
                (dc * dc + dr * dr == 400) && g.get(*c) == Some(CellState::Free)
            })
            .unwrap();
        let rect = CellRect {
            col0: c.col,
            row0: c.row.saturating_sub(5),
            col1: c.col + 1,
            row1: c.row + 5,
        };
        g.fill_rect(rect, CellState::Obstacle);
        let refreshed = f.refresh_region(&g, rect);
        let after = f.cache_stats();
        assert!(after.invalidations >= 1, "{after:?}");
        assert!(after.invalidations as usize <= refreshed);
        // Sources near the wall were recomputed, but only the windows that changed
        // cost a geodesic; the rest came back from the cache.
        assert_eq!(after.misses - before.misses, after.invalidations);
        assert!(after.hits - before.hits + after.invalidations == refreshed as u64);
        let mut cold = SemanticField::new(FieldConfig::default());
        cold.rebuild(&g, &a);
        assert_eq!(bits(f.values()), bits(cold.values()));
        // A rectangle where nothing changed invalidates nothing.
        let far = CellRect {
            col0: 0,
            row0: 0,
            col1: 3,
            row1: 3,
        };
        f.refresh_region(&g, far);
        assert_eq!(f.cache_stats().invalidations, after.invalidations);
    }

    #[test]
    fn growth_keeps_the_windows_of_nodes_away_from_the_old_edge() {
        let (house, a, b) = house_and_goals();
        let mut g = house.truth.clone();
        let mut f = SemanticField::new(FieldConfig::default());
        f.rebuild(&g, &a);
        let before = f.cache_stats();
        let (x0, y0) = (g.origin_x_m(), g.origin_y_m());
        let growth = g
            .grow_to_include(x0 - 1.0, y0 - 1.0, x0, y0, 0.0, 5.0)
            .unwrap();
        assert!(growth.grew);
        let report = f.sync(&g, &b);
        assert!(report.rebuilt);
        let after = f.cache_stats();
        assert!(after.hits - before.hits > 0, "windows survive growth");
        let mut cold = SemanticField::new(FieldConfig::default());
        cold.rebuild(&g, &b);
        assert_eq!(bits(f.values()), bits(cold.values()));
    }

    #[test]
    fn the_cap_bounds_the_cache_and_results_do_not_move() {
        let (house, a, b) = house_and_goals();
        let g = &house.truth;
        let mut f = SemanticField::new(FieldConfig::default());
        f.set_cache_cap_bytes(0);
        f.rebuild(g, &a);
        // Windows in use are kept (they are the contributions); the rest is evicted.
        let held = f.cache_bytes();
        f.rebuild(g, &b);
        let stats = f.cache_stats();
        assert!(stats.evictions > 0, "{stats:?}");
        assert!(f.cache_bytes() <= held);
        let mut cold = SemanticField::new(FieldConfig::default());
        cold.rebuild(g, &b);
        assert_eq!(bits(f.values()), bits(cold.values()));
        f.rebuild(g, &a);
        let mut cold = SemanticField::new(FieldConfig::default());
        cold.rebuild(g, &a);
        assert_eq!(bits(f.values()), bits(cold.values()));
        assert!(
            f.cache_stats().misses > stats.misses,
            "evicted windows recomputed"
        );
        // Removing every source frees every window.
        let ids: Vec<NodeId> = f.sources().map(|s| s.id).collect();
        for id in ids {
            f.remove_source(g, id);
        }
        assert_eq!(f.cache_bytes(), 0);
        assert!(f.values().iter().all(|&v| v == 0.0));
    }
}
