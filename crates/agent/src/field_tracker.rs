//! [`FieldTracker`]: the field stage's logic (docs/design.md, `field`), transport-free.
//!
//! It keeps the semantic-frontier field S(x | q) of the current goal consistent with the
//! graph and the grid: each frame it takes the field sources (nodes with their relevance)
//! and the changed cells; [`FieldTracker::sync`] then brings the field up to date with
//! local updates, or rebuilds it after a new goal or grid growth (a rebuild takes the nodes'
//! geodesic windows from the field's cache where the map around them is unchanged). Local updates equal a
//! full rebuild bit for bit (core's property), so a tracker synced every frame (the field
//! stage) and one synced only when a decision needs it (the in-process agent) give the
//! same values.

use cgfm_core::field::{
    FieldConfig, FieldSource, GoalQuery, RoomDistributions, SemanticField, field_sources_with,
};
use cgfm_core::graph::SceneGraph;
use cgfm_core::grid::{CellRect, OccupancyGrid};

/// The field of one goal and what it still has to catch up with.
pub struct FieldTracker {
    field: SemanticField,
    query: Option<GoalQuery>,
    sources: Vec<FieldSource>,
    pending_change: CellRect,
    stale: bool,
    /// The nodes' room distributions, which do not depend on the goal.
    rooms: RoomDistributions,
}

impl FieldTracker {
    pub fn new(config: FieldConfig) -> Self {
        Self {
            field: SemanticField::new(config),
            query: None,
            sources: Vec::new(),
            pending_change: CellRect::EMPTY,
            stale: true,
            rooms: RoomDistributions::default(),
        }
    }

    /// A new goal (or none: an image goal in which nothing was recognised): the next sync
    /// rebuilds.
    pub fn set_goal(&mut self, query: Option<GoalQuery>) {
        if query.is_none() {
            // Without a goal the field is empty (not the previous goal's); the nodes'
            // geodesic windows do not depend on the goal and stay cached.
            self.field.clear();
        }
        self.query = query;
        self.sources.clear();
        self.stale = true;
    }

    pub fn query(&self) -> Option<&GoalQuery> {
        self.query.as_ref()
    }

    /// One frame's world: the graph after mapping, and the cells that changed.
    pub fn observe(&mut self, graph: &SceneGraph, changed: CellRect, grew: bool) {
        if let Some(query) = &self.query {
            self.sources = field_sources_with(graph, query, self.field.config(), &mut self.rooms);
        }
        if grew {
            self.stale = true;
        }
        self.pending_change = self.pending_change.union(changed);
    }

    /// Brings the field up to date for `grid` (the grid of the last observed frame).
    pub fn sync(&mut self, grid: &OccupancyGrid) -> &SemanticField {
        if self.query.is_none() {
            return &self.field;
        }
        if self.stale {
            self.field.rebuild(grid, &self.sources);
        } else {
            self.field.sync(grid, &self.sources);
            self.field.refresh_region(grid, self.pending_change);
        }
        self.pending_change = CellRect::EMPTY;
        self.stale = false;
        &self.field
    }

    /// The field as of the last sync.
    pub fn field(&self) -> &SemanticField {
        &self.field
    }

    /// Forget everything (a new episode).
    pub fn reset(&mut self) {
        *self = Self::new(self.field.config().clone());
    }
}
