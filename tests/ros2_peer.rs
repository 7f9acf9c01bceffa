//! A third-party ROS 2 peer across the bridge: `tests/ros2/peer.py` (PyPI
//! `eclipse-zenoh`, and PyPI `rosbags` as an independent CDR implementation; both
//! installed into `.venv` by scripts/setup.sh) connects to a `cgfm-bridge` process on
//! 127.0.0.1 (multicast scouting off), decodes `cmd_vel`, `map`, `plan` (Path), the
//! scene-graph MarkerArray and the status line with rosbags, and publishes a
//! `std_msgs/msg/String` goal and a camera (bgr8 + 16UC1 images of one stamp,
//! CameraInfo, Odometry) that the bridge turns into `sensor/rgbd` frames and
//! `sensor/odometry` — plus truncated CDR, a wrong encapsulation header, an image whose
//! size lies and NaN odometry, which the bridge refuses and counts while it keeps
//! running.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use std::collections::BTreeMap;

use cgfm_bus::Bus;
use cgfm_core::graph::{GraphDelta, NodeId, SceneNode};
use cgfm_core::grid::CellRect;
use cgfm_system_tests::{Launcher, Scratch, binary, stage_toml, unique_domain};
use cgfm_wire::graph::GraphDeltaBatch;
use cgfm_wire::map::OccupancyGrid;
use cgfm_wire::nav::{ACTION, Action, NavAction, NavProgress, NavStatus, RoutePath};
use cgfm_wire::sensor::{Odometry, RgbdFrame};
use cgfm_wire::task::{Goal, GoalSpec};
use nalgebra::{Point3, Vector3};

fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

/// One scene-graph node: a bed at (2, -1, 0.5), 1.5 × 2 × 0.6 m.
fn bed_batch() -> GraphDeltaBatch {
    let bed = SceneNode {
        id: NodeId(7),
        category: "bed".into(),
        category_votes: BTreeMap::new(),
        attributes: Vec::new(),
        position_m: Point3::new(2.0, -1.0, 0.5),
        extent_m: Vector3::new(1.5, 2.0, 0.6),
        feature: Vec::new(),
        views: Vec::new(),
        observation_count: 1,
        first_seen_seq: 1,
        last_seen_seq: 1,
        verification: BTreeMap::new(),
    };
    GraphDeltaBatch {
        seq: 1,
        frame_seq: 1,
        stamp_ns: 0,
        subtask_index: 0,
        reset: false,
        deltas: vec![GraphDelta::UpsertNode(bed)],
        assignments: Vec::new(),
        image_width_px: 0,
        image_height_px: 0,
        changed: CellRect::default(),
        grid_grew: false,
        node_count: 1,
    }
}

/// What the test keeps of a `sensor/rgbd` frame the bridge made from the ROS 2 camera.
struct SeenFrame {
    seq: u64,
    size: (u32, u32),
    rgb: Vec<u8>,
    depth_m: Vec<f32>,
    intrinsics: [f64; 4],
    xyz_m: [f64; 3],
    valid: bool,
}

