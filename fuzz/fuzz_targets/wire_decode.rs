//! Every message type decoded from the same bytes: typed errors only, never a panic.
//! The first input byte picks a schema id whose header is put in front of the rest, so
//! most inputs reach a body decoder instead of failing the magic check.
#![no_main]

use cgfm_wire::field::FieldFrame;
use cgfm_wire::graph::{GraphDeltaBatch, GraphSnapshot, SnapshotRequest};
use cgfm_wire::launcher::LauncherEvent;
use cgfm_wire::nav::{NavAction, NavDestination, NavStatus};
use cgfm_wire::perception::DetectionBatch;
use cgfm_wire::reason::{Decision, Verdict};
use cgfm_wire::sensor::Odometry;
use cgfm_wire::status::Heartbeat;
use cgfm_wire::task::Goal;
use cgfm_wire::{Message, decode};
use libfuzzer_sys::fuzz_target;

fn header_for<M: Message>(body: &[u8]) -> Vec<u8> {
    let mut bytes = b"CGFM".to_vec();
    bytes.extend_from_slice(&M::SCHEMA_ID.to_le_bytes());
    bytes.extend_from_slice(&M::VERSION.to_le_bytes());
    bytes.extend_from_slice(&(body.len() as u32).to_le_bytes());
    bytes.extend_from_slice(body);
    bytes
}

fn one<M: Message>(raw: &[u8], body: &[u8]) {
    let _ = decode::<M>(raw);
    let _ = decode::<M>(&header_for::<M>(body));
}

fuzz_target!(|data: &[u8]| {
    let body = data.get(1..).unwrap_or_default();
    match data.first().copied().unwrap_or(0) % 14 {
        0 => one::<DetectionBatch>(data, body),
        1 => one::<Goal>(data, body),
        2 => one::<NavAction>(data, body),
        3 => one::<NavDestination>(data, body),
        4 => one::<NavStatus>(data, body),
        5 => one::<Verdict>(data, body),
        6 => one::<Decision>(data, body),
        7 => one::<Heartbeat>(data, body),
        8 => one::<LauncherEvent>(data, body),
        9 => one::<GraphDeltaBatch>(data, body),
        10 => one::<Odometry>(data, body),
        11 => one::<SnapshotRequest>(data, body),
        12 => one::<GraphSnapshot>(data, body),
        _ => one::<FieldFrame>(data, body),
    }
});
