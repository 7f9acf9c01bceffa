//! Golden bytes: every message type encodes a fixed example value to exactly the bytes
//! checked in under `tests/golden/`, and every fixed-layout payload keeps the field
//! offsets checked in there. A change of a message's serialised shape — its own fields or
//! those of the core structs it carries — or of a fixed layout therefore fails here
//! unless the schema version (`Message::VERSION`, the `.vN` of `FixedPayload::TYPE_NAME`)
//! is bumped: the golden file is named by the version, so a new version needs a new file,
//! and an old file is never rewritten.
//!
//! After a deliberate change with a version bump, write the missing files with
//! `CGFM_BLESS=1 cargo test -p cgfm-wire --test golden` and check them in; existing files
//! are never overwritten.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use cgfm_core::detection::{Detection, ImageCrop, ObservationView};
use cgfm_core::frontier::Frontier;
use cgfm_core::graph::{
    GoalId, GraphDelta, NodeId, SceneEdge, SceneGraph, SceneNode, SpatialRelation, VerdictRecord,
    VerificationOutcome, VerificationRecord, ViewFeedback,
};
use cgfm_core::grid::{CellIndex, CellRect};
use cgfm_core::scoring::{FrontierScore, ScoredFrontiers};
use cgfm_wire::control::{ControlMode, EStop, VelocityCommand};
use cgfm_wire::embed::{EmbedReply, EmbedRequest};
use cgfm_wire::field::FieldFrame;
use cgfm_wire::graph::{GraphDeltaBatch, GraphSnapshot, SnapshotRequest};
use cgfm_wire::launcher::LauncherEvent;
use cgfm_wire::map::{CellState, OccupancyGrid, OccupancyHeader, encode_cell};
use cgfm_wire::nav::{
    Action, NavAction, NavDestination, NavOrder, NavProgress, NavStatus, RoutePath,
};
use cgfm_wire::perception::DetectionBatch;
use cgfm_wire::reason::{Decision, Verdict};
use cgfm_wire::sensor::{Intrinsics, Odometry, RgbdFrame, RgbdHeader};
use cgfm_wire::sim::{DetectorSettings, SimTruth, TruthInstance};
use cgfm_wire::status::{ChannelActivity, Direction, Heartbeat, StageCounters};
use cgfm_wire::task::{
    Goal, GoalCommand, GoalQueryMessage, GoalReply, GoalSpec, GoalState, GoalStatus,
    StopMissRecord, SubtaskResult,
};
use cgfm_wire::{FixedPayload, Message, decode, encode};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

fn blessing() -> bool {
    std::env::var_os("CGFM_BLESS").is_some_and(|v| v == "1")
}

/// 32 bytes a line, lower-case hex.
fn to_hex(bytes: &[u8]) -> String {
    let mut text = String::new();
    for line in bytes.chunks(32) {
        for b in line {
            text.push_str(&format!("{b:02x}"));
        }
        text.push('\n');
    }
    text
}

fn from_hex(text: &str) -> Vec<u8> {
    let digits: Vec<u8> = text.bytes().filter(|c| !c.is_ascii_whitespace()).collect();
    assert!(digits.len().is_multiple_of(2), "odd number of hex digits");
    digits
        .chunks(2)
        .map(|pair| {
            let s = std::str::from_utf8(pair).expect("ascii");
            u8::from_str_radix(s, 16).expect("hex digit")
        })
        .collect()
}

/// Compares `actual` with the golden file `name`; writes it when missing and blessing.
fn check_golden(name: &str, actual: &str, what: &str) {
    let path = golden_dir().join(name);
    match std::fs::read_to_string(&path) {
        Ok(expected) => assert!(
            expected == actual,
            "{what} no longer matches {}: the layout changed. Bump the version (and bless \
             a new golden file, see this file's header) instead of changing the bytes of \
             a published version.\nexpected:\n{expected}\nactual:\n{actual}",
            path.display()
        ),
        Err(_) if blessing() => {
            std::fs::create_dir_all(golden_dir()).expect("golden dir");
            std::fs::write(&path, actual).expect("write golden file");
        }
        Err(_) => panic!(
            "{} is missing: a new type or version needs its golden file \
             (CGFM_BLESS=1 cargo test -p cgfm-wire --test golden)",
            path.display()
        ),
    }
}

/// The golden file name of message type `M`.
fn message_file<M: Message>(type_name: &str) -> String {
    format!("{:02}-{type_name}-v{}.hex", M::SCHEMA_ID, M::VERSION)
}

