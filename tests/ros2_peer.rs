//! A third-party ROS 2 peer across the bridge: `tests/ros2/peer.py` (PyPI
//! `eclipse-zenoh`, and PyPI `rosbags` as an independent CDR implementation; both
//! installed into `.venv` by scripts/setup.sh) connects to a `cgfm-bridge` process on
//! 127.0.0.1 (multicast scouting off), decodes `cmd_vel` and `map` with rosbags, and
//! publishes a `std_msgs/msg/String` goal — plus truncated CDR and a wrong encapsulation
//! header, which the bridge refuses and counts while it keeps running.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use cgfm_bus::Bus;
use cgfm_system_tests::{Launcher, Scratch, binary, stage_toml, unique_domain};
use cgfm_wire::map::OccupancyGrid;
use cgfm_wire::nav::{ACTION, Action, NavAction};
use cgfm_wire::task::{Goal, GoalSpec};

fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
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
[[stage.bridge.ros2_out]]
channel = "nav/action"
topic = "/cmd_vel"
[[stage.bridge.ros2_out]]
channel = "map/occupancy"
topic = "/map"
[[stage.bridge.ros2_in]]
channel = "task/goal"
topic = "/goal"
"#
    ));
    let launcher = Launcher::start(&scratch.write("graph.toml", &graph), &domain, &[]);

    let bus = Bus::open(&domain, "ros2-peer-test").unwrap();
    let actions = bus.bytes_publisher(ACTION).unwrap();
    let grids = bus.frame_publisher::<OccupancyGrid>().unwrap();
    let goals = bus.subscriber::<Goal>().unwrap();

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
        goals
            .receive_all(|goal| received.push(goal.expect("a goal envelope")))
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
    assert!(bad_sent >= 2);
    let bridge = launcher.wait_for(Duration::from_secs(5), "refusals counted", |stages| {
        // Samples in flight when the peer closed its session may never arrive.
        stages[0].metrics.gauge("bridge_refused") >= Some(2.0)
    });
    let bridge = &bridge[0];
    assert_eq!(bridge.state, "running", "the bridge kept running");
    eprintln!(
        "bridge: refused {:?}, published {:?}, sent {:?}",
        bridge.metrics.gauge("bridge_refused"),
        bridge.metrics.gauge("bridge_published"),
        bridge.metrics.gauge("bridge_sent")
    );
}