fn seen(frame: &RgbdFrame) -> SeenFrame {
    let h = frame.header;
    SeenFrame {
        seq: h.seq,
        size: (h.width, h.height),
        rgb: frame.rgb_used().to_vec(),
        depth_m: frame.depth_used_m().to_vec(),
        intrinsics: [
            h.intrinsics.fx,
            h.intrinsics.fy,
            h.intrinsics.cx,
            h.intrinsics.cy,
        ],
        xyz_m: h.t_world_camera_xyz_m,
        valid: frame.validate().is_ok(),
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn a_python_zenoh_peer_exchanges_ros2_messages_decoded_by_rosbags() {
    let python = workspace_root().join(".venv/bin/python");
    assert!(
        python.is_file(),
        "{} is missing: run scripts/setup.sh (it installs eclipse-zenoh and rosbags)",
        python.display()
    );
    let domain = unique_domain("ros2-peer");
    let scratch = Scratch::new(&domain);
    let port = free_port();
    let mut graph = stage_toml("bridge", &binary("cgfm-bridge"), "", 500, "never");
    graph.push_str(&format!(
        r#"
[stage.bridge]
robot = "r"
listen = ["tcp/127.0.0.1:{port}"]
ros2_camera_height_m = 0.88
ros2_pair_tolerance_s = 0.01
[[stage.bridge.ros2_out]]
channel = "nav/action"
topic = "/cmd_vel"
[[stage.bridge.ros2_out]]
channel = "map/occupancy"
topic = "/map"
[[stage.bridge.ros2_out]]
channel = "nav/path"
topic = "/plan"
[[stage.bridge.ros2_out]]
channel = "graph/delta"
topic = "/cgfm/scene_markers"
[[stage.bridge.ros2_out]]
channel = "nav/status"
topic = "/cgfm/status"
[[stage.bridge.ros2_in]]
channel = "task/goal"
topic = "/goal"
[[stage.bridge.ros2_in]]
channel = "sensor/rgbd"
topic = "/camera/color/image_raw"
[[stage.bridge.ros2_in]]
channel = "sensor/rgbd"
topic = "/camera/depth/image_raw"
type = "sensor_msgs/msg/Image"
[[stage.bridge.ros2_in]]
channel = "sensor/rgbd"
topic = "/camera/color/camera_info"
type = "sensor_msgs/msg/CameraInfo"
[[stage.bridge.ros2_in]]
channel = "sensor/odometry"
topic = "/odom"
"#
    ));
    let launcher = Launcher::start(&scratch.write("graph.toml", &graph), &domain, &[]);

    let bus = Bus::open(&domain, "ros2-peer-test").unwrap();
    let actions = bus.bytes_publisher(ACTION).unwrap();
    let grids = bus.frame_publisher::<OccupancyGrid>().unwrap();
    let goals = bus.subscriber::<Goal>().unwrap();
    let paths = bus.publisher::<RoutePath>().unwrap();
    let deltas = bus.publisher::<GraphDeltaBatch>().unwrap();
    let statuses = bus.publisher::<NavStatus>().unwrap();
    let frames = bus.frame_subscriber::<RgbdFrame>().unwrap();
    let odometry = bus.subscriber::<Odometry>().unwrap();
    let mut seen_frames: Vec<SeenFrame> = Vec::new();
    let mut seen_odometry: Vec<Odometry> = Vec::new();

    let goal_text = "the blue mug next to the sink";
    let mut peer = Command::new(&python)
        .arg(workspace_root().join("tests/ros2/peer.py"))
        .arg(format!("tcp/127.0.0.1:{port}"))
        .arg(goal_text)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start the Python peer");

    // Publish an action and a small grid until the peer has both and exits.
    let cells = [0u8, 1, 2, 0x81, 0x82, 1];
    let mut received: Vec<Goal> = Vec::new();
    let started = Instant::now();
    let mut seq = 0;
    while peer.try_wait().unwrap().is_none() {
        assert!(
            started.elapsed() < Duration::from_secs(90),
            "the peer did not finish"
        );
        seq += 1;
        let action = NavAction {
            seq,
            frame_seq: seq,
            action: Action::TurnLeft,
        };
        actions
            .publish(&cgfm_wire::encode(&action).unwrap())
            .unwrap();
        grids
            .publish_with(|grid| {
                grid.header.seq = seq;
                grid.header.origin_x_m = -1.5;
                grid.header.origin_y_m = 2.0;
                grid.header.resolution_m = 0.05;
                grid.header.width = 3;
                grid.header.height = 2;
                grid.cells[..6].copy_from_slice(&cells);
            })
            .unwrap();
        paths
            .publish(&RoutePath {
                waypoints_m: vec![[0.0, 0.0], [0.5, 0.25], [1.0, 0.75]],
                route_id: 3,
                frame_seq: seq,
                turn: 0,
            })
            .unwrap();
        deltas.publish(&bed_batch()).unwrap();
        statuses
            .publish(&NavStatus {
                frame_seq: seq,
                attempt: 1,
                route_id: 3,
                progress: NavProgress::Moved(Action::TurnLeft),
            })
            .unwrap();
        goals
            .receive_all(|goal| received.push(goal.expect("a goal envelope")))
            .unwrap();
        if let Some(frame) = frames.latest().unwrap() {
            seen_frames.push(seen(&frame));
        }
        odometry
            .receive_all(|o| seen_odometry.push(o.expect("an odometry envelope")))
            .unwrap();
        std::thread::sleep(Duration::from_millis(100));
    }
    let output = peer.wait_with_output().unwrap();
    assert!(
        output.status.success(),
        "peer failed:\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).expect("peer JSON");
    eprintln!("peer decoded: {report}");

    // cmd_vel: a TurnLeft over the default 1 s action period, decoded by rosbags.
    let twist = &report["cmd_vel"];
    assert_eq!(twist["bytes"], 52);
    let angular_z = twist["angular"][2].as_f64().unwrap();
    assert_eq!(angular_z.to_bits(), (std::f64::consts::PI / 6.0).to_bits());
    assert_eq!(twist["linear"][0].as_f64(), Some(0.0));

    // map: unknown −1, free 0, obstacle 100, row-major from the origin cell.
    let map = &report["map"];
    assert_eq!(map["frame_id"], "map");
    assert_eq!(map["width"], 3);
    assert_eq!(map["height"], 2);
    assert_eq!(map["resolution"].as_f64().unwrap() as f32, 0.05f32);
    assert_eq!(map["origin"], serde_json::json!([-1.5, 2.0]));
    assert_eq!(map["data"], serde_json::json!([-1, 0, 100, 0, 100, 0]));

    // plan: the route's waypoints in the map frame, decoded by rosbags.
    let plan = &report["plan"];
    assert_eq!(plan["frame_id"], "map");
    assert_eq!(
        plan["poses"],
        serde_json::json!([[0.0, 0.0], [0.5, 0.25], [1.0, 0.75]])
    );
    // The scene graph: DELETEALL, then a cube and a text label for the bed.
    let markers = report["scene_markers"].as_array().unwrap();
    assert_eq!(markers.len(), 3, "{markers:?}");
    assert_eq!(markers[0]["action"], 3);
    assert_eq!(markers[1]["ns"], "cgfm/nodes");
    assert_eq!(markers[1]["type"], 1);
    assert_eq!(markers[1]["id"], 7);
    assert_eq!(markers[1]["frame_id"], "map");
    assert_eq!(markers[1]["position"], serde_json::json!([2.0, -1.0, 0.5]));
    assert_eq!(markers[1]["scale"], serde_json::json!([1.5, 2.0, 0.6]));
    assert_eq!(markers[2]["type"], 9);
    assert_eq!(markers[2]["text"], "bed #7");
    let status = report["status"].as_str().unwrap();
    assert!(
        status.starts_with("route 3 attempt 1 frame ") && status.ends_with(": moved TurnLeft"),
        "{status}"
    );

    // The camera: colour and depth of one stamp became one frame with the CameraInfo's
    // intrinsics and the odometry's pose at the configured camera height, published
    // after the odometry of the same frame_seq.
    for _ in 0..20 {
        if let Some(frame) = frames.latest().unwrap() {
            seen_frames.push(seen(&frame));
        }
        odometry
            .receive_all(|o| seen_odometry.push(o.expect("an odometry envelope")))
            .unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let frames_sent = report["frames_sent"].as_u64().unwrap();
    assert!(
        !seen_frames.is_empty(),
        "no frame from {frames_sent} colour-depth pairs"
    );
    let frame = seen_frames.last().unwrap();
    assert!(frame.valid, "the frame's checksum and pose check out");
    assert_eq!(frame.size, (4, 3));
    let bgr_to_rgb: Vec<u8> = (0..12u8).flat_map(|i| [200 + i, 100 + i, i]).collect();
    assert_eq!(frame.rgb, bgr_to_rgb);
    let depth_m: Vec<f32> = (0..12u16).map(|i| f32::from(1000 + i) / 1000.0).collect();
    assert_eq!(frame.depth_m, depth_m);
    assert_eq!(frame.intrinsics, [200.0, 210.0, 1.5, 1.0]);
    assert_eq!(frame.xyz_m, [1.0, 2.0, 0.88]);
    let paired = seen_odometry
        .iter()
        .find(|o| o.frame_seq == frame.seq)
        .expect("the frame's odometry");
    assert_eq!((paired.x_m, paired.y_m), (1.0, 2.0));
    assert!((paired.yaw_rad - 0.5).abs() < 1e-12);

    // rosbags' String is the CDR layout the bridge reads (and
    // `cgfm_bridge::ros2::encode_string` writes): encapsulation, u32 length with the
    // NUL, the text, the NUL.
    let rosbags_goal: Vec<u8> = serde_json::from_value(report["goal_cdr"].clone()).unwrap();
    let mut expected = vec![0u8, 1, 0, 0];
    expected.extend_from_slice(&(goal_text.len() as u32 + 1).to_le_bytes());
    expected.extend_from_slice(goal_text.as_bytes());
    expected.push(0);
    assert_eq!(rosbags_goal, expected);

    // The goal arrived as a language goal; the bad bytes did not.
    let deadline = Instant::now() + Duration::from_secs(5);
    while received.is_empty() && Instant::now() < deadline {
        goals
            .receive_all(|goal| received.push(goal.expect("a goal envelope")))
            .unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(!received.is_empty(), "no goal reached the bus");
    for goal in &received {
        assert_eq!(goal.spec, GoalSpec::Language(goal_text.to_owned()));
    }
    let bad_sent = report["bad_sent"].as_u64().unwrap();
    assert!(bad_sent >= 4);
    let bridge = launcher.wait_for(Duration::from_secs(5), "refusals counted", |stages| {
        // Samples in flight when the peer closed its session may never arrive.
        stages[0].metrics.gauge("bridge_refused") >= Some(4.0)
    });
    let bridge = &bridge[0];
    assert_eq!(bridge.state, "running", "the bridge kept running");
    eprintln!(
        "bridge: refused {:?}, published {:?}, sent {:?}, unpaired {:?}; {} frames seen of \
         {frames_sent} pairs sent",
        bridge.metrics.gauge("bridge_refused"),
        bridge.metrics.gauge("bridge_published"),
        bridge.metrics.gauge("bridge_sent"),
        bridge.metrics.gauge("bridge_unpaired"),
        seen_frames.len()
    );
}
