//! [`GraphReplica`]: a consumer's copy of mapping's scene graph, kept by applying every
//! `graph/delta` batch in order and rebuilt from a snapshot (request-response to mapping)
//! when a batch is missing, mapping restarted, or the node counts disagree
//! (docs/design.md, restarts and snapshots).

use cgfm_core::graph::SceneGraph;
use cgfm_stage::{Outbox, StageError};
use cgfm_wire::graph::GraphDeltaBatch;

/// How long a consumer waits for mapping's snapshot.
pub use cgfm_stage::SNAPSHOT_TIMEOUT;

/// What [`GraphReplica::receive`] did with a batch.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Received {
    /// Applied (directly, or after a resynchronisation).
    Applied,
    /// Already contained (a batch sent again for a repeated frame, or covered by the
    /// snapshot).
    AlreadyHad,
    /// The replica is behind and no snapshot could be had: the batch was not applied.
    OutOfSync,
}

/// The replica and the sequence number of the last batch it contains.
pub struct GraphReplica {
    graph: SceneGraph,
    seq: u64,
    in_sync: bool,
    /// Resynchronisations done so far.
    pub resyncs: u64,
}

impl Default for GraphReplica {
    fn default() -> Self {
        Self::new()
    }
}

impl GraphReplica {
    /// An empty replica that expects batch 1 (a graph started together with mapping).
    /// A stage that starts late finds out from the first batch's sequence number.
    pub fn new() -> Self {
        Self {
            graph: SceneGraph::new(),
            seq: 0,
            in_sync: true,
            resyncs: 0,
        }
    }