/// Encodes the example, compares it with its golden bytes, and checks that the golden
/// bytes decode back to the example (a reader of this version reads them).
fn check_message<M: Message + PartialEq + std::fmt::Debug>(type_name: &str, example: &M) -> u16 {
    let bytes = encode(example).expect("encodes");
    let file = message_file::<M>(type_name);
    check_golden(&file, &to_hex(&bytes), type_name);
    let golden = std::fs::read_to_string(golden_dir().join(&file)).expect("golden file");
    let decoded: M = decode(&from_hex(&golden)).expect("golden bytes decode");
    assert_eq!(
        &decoded, example,
        "{type_name}: golden bytes decode to the example"
    );
    M::SCHEMA_ID
}

// Example values: binary fractions only, so that the bytes do not depend on how a
// platform rounds decimal literals or trigonometry.

fn pose() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(1.5, -2.25, 1.25),
        UnitQuaternion::new_unchecked(Quaternion::new(0.5, -0.5, 0.5, -0.5)),
    )
}

fn detection() -> Detection {
    Detection {
        category: "mug".into(),
        attributes: vec!["red".into(), "ceramic".into()],
        score: 0.875,
        centroid_world: Point3::new(2.5, -1.0, 0.75),
        extent_world_m: Vector3::new(0.125, 0.125, 0.25),
        feature: vec![0.5, -0.25, 1.0],
        view: ObservationView {
            frame_seq: 7,
            t_world_camera: pose(),
            bbox_px: [10, 20, 30, 40],
            quality: 0.5,
            crop: Some(ImageCrop {
                width: 2,
                height: 1,
                rgb: vec![1, 2, 3, 4, 5, 6],
            }),
        },
    }
}

fn feedback() -> ViewFeedback {
    ViewFeedback {
        pose_m_rad: [1.0, 2.0, -0.5],
        outcome: VerificationOutcome::NoUncertain,
        note: "too far".into(),
    }
}

fn node(id: u64, category: &str) -> SceneNode {
    SceneNode {
        id: NodeId(id),
        category: category.into(),
        category_votes: [(category.to_owned(), 2.5), ("cup".to_owned(), 0.5)]
            .into_iter()
            .collect(),
        attributes: vec!["red".into()],
        position_m: Point3::new(2.5, -1.0, 0.75),
        extent_m: Vector3::new(0.125, 0.125, 0.25),
        feature: vec![0.5, -0.25],
        views: vec![detection().view],
        observation_count: 3,
        first_seen_seq: 4,
        last_seen_seq: 9,
        verification: [(
            GoalId(1),
            VerificationRecord {
                goal: GoalId(1),
                count: 1,
                outcome: VerificationOutcome::NoUncertain,
                feedback: vec![feedback()],
            },
        )]
        .into_iter()
        .collect(),
    }
}

fn edge() -> SceneEdge {
    SceneEdge {
        source: NodeId(0),
        target: NodeId(1),
        relation: SpatialRelation::On,
        distance_m: 0.5,
    }
}

fn detection_batch() -> DetectionBatch {
    DetectionBatch {
        frame_seq: 7,
        stamp_ns: 1_000_000_007,
        detections: vec![detection()],
    }
}

fn goals() -> [Goal; 4] {
    let goal = |spec| Goal {
        episode_id: "house-1/ep-0".into(),
        subtask_index: 2,
        spec,
    };
    [
        goal(GoalSpec::Category("mug".into())),
        goal(GoalSpec::Language("the red mug on the counter".into())),
        goal(GoalSpec::Image(ImageCrop {
            width: 1,
            height: 1,
            rgb: vec![9, 8, 7],
        })),
        goal(GoalSpec::ImageDetections {
            detections: vec![detection()],
            width_px: 160,
            height_px: 120,
        }),
    ]
}

fn nav_action() -> NavAction {
    NavAction {
        seq: 12,
        frame_seq: 11,
        action: Action::TurnLeft,
    }
}

fn nav_destinations() -> [NavDestination; 2] {
    let destination = |order| NavDestination {
        frame_seq: 11,
        stamp_ns: 2_000,
        attempt: 1,
        subtask_index: 2,
        order,
    };
    [
        destination(NavOrder::Act(Action::Stop)),
        destination(NavOrder::Follow {
            route_id: 5,
            x_m: 3.5,
            y_m: -0.25,
        }),
    ]
}

fn nav_statuses() -> [NavStatus; 3] {
    let status = |progress| NavStatus {
        frame_seq: 11,
        attempt: 1,
        route_id: 5,
        progress,
    };
    [
        status(NavProgress::Moved(Action::MoveForward)),
        status(NavProgress::Arrived),
        status(NavProgress::Unreachable("no path".into())),
    ]
}

