//! Decoding is total: arbitrary, truncated, corrupted or mislabelled bytes give a typed
//! error and never panic; valid messages round-trip exactly.

use cgfm_core::detection::{Detection, ImageCrop, ObservationView};
use cgfm_wire::envelope::{HEADER_BYTES, peek_header};
use cgfm_wire::graph::GraphDeltaBatch;
use cgfm_wire::launcher::LauncherEvent;
use cgfm_wire::nav::{Action, NavAction, NavDestination};
use cgfm_wire::perception::DetectionBatch;
use cgfm_wire::reason::{Decision, Verdict};
use cgfm_wire::status::Heartbeat;
use cgfm_wire::task::Goal;
use cgfm_wire::{DecodeError, Message, decode, encode};
use nalgebra::{Isometry3, Point3, Vector3};
use proptest::prelude::*;

fn detection_strategy() -> impl Strategy<Value = Detection> {
    (
        "[a-z ]{0,12}",
        prop::collection::vec("[a-z]{1,8}", 0..3),
        0f32..1.0,
        prop::array::uniform3(-50f64..50.0),
        prop::collection::vec(-1f32..1.0, 0..16),
        any::<u64>(),
        prop::option::of((1u32..4, 1u32..4)),
    )
        .prop_map(
            |(category, attributes, score, c, feature, frame_seq, crop)| Detection {
                category,
                attributes,
                score,
                centroid_world: Point3::new(c[0], c[1], c[2]),
                extent_world_m: Vector3::new(0.5, 0.4, 0.3),
                feature,
                view: ObservationView {
                    frame_seq,
                    t_world_camera: Isometry3::translation(c[0], c[1], 1.25),
                    bbox_px: [1, 2, 30, 40],
                    quality: score,
                    crop: crop.map(|(width, height)| ImageCrop {
                        width,
                        height,
                        rgb: vec![7; (3 * width * height) as usize],
                    }),
                },
            },
        )
}

fn batch_strategy() -> impl Strategy<Value = DetectionBatch> {
    (
        any::<u64>(),
        any::<u64>(),
        prop::collection::vec(detection_strategy(), 0..4),
    )
        .prop_map(|(frame_seq, stamp_ns, detections)| DetectionBatch {
            frame_seq,
            stamp_ns,
            detections,
        })
}

/// Decoding every message type from the same bytes: none may panic.
fn decode_all(bytes: &[u8]) {
    let _ = decode::<DetectionBatch>(bytes);
    let _ = decode::<Goal>(bytes);
    let _ = decode::<NavAction>(bytes);
    let _ = decode::<NavDestination>(bytes);
    let _ = decode::<Verdict>(bytes);
    let _ = decode::<Decision>(bytes);
    let _ = decode::<Heartbeat>(bytes);
    let _ = decode::<LauncherEvent>(bytes);
    let _ = decode::<GraphDeltaBatch>(bytes);
    let _ = decode::<cgfm_wire::task::SubtaskResult>(bytes);
}

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        decode_all(&bytes);
    }

    #[test]
    fn arbitrary_bodies_behind_a_valid_header_never_panic(
        schema_id in 0u16..12,
        body in prop::collection::vec(any::<u8>(), 0..512),
    ) {
        // Garbage that passes the header checks exercises the bincode body decoder,
        // including huge length prefixes (bounded by the decoder's limit).
        let mut bytes = b"CGFM".to_vec();
        bytes.extend_from_slice(&schema_id.to_le_bytes());
        bytes.extend_from_slice(&1u16.to_le_bytes());
        bytes.extend_from_slice(&(body.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&body);
        decode_all(&bytes);
    }

    #[test]
    fn batches_round_trip(batch in batch_strategy()) {
        let bytes = encode(&batch).expect("encode");
        prop_assert_eq!(decode::<DetectionBatch>(&bytes), Ok(batch));
    }

    #[test]
    fn every_truncation_is_a_typed_error(batch in batch_strategy(), cut in any::<prop::sample::Index>()) {
        let bytes = encode(&batch).expect("encode");
        let len = cut.index(bytes.len());
        let error = decode::<DetectionBatch>(&bytes[..len]).expect_err("truncated must fail");
        if len < HEADER_BYTES {
            prop_assert_eq!(error, DecodeError::TruncatedHeader { len });
        } else {
            let is_length_mismatch = matches!(error, DecodeError::LengthMismatch { .. });
            prop_assert!(is_length_mismatch, "{:?}", error);
        }
    }

    #[test]
    fn flipped_body_bytes_never_panic(batch in batch_strategy(), at in any::<prop::sample::Index>(), mask in 1u8..) {
        let mut bytes = encode(&batch).expect("encode");
        let i = HEADER_BYTES + at.index(bytes.len() - HEADER_BYTES);
        if i < bytes.len() {
            bytes[i] ^= mask;
        }
        decode_all(&bytes);
    }
}

#[test]
fn wrong_version_and_schema_are_named() {
    let action = NavAction {
        seq: 3,
        frame_seq: 9,
        action: Action::TurnLeft,
    };
    let mut bytes = encode(&action).expect("encode");
    assert_eq!(decode::<NavAction>(&bytes), Ok(action));
    assert_eq!(
        decode::<Verdict>(&bytes),
        Err(DecodeError::WrongSchema {
            expected: Verdict::SCHEMA_ID,
            found: NavAction::SCHEMA_ID
        })
    );
    bytes[6] = 99;
    assert_eq!(
        decode::<NavAction>(&bytes),
        Err(DecodeError::WrongVersion {
            schema_id: NavAction::SCHEMA_ID,
            expected: NavAction::VERSION,
            found: 99
        })
    );
    bytes[0] = b'X';
    assert!(matches!(
        peek_header(&bytes),
        Err(DecodeError::BadMagic { .. })
    ));
}

#[test]
fn trailing_bytes_are_refused() {
    let event = LauncherEvent::Shutdown;
    let mut bytes = encode(&event).expect("encode");
    bytes.push(0);
    let declared = (bytes.len() - HEADER_BYTES) as u32;
    bytes[8..12].copy_from_slice(&declared.to_le_bytes());
    assert_eq!(
        decode::<LauncherEvent>(&bytes),
        Err(DecodeError::TrailingBytes { unused: 1 })
    );
}

#[test]
fn schema_ids_are_unique() {
    let mut ids = [
        DetectionBatch::SCHEMA_ID,
        Goal::SCHEMA_ID,
        NavAction::SCHEMA_ID,
        NavDestination::SCHEMA_ID,
        cgfm_wire::nav::NavStatus::SCHEMA_ID,
        Verdict::SCHEMA_ID,
        Decision::SCHEMA_ID,
        Heartbeat::SCHEMA_ID,
        LauncherEvent::SCHEMA_ID,
        GraphDeltaBatch::SCHEMA_ID,
        cgfm_wire::task::SubtaskResult::SCHEMA_ID,
    ];
    let count = ids.len();
    ids.sort_unstable();
    let mut unique = ids.to_vec();
    unique.dedup();
    assert_eq!(unique.len(), count, "{ids:?}");
}
