//! [`request_graph_snapshot`]: asking mapping for its whole graph over the
//! `graph/snapshot` service, as every graph replica does after a gap or a restart (the
//! field, reasoning and planner replicas, the live viewer).

use std::time::Duration;

use cgfm_wire::decode;
use cgfm_wire::graph::{GraphSnapshot, SNAPSHOT_SERVICE, SnapshotRequest};

use crate::{Outbox, StageError};

/// How long a stage waits for mapping's snapshot.
pub const SNAPSHOT_TIMEOUT: Duration = Duration::from_secs(3);

/// Mapping's snapshot, or `None` (logged) when it did not answer within
/// [`SNAPSHOT_TIMEOUT`] or answered with bytes that do not decode. An error only when
/// the request cannot be encoded or sent.
pub fn request_graph_snapshot(
    out: &mut dyn Outbox,
    stage: &str,
) -> Result<Option<GraphSnapshot>, StageError> {
    let request = cgfm_wire::encode(&SnapshotRequest {
        requester_pid: std::process::id(),
    })
    .map_err(|e| StageError::Failed {
        stage: stage.to_owned(),
        reason: format!("encoding a snapshot request: {e}"),
    })?;
    let Some(bytes) = out.request(SNAPSHOT_SERVICE, &request, SNAPSHOT_TIMEOUT)? else {
        tracing::warn!(stage, "mapping did not answer the snapshot request");
        return Ok(None);
    };
    match decode::<GraphSnapshot>(&bytes) {
        Ok(snapshot) => Ok(Some(snapshot)),
        Err(error) => {
            tracing::warn!(stage, "undecodable snapshot: {error}");
            Ok(None)
        }
    }
}