    pub fn graph(&self) -> &SceneGraph {
        &self.graph
    }

    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// `replica_nodes`, `delta_seq`, `resyncs`: what every replica holder reports.
    pub fn gauges(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("replica_nodes", self.graph.node_count() as f64),
            ("delta_seq", self.seq as f64),
            ("resyncs", self.resyncs as f64),
        ]
    }

    /// Forget the sequence (mapping restarted): the next batch resynchronises.
    pub fn invalidate(&mut self) {
        self.in_sync = false;
    }

    /// Applies `batch`, resynchronising from mapping's snapshot first when needed.
    pub fn receive(
        &mut self,
        batch: &GraphDeltaBatch,
        out: &mut dyn Outbox,
        stage: &str,
    ) -> Result<Received, StageError> {
        if self.in_sync && batch.seq <= self.seq {
            return Ok(Received::AlreadyHad);
        }
        if !self.in_sync || batch.seq != self.seq + 1 {
            tracing::info!(
                stage,
                have = self.seq,
                got = batch.seq,
                "graph replica out of sequence: asking mapping for a snapshot"
            );
            if !self.resync(out, stage)? {
                return Ok(Received::OutOfSync);
            }
            if batch.seq <= self.seq {
                return Ok(Received::AlreadyHad);
            }
            if batch.seq != self.seq + 1 {
                self.in_sync = false;
                return Ok(Received::OutOfSync);
            }
        }
        if batch.reset {
            self.graph = SceneGraph::new();
        }
        for delta in &batch.deltas {
            if let Err(error) = self.graph.apply(delta) {
                tracing::warn!(stage, seq = batch.seq, "delta not applicable: {error}");
                self.in_sync = false;
                return Ok(Received::OutOfSync);
            }
        }
        self.seq = batch.seq;
        if self.graph.node_count() as u64 != batch.node_count {
            tracing::warn!(
                stage,
                replica = self.graph.node_count(),
                mapping = batch.node_count,
                "node counts disagree: resynchronising at the next batch"
            );
            self.in_sync = false;
        }
        Ok(Received::Applied)
    }

    /// Replaces the replica with mapping's snapshot; false when mapping did not answer.
    pub fn resync(&mut self, out: &mut dyn Outbox, stage: &str) -> Result<bool, StageError> {
        let Some(snapshot) = cgfm_stage::request_graph_snapshot(out, stage)? else {
            return Ok(false);
        };
        tracing::info!(
            stage,
            seq = snapshot.seq,
            nodes = snapshot.graph.node_count(),
            "graph replica rebuilt from mapping's snapshot"
        );
        self.graph = snapshot.graph;
        self.seq = snapshot.seq;
        self.in_sync = true;
        self.resyncs += 1;
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgfm_core::camera::t_world_camera;
    use cgfm_core::detection::{Detection, ObservationView};
    use cgfm_core::graph::GraphConfig;
    use cgfm_core::grid::CellRect;
    use cgfm_wire::Channel;
    use cgfm_wire::graph::{GraphSnapshot, SNAPSHOT_SERVICE};
    use cgfm_wire::sensor::RgbdFrame;
    use nalgebra::{Point3, Vector3};
    use std::time::Duration;

    /// Answers snapshot requests with `snapshot` (or not at all) and counts them.
    struct SnapshotServer {
        snapshot: Option<GraphSnapshot>,
        requests: u32,
    }

    impl SnapshotServer {
        fn answering(snapshot: Option<GraphSnapshot>) -> Self {
            Self {
                snapshot,
                requests: 0,
            }
        }
    }

    impl Outbox for SnapshotServer {
        fn frame(&mut self, _: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), StageError> {
            Ok(())
        }
        fn grid(
            &mut self,
            _: &mut dyn FnMut(&mut cgfm_wire::map::OccupancyGrid),
        ) -> Result<(), StageError> {
            Ok(())
        }
        fn bytes(&mut self, _: Channel, _: &[u8]) -> Result<(), StageError> {
            Ok(())
        }
        fn request(
            &mut self,
            service: &str,
            _: &[u8],
            _: Duration,
        ) -> Result<Option<Vec<u8>>, StageError> {
            assert_eq!(service, SNAPSHOT_SERVICE);
            self.requests += 1;
            Ok(self
                .snapshot
                .as_ref()
                .map(|s| cgfm_wire::encode(s).expect("encode snapshot")))
        }
    }

    /// Mapping's side: a graph and the batches it publishes, one new chair per frame.
    struct Mapping {
        graph: SceneGraph,
        seq: u64,
    }

    impl Mapping {
        fn new() -> Self {
            Self {
                graph: SceneGraph::new(),
                seq: 0,
            }
        }

        fn next_batch(&mut self, reset: bool) -> GraphDeltaBatch {
            if reset {
                self.graph = SceneGraph::new();
            }
            self.seq += 1;
            let chair = Detection {
                category: "chair".into(),
                attributes: vec![],
                score: 0.9,
                centroid_world: Point3::new(self.seq as f64 * 5.0, 0.0, 0.5),
                extent_world_m: Vector3::new(0.5, 0.5, 0.5),
                feature: vec![],
                view: ObservationView {
                    frame_seq: self.seq,
                    t_world_camera: t_world_camera(0.0, 0.0, 0.0, 1.2),
                    bbox_px: [0, 0, 10, 10],
                    quality: 1.0,
                    crop: None,
                },
            };
            let report = self
                .graph
                .integrate(&GraphConfig::default(), self.seq, &[chair]);
            GraphDeltaBatch {
                seq: self.seq,
                frame_seq: self.seq,
                stamp_ns: 0,
                subtask_index: 0,
                reset,
                deltas: report.deltas,
                assignments: vec![],
                image_width_px: 0,
                image_height_px: 0,
                changed: CellRect::default(),
                grid_grew: false,
                node_count: self.graph.node_count() as u64,
            }
        }

        fn snapshot(&self) -> GraphSnapshot {
            GraphSnapshot {
                seq: self.seq,
                frame_seq: Some(self.seq),
                episode_id: None,
                graph: self.graph.clone(),
            }
        }
    }

    #[test]
    fn batches_in_order_apply_and_a_repeated_one_is_already_had() {
        let (mut mapping, mut replica) = (Mapping::new(), GraphReplica::new());
        let mut server = SnapshotServer::answering(None);
        let first = mapping.next_batch(false);
        let second = mapping.next_batch(false);
        for batch in [&first, &second] {
            assert_eq!(
                replica.receive(batch, &mut server, "t").unwrap(),
                Received::Applied
            );
        }
        assert_eq!(
            replica.receive(&second, &mut server, "t").unwrap(),
            Received::AlreadyHad
        );
        assert_eq!((replica.seq(), replica.resyncs, server.requests), (2, 0, 0));
        assert_eq!(replica.graph(), &mapping.graph);
    }

    #[test]
    fn a_gap_resyncs_from_the_snapshot_then_applies_the_batch() {
        let (mut mapping, mut replica) = (Mapping::new(), GraphReplica::new());
        let first = mapping.next_batch(false);
        replica
            .receive(&first, &mut SnapshotServer::answering(None), "t")
            .unwrap();
        let _lost = mapping.next_batch(false);
        // Mapping's snapshot is taken before batch 3 exists: it holds batch 2.
        let mut server = SnapshotServer::answering(Some(mapping.snapshot()));
        let third = mapping.next_batch(false);
        assert_eq!(
            replica.receive(&third, &mut server, "t").unwrap(),
            Received::Applied
        );
        assert_eq!((replica.seq(), replica.resyncs, server.requests), (3, 1, 1));
        assert_eq!(replica.graph(), &mapping.graph);
        assert_eq!(replica.graph().node_count(), 3);
    }

    #[test]
    fn a_snapshot_that_already_holds_the_batch_makes_it_already_had() {
        let (mut mapping, mut replica) = (Mapping::new(), GraphReplica::new());
        mapping.next_batch(false);
        let second = mapping.next_batch(false);
        let mut server = SnapshotServer::answering(Some(mapping.snapshot()));
        assert_eq!(
            replica.receive(&second, &mut server, "t").unwrap(),
            Received::AlreadyHad
        );
        assert_eq!((replica.seq(), replica.resyncs), (2, 1));
        assert_eq!(replica.graph(), &mapping.graph);
    }

    #[test]
    fn no_snapshot_leaves_it_out_of_sync_until_one_comes() {
        let (mut mapping, mut replica) = (Mapping::new(), GraphReplica::new());
        mapping.next_batch(false);
        let second = mapping.next_batch(false);
        let mut silent = SnapshotServer::answering(None);
        assert_eq!(
            replica.receive(&second, &mut silent, "t").unwrap(),
            Received::OutOfSync
        );
        assert_eq!((replica.seq(), replica.graph().node_count()), (0, 0));
        let snapshot = mapping.snapshot();
        let third = mapping.next_batch(false);
        let mut server = SnapshotServer::answering(Some(snapshot));
        assert_eq!(
            replica.receive(&third, &mut server, "t").unwrap(),
            Received::Applied
        );
        assert_eq!(replica.graph(), &mapping.graph);
    }

    #[test]
    fn a_reset_batch_clears_the_replica() {
        let (mut mapping, mut replica) = (Mapping::new(), GraphReplica::new());
        let mut server = SnapshotServer::answering(None);
        for _ in 0..3 {
            let batch = mapping.next_batch(false);
            replica.receive(&batch, &mut server, "t").unwrap();
        }
        assert_eq!(replica.graph().node_count(), 3);
        let new_building = mapping.next_batch(true);
        assert_eq!(
            replica.receive(&new_building, &mut server, "t").unwrap(),
            Received::Applied
        );
        assert_eq!(replica.graph().node_count(), 1);
        assert_eq!(replica.graph(), &mapping.graph);
        assert_eq!(server.requests, 0);
    }

    #[test]
    fn a_node_count_mismatch_resyncs_at_the_next_batch() {
        let (mut mapping, mut replica) = (Mapping::new(), GraphReplica::new());
        let mut server = SnapshotServer::answering(None);
        let mut first = mapping.next_batch(false);
        // Mapping says it has more nodes than the deltas give the replica.
        first.node_count += 1;
        assert_eq!(
            replica.receive(&first, &mut server, "t").unwrap(),
            Received::Applied
        );
        assert_eq!(server.requests, 0);
        let snapshot = mapping.snapshot();
        let second = mapping.next_batch(false);
        let mut server = SnapshotServer::answering(Some(snapshot));
        assert_eq!(
            replica.receive(&second, &mut server, "t").unwrap(),
            Received::Applied
        );
        assert_eq!((server.requests, replica.resyncs), (1, 1));
        assert_eq!(replica.graph(), &mapping.graph);
    }

    #[test]
    fn invalidate_resyncs_at_the_next_batch_and_gauges_say_so() {
        let (mut mapping, mut replica) = (Mapping::new(), GraphReplica::new());
        let first = mapping.next_batch(false);
        replica
            .receive(&first, &mut SnapshotServer::answering(None), "t")
            .unwrap();
        replica.invalidate();
        let snapshot = mapping.snapshot();
        let second = mapping.next_batch(false);
        let mut server = SnapshotServer::answering(Some(snapshot));
        replica.receive(&second, &mut server, "t").unwrap();
        assert_eq!(server.requests, 1);
        assert_eq!(
            replica.gauges(),
            vec![("replica_nodes", 2.0), ("delta_seq", 2.0), ("resyncs", 1.0)]
        );
    }
}