fn verdict() -> Verdict {
    Verdict {
        frame_seq: 11,
        subtask_index: 2,
        records: vec![VerdictRecord {
            node: NodeId(3),
            goal: GoalId(2),
            feedback: feedback(),
        }],
    }
}

fn decision() -> Decision {
    Decision {
        cycle: 4,
        subtask_index: 2,
        destination_type: "object".into(),
        candidate_node_id: Some(3),
        candidate_category: Some("mug".into()),
        reasoning_excerpt: "the mug matches".into(),
    }
}

fn heartbeat() -> Heartbeat {
    Heartbeat {
        stage: "mapping".into(),
        pid: 4242,
        seq: 17,
        uptime_ms: 8_500,
        counters: StageCounters {
            ticks: 170,
            messages_in: 300,
            messages_out: 120,
            undelivered: 1,
            rejected_inputs: 2,
            requests_served: 3,
        },
        rate_hz: 20.0,
        last_latency_ms: Some(12.5),
        last_frame_age_ms: None,
        channels: vec![ChannelActivity {
            channel: "graph/delta".into(),
            direction: Direction::Out,
            lossless: true,
            messages: 120,
            rate_hz: 19.5,
        }],
        gauges: vec![("nodes".into(), 42.0)],
    }
}

fn launcher_events() -> [LauncherEvent; 2] {
    [
        LauncherEvent::PeerRestarted {
            stage: "planner".into(),
            pid: 77,
            restarts: 2,
        },
        LauncherEvent::Shutdown,
    ]
}

fn delta_batch() -> GraphDeltaBatch {
    GraphDeltaBatch {
        seq: 9,
        frame_seq: 11,
        stamp_ns: 3_000,
        subtask_index: 2,
        reset: false,
        deltas: vec![
            GraphDelta::UpsertNode(node(3, "mug")),
            GraphDelta::RemoveNode(NodeId(8)),
            GraphDelta::UpsertEdge(edge()),
            GraphDelta::VerificationUpdate {
                node: NodeId(3),
                record: VerificationRecord {
                    goal: GoalId(2),
                    count: 2,
                    outcome: VerificationOutcome::NoConfirmed,
                    feedback: vec![feedback()],
                },
            },
        ],
        assignments: vec![(NodeId(3), detection())],
        image_width_px: 160,
        image_height_px: 120,
        changed: CellRect {
            col0: 1,
            row0: 2,
            col1: 30,
            row1: 40,
        },
        grid_grew: true,
        node_count: 4,
    }
}

fn snapshot() -> GraphSnapshot {
    let mut graph = SceneGraph::new();
    for delta in [
        GraphDelta::UpsertNode(node(0, "counter")),
        GraphDelta::UpsertNode(node(1, "mug")),
        GraphDelta::UpsertEdge(edge()),
    ] {
        graph.apply(&delta).expect("delta applies");
    }
    GraphSnapshot {
        seq: 9,
        frame_seq: Some(11),
        episode_id: Some("house-1/ep-0".into()),
        graph,
    }
}

fn field_frame() -> FieldFrame {
    FieldFrame {
        frame_seq: 11,
        stamp_ns: 4_000,
        subtask_index: 2,
        delta_seq: 9,
        has_goal: true,
        origin_x_m: -3.5,
        origin_y_m: 2.0,
        resolution_m: 0.125,
        width: 3,
        height: 2,
        values: vec![0.0, 0.25, 0.5, 0.75, 1.0, 0.125],
        peak: Some((1, 1, 1.0)),
        frontiers: Some(ScoredFrontiers {
            frontiers: vec![Frontier {
                cells: vec![CellIndex::new(2, 0), CellIndex::new(2, 1)],
                size_m: 0.25,
                centroid_m: (-3.125, 2.125),
                waypoint: CellIndex::new(1, 1),
                waypoint_m: (-3.25, 2.25),
                travel_distance_m: 1.5,
            }],
            scores: vec![FrontierScore {
                index: 0,
                semantic_mean: 0.5,
                travel_distance_m: 1.5,
                score: 0.375,
            }],
        }),
    }
}

/// Checks every example of `M`; the examples are numbered when there are several
/// (one per enum variant worth pinning).
fn check_all<M: Message + PartialEq + std::fmt::Debug>(type_name: &str, examples: &[M]) -> u16 {
    match examples {
        [one] => check_message(type_name, one),
        many => {
            for (i, example) in many.iter().enumerate() {
                check_message(&format!("{type_name}.{i}"), example);
            }
            M::SCHEMA_ID
        }
    }
}

