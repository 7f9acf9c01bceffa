//! [`GraphReplica`]: a consumer's copy of mapping's scene graph, kept by applying every
//! `graph/delta` batch in order and rebuilt from a snapshot (request-response to mapping)
//! when a batch is missing, mapping restarted, or the node counts disagree
//! (docs/design.md, restarts and snapshots).

use std::time::Duration;

use cgfm_core::graph::SceneGraph;
use cgfm_stage::{Outbox, StageError};
use cgfm_wire::decode;
use cgfm_wire::graph::{GraphDeltaBatch, GraphSnapshot, SNAPSHOT_SERVICE, SnapshotRequest};

/// How long a consumer waits for mapping's snapshot.
pub const SNAPSHOT_TIMEOUT: Duration = Duration::from_secs(3);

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
        let request = cgfm_wire::encode(&SnapshotRequest {
            requester_pid: std::process::id(),
        })
        .map_err(|e| StageError::Failed {
            stage: stage.to_owned(),
            reason: format!("encoding a snapshot request: {e}"),
        })?;
        let Some(bytes) = out.request(SNAPSHOT_SERVICE, &request, SNAPSHOT_TIMEOUT)? else {
            tracing::warn!(stage, "mapping did not answer the snapshot request");
            return Ok(false);
        };
        match decode::<GraphSnapshot>(&bytes) {
            Ok(snapshot) => {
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
            Err(error) => {
                tracing::warn!(stage, "undecodable snapshot: {error}");
                Ok(false)
            }
        }
    }
}
