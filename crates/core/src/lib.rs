//! The algorithms of CGFM-Nav (paper §II-B, §II-C3) as plain Rust: occupancy grid,
//! geodesics, frontiers, scene graph, semantic-frontier field, planner, the base
//! controller (regulated pure pursuit). Values in,
//! values out: no I/O, no clocks, no threads, no bus. Files are read by the callers;
//! `map_server` parses bytes and strings they hand in.

pub mod camera;
pub mod detection;
pub mod error;
pub mod field;
pub mod field_baseline;
pub mod frontier;
pub mod geodesic;
pub mod graph;
pub mod grid;
pub mod map_server;
pub mod mapping;
pub mod planner;
pub mod pursuit;
pub mod quantile;
pub mod scoring;
pub mod similarity;
pub mod subgraph;
pub mod synthetic;

pub use error::GridError;
pub use geodesic::{
    DistanceField, GeodesicScratch, geodesic_bounded, geodesic_from, geodesic_from_sources,
};
pub use graph::{
    GoalId, GraphConfig, GraphDelta, GraphError, NodeId, SceneEdge, SceneGraph, SceneNode,
    SpatialRelation, VerificationOutcome, VerificationRecord, ViewFeedback,
};
pub use grid::{
    CellIndex, CellRect, CellState, GridGrowth, OccupancyGrid, TraversableMask, UnknownCells,
};