/// Every message type, checked; returns their schema ids.
fn check_every_message() -> Vec<u16> {
    vec![
        check_all("DetectionBatch", &[detection_batch()]),
        check_all("Goal", &goals()),
        check_all("NavAction", &[nav_action()]),
        check_all("NavDestination", &nav_destinations()),
        check_all("NavStatus", &nav_statuses()),
        check_all("Verdict", &[verdict()]),
        check_all("Decision", &[decision()]),
        check_all("Heartbeat", &[heartbeat()]),
        check_all("LauncherEvent", &launcher_events()),
        check_all("GraphDeltaBatch", &[delta_batch()]),
        check_all(
            "Odometry",
            &[Odometry {
                frame_seq: 11,
                subtask_index: 2,
                x_m: 1.5,
                y_m: -2.25,
                yaw_rad: 0.5,
            }],
        ),
        check_all("SnapshotRequest", &[SnapshotRequest { requester_pid: 77 }]),
        check_all("GraphSnapshot", &[snapshot()]),
        check_all("FieldFrame", &[field_frame()]),
        check_all(
            "GoalCommand",
            &[
                GoalCommand::Submit(GoalSpec::Language("the red mug".into())),
                GoalCommand::Cancel(Some(3)),
                GoalCommand::Cancel(None),
            ],
        ),
        check_all(
            "GoalReply",
            &[
                GoalReply::Accepted {
                    goal_id: 4,
                    ahead: 1,
                },
                GoalReply::Cancelled {
                    goal_ids: vec![2, 3],
                },
                GoalReply::Rejected {
                    reason: "the goal text is empty".into(),
                },
            ],
        ),
        check_all(
            "GoalStatus",
            &[GoalStatus {
                state: GoalState::Succeeded,
                goal_id: 4,
                subtask_index: 2,
                detail: "verified node 7".into(),
            }],
        ),
        check_all(
            "RoutePath",
            &[RoutePath {
                waypoints_m: vec![[0.5, -1.25], [2.0, 0.75]],
                route_id: 9,
                frame_seq: 31,
                turn: -1,
            }],
        ),
        check_all(
            "VelocityCommand",
            &[VelocityCommand {
                seq: 12,
                stamp_ns: 123_456_789,
                linear_m_s: 0.375,
                angular_rad_s: -0.25,
                mode: ControlMode::Tracking,
            }],
        ),
        check_all(
            "EStop",
            &[EStop {
                source: "operator".into(),
                engaged: true,
            }],
        ),
        check_all(
            "SubtaskResult",
            &[SubtaskResult {
                episode_id: "ep-1".to_owned(),
                subtask_index: 2,
                modality: "description".to_owned(),
                goal: "the blue mug".to_owned(),
                success: true,
                spl: 0.625,
                actions: 41,
                path_m: 8.0,
                shortest_m: 5.0,
                end_reason: "stopped".to_owned(),
                stop_miss: Some(StopMissRecord {
                    beside_goal: true,
                    viewpoint_m: 0.375,
                }),
            }],
        ),
        check_all(
            "SimTruth",
            &[SimTruth {
                frame_seq: 40,
                source_id: 0x1234_5678_9abc,
                episode_id: "ep-1".to_owned(),
                episode_first_seq: 30,
                scene_frame_seq: 11,
                detector: DetectorSettings {
                    miss_rate: 0.125,
                    false_positive_rate: 0.0625,
                    label_confusion_rate: 0.25,
                    min_mask_px: 40,
                    max_range_m: 6.0,
                    crops: true,
                    seed: 7,
                },
                categories: vec!["chair".to_owned(), "mug".to_owned()],
                instances: vec![TruthInstance {
                    category: "mug".to_owned(),
                    attributes: vec!["red".to_owned(), "ceramic".to_owned()],
                }],
                width: 4,
                height: 2,
                label_runs: vec![(0, 3), (1, 4), (u32::MAX, 1)],
            }],
        ),
        check_all(
            "GoalQueryMessage",
            &[
                GoalQueryMessage {
                    episode_id: "ep-1".to_owned(),
                    subtask_index: 2,
                    query: Some(cgfm_core::field::GoalQuery {
                        goal: GoalId(2),
                        feature: vec![0.5, -0.25, 0.125],
                        baseline: 0.375,
                        rooms: vec![vec![1.0, 0.0, 0.0], vec![0.0, 1.0, 0.0]],
                    }),
                },
                GoalQueryMessage {
                    episode_id: "ep-1".to_owned(),
                    subtask_index: 3,
                    query: None,
                },
            ],
        ),
        check_all(
            "EmbedRequest",
            &[EmbedRequest {
                requester_pid: 77,
                texts: vec!["red mug".to_owned(), "table".to_owned()],
            }],
        ),
        check_all(
            "EmbedReply",
            &[
                EmbedReply::Embeddings(vec![vec![0.5, -0.25], vec![0.0, 1.0]]),
                EmbedReply::Failed("tokenizing failed".to_owned()),
            ],
        ),
    ]
}

