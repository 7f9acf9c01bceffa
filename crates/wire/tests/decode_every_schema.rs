//! Every message type of the vocabulary, not only the perception batch: garbage behind a
//! header that names exactly that type (right schema id and version) reaches its bincode
//! body decoder and gives a typed error, never a panic; valid messages of the newer
//! types round-trip, and flipped bytes in them never panic.

use cgfm_wire::control::{EStop, VelocityCommand};
use cgfm_wire::embed::{EmbedReply, EmbedRequest};
use cgfm_wire::envelope::HEADER_BYTES;
use cgfm_wire::field::FieldFrame;
use cgfm_wire::graph::{GraphDeltaBatch, GraphSnapshot, SnapshotRequest};
use cgfm_wire::launcher::LauncherEvent;
use cgfm_wire::nav::RoutePath;
use cgfm_wire::nav::{Action, NavAction, NavDestination, NavProgress, NavStatus};
use cgfm_wire::perception::DetectionBatch;
use cgfm_wire::reason::{Decision, Verdict};
use cgfm_wire::sensor::Odometry;
use cgfm_wire::sim::SimTruth;
use cgfm_wire::status::Heartbeat;
use cgfm_wire::task::{Goal, GoalCommand, GoalQueryMessage, GoalReply, GoalStatus, SubtaskResult};
use cgfm_wire::{Message, decode, encode};
use proptest::prelude::*;

/// Applies `$f::<T>()` to every message type.
macro_rules! every_message {
    ($f:ident) => {
        [
            $f::<DetectionBatch>(),
            $f::<Goal>(),
            $f::<NavAction>(),
            $f::<NavDestination>(),
            $f::<NavStatus>(),
            $f::<Verdict>(),
            $f::<Decision>(),
            $f::<Heartbeat>(),
            $f::<LauncherEvent>(),
            $f::<GraphDeltaBatch>(),
            $f::<Odometry>(),
            $f::<SnapshotRequest>(),
            $f::<GraphSnapshot>(),
            $f::<FieldFrame>(),
            $f::<GoalCommand>(),
            $f::<GoalReply>(),
            $f::<GoalStatus>(),
            $f::<RoutePath>(),
            $f::<VelocityCommand>(),
            $f::<EStop>(),
            $f::<SubtaskResult>(),
            $f::<SimTruth>(),
            $f::<GoalQueryMessage>(),
            $f::<EmbedRequest>(),
            $f::<EmbedReply>(),
        ]
    };
}

/// (schema id, version, decoder) of one type.
type Entry = (u16, u16, fn(&[u8]) -> bool);

fn entry<M: Message>() -> Entry {
    (M::SCHEMA_ID, M::VERSION, |bytes| decode::<M>(bytes).is_ok())
}

fn framed(schema_id: u16, version: u16, body: &[u8]) -> Vec<u8> {
    let mut bytes = b"CGFM".to_vec();
    bytes.extend_from_slice(&schema_id.to_le_bytes());
    bytes.extend_from_slice(&version.to_le_bytes());
    bytes.extend_from_slice(&(body.len() as u32).to_le_bytes());
    bytes.extend_from_slice(body);
    bytes
}

#[test]
fn the_list_covers_every_schema_id() {
    // A new message type must be added to `every_message!` (and so to these properties).
    let mut ids: Vec<u16> = every_message!(entry).iter().map(|e| e.0).collect();
    ids.sort_unstable();
    let expected: Vec<u16> = (1..=ids.len() as u16).collect();
    assert_eq!(
        ids, expected,
        "schema ids are 1..=N without gaps or doubles"
    );
}

fn field_frame() -> impl Strategy<Value = FieldFrame> {
    (1u32..6, 1u32..6, any::<u64>(), any::<bool>()).prop_flat_map(|(w, h, seq, has_goal)| {
        prop::collection::vec(0f32..1.0, (w * h) as usize).prop_map(move |values| FieldFrame {
            frame_seq: seq,
            stamp_ns: seq.wrapping_mul(33_000_000),
            subtask_index: 1,
            delta_seq: seq / 2,
            has_goal,
            origin_x_m: -3.5,
            origin_y_m: 2.0,
            resolution_m: 0.1,
            width: w,
            height: h,
            peak: Some((0, 0, values[0])),
            values,
            frontiers: None,
        })
    })
}

fn nav_status() -> impl Strategy<Value = NavStatus> {
    (
        any::<u64>(),
        any::<u32>(),
        any::<u64>(),
        prop_oneof![
            Just(NavProgress::Moved(Action::MoveForward)),
            Just(NavProgress::Arrived),
            "[a-z ]{0,20}".prop_map(NavProgress::Unreachable),
        ],
    )
        .prop_map(|(frame_seq, attempt, route_id, progress)| NavStatus {
            frame_seq,
            attempt,
            route_id,
            progress,
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn garbage_behind_each_types_own_header_never_panics(
        which in any::<prop::sample::Index>(),
        body in prop::collection::vec(any::<u8>(), 0..512),
    ) {
        let entries = every_message!(entry);
        let (schema_id, version, decodes) = entries[which.index(entries.len())];
        let _ = decodes(&framed(schema_id, version, &body));
    }

    #[test]
    fn huge_varints_are_refused_without_allocating(
        which in any::<prop::sample::Index>(),
        value in prop_oneof![Just(u64::MAX), Just(u32::MAX as u64), (1u64 << 20)..(1u64 << 62)],
    ) {
        // A bincode varint u64 (0xFD, then 8 bytes) as the first field: a length prefix
        // for types that start with a string or a list (a decoder that trusted it would
        // try to allocate it), an out-of-range number for the others; the zeros after it
        // are too few for any type to finish on exactly.
        let mut body = vec![0xFD];
        body.extend_from_slice(&value.to_le_bytes());
        body.extend_from_slice(&[0; 3]);
        let entries = every_message!(entry);
        let (schema_id, version, decodes) = entries[which.index(entries.len())];
        prop_assert!(!decodes(&framed(schema_id, version, &body)));
    }

    #[test]
    fn field_frames_round_trip_and_survive_flips(frame in field_frame(), at in any::<prop::sample::Index>(), mask in 1u8..) {
        let mut bytes = encode(&frame).expect("encode");
        prop_assert_eq!(decode::<FieldFrame>(&bytes), Ok(frame));
        let i = HEADER_BYTES + at.index(bytes.len() - HEADER_BYTES);
        bytes[i] ^= mask;
        let _ = decode::<FieldFrame>(&bytes);
    }

    #[test]
    fn nav_status_round_trips_and_survives_flips(status in nav_status(), at in any::<prop::sample::Index>(), mask in 1u8..) {
        let mut bytes = encode(&status).expect("encode");
        prop_assert_eq!(decode::<NavStatus>(&bytes), Ok(status));
        let i = HEADER_BYTES + at.index(bytes.len() - HEADER_BYTES);
        bytes[i] ^= mask;
        let _ = decode::<NavStatus>(&bytes);
    }

    #[test]
    fn small_messages_round_trip(pid in any::<u32>(), frame_seq in any::<u64>(), x in -1e3f64..1e3, yaw in -3.2f64..3.2) {
        let request = SnapshotRequest { requester_pid: pid };
        prop_assert_eq!(decode::<SnapshotRequest>(&encode(&request).expect("encode")), Ok(request));
        let odometry = Odometry { frame_seq, subtask_index: 2, x_m: x, y_m: -x, yaw_rad: yaw };
        prop_assert_eq!(decode::<Odometry>(&encode(&odometry).expect("encode")), Ok(odometry));
    }
}