#[test]
fn every_message_type_encodes_to_its_golden_bytes() {
    let ids = check_every_message();
    let unique: BTreeSet<u16> = ids.iter().copied().collect();
    assert_eq!(unique.len(), ids.len(), "schema ids are unique: {ids:?}");
}

/// The `const SCHEMA_ID: u16 = N;` and `const TYPE_NAME: &'static str = "…";` found in
/// the crate's sources.
fn declared_in_sources(needle: &str) -> BTreeSet<String> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut found = BTreeSet::new();
    for entry in std::fs::read_dir(&src).expect("src dir") {
        let path = entry.expect("dir entry").path();
        if path.extension().is_none_or(|e| e != "rs") {
            continue;
        }
        let text = std::fs::read_to_string(&path).expect("source file");
        for line in text.lines() {
            if let Some(rest) = line.trim().strip_prefix(needle) {
                let value = rest.trim().trim_end_matches(';').trim().trim_matches('"');
                found.insert(value.to_owned());
            }
        }
    }
    found
}

#[test]
fn every_schema_id_in_the_sources_has_a_golden_example() {
    // A new message type declares its id in src/; this test makes it join the list in
    // `check_every_message` (and so get an example and golden bytes).
    let declared: BTreeSet<u16> = declared_in_sources("const SCHEMA_ID: u16 =")
        .iter()
        .map(|id| id.parse().expect("a literal schema id"))
        .collect();
    let checked: BTreeSet<u16> = check_every_message().into_iter().collect();
    assert_eq!(declared, checked, "schema ids declared vs. checked here");
}

/// Field name, offset and size of a fixed layout, one line each.
macro_rules! layout {
    ($type:ty { $($field:ident),* $(,)? }) => {{
        let mut lines = vec![format!("size {}", std::mem::size_of::<$type>())];
        $(
            lines.push(format!(
                "{} {} {}",
                stringify!($field),
                std::mem::offset_of!($type, $field),
                {
                    fn size_of_field<T, F>(_: fn(&T) -> &F) -> usize {
                        std::mem::size_of::<F>()
                    }
                    size_of_field(|v: &$type| &v.$field)
                },
            ));
        )*
        lines
    }};
}

fn fixed_layouts() -> Vec<(&'static str, Vec<String>)> {
    let mut rgbd = layout!(RgbdFrame {
        header,
        rgb,
        depth_m
    });
    rgbd.extend(layout!(RgbdHeader {
        seq,
        stamp_ns,
        t_world_camera_xyz_m,
        t_world_camera_quat_xyzw,
        intrinsics,
        width,
        height,
        pixel_checksum,
    }));
    rgbd.extend(layout!(Intrinsics { fx, fy, cx, cy }));
    let mut grid = layout!(OccupancyGrid { header, cells });
    grid.extend(layout!(OccupancyHeader {
        seq,
        stamp_ns,
        origin_x_m,
        origin_y_m,
        resolution_m,
        width,
        height,
    }));
    for (name, state, explored) in [
        ("unknown", CellState::Unknown, false),
        ("free", CellState::Free, false),
        ("obstacle", CellState::Obstacle, false),
        ("free-explored", CellState::Free, true),
    ] {
        grid.push(format!("cell {name} {:#04x}", encode_cell(state, explored)));
    }
    vec![
        (<RgbdFrame as FixedPayload>::TYPE_NAME, rgbd),
        (<OccupancyGrid as FixedPayload>::TYPE_NAME, grid),
    ]
}

#[test]
fn fixed_layouts_keep_their_offsets_and_cell_codes() {
    for (type_name, lines) in fixed_layouts() {
        let text = lines.join("\n") + "\n";
        check_golden(&format!("{type_name}.layout"), &text, type_name);
    }
}

#[test]
fn every_fixed_payload_in_the_sources_has_a_golden_layout() {
    let declared = declared_in_sources("const TYPE_NAME: &'static str =");
    let checked: BTreeSet<String> = fixed_layouts()
        .into_iter()
        .map(|(name, _)| name.to_owned())
        .collect();
    assert_eq!(
        declared, checked,
        "fixed payloads declared vs. checked here"
    );
}
