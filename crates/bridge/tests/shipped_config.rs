//! `config/robot-ros2.toml`, the robot graph whose camera and base come in through this
//! bridge: its `[stage.bridge]` table is a valid bridge configuration that brings frames
//! and odometry in and sends the controller's velocity out, and every stage runs a
//! command cgfm ships (no driver of the integrator's).

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::path::Path;

use cgfm_bridge::config::{BridgeConfig, RosMessage};

fn graph() -> toml::Table {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/robot-ros2.toml");
    let text = std::fs::read_to_string(&path).expect("config/robot-ros2.toml");
    text.parse().expect("config/robot-ros2.toml is TOML")
}

#[test]
fn the_ros2_robot_graph_brings_the_camera_in_and_sends_velocities_out() {
    let graph = graph();
    let stages = graph["stage"].as_array().expect("[[stage]] entries");
    let bridge = stages
        .iter()
        .find(|s| s["name"].as_str() == Some("bridge"))
        .expect("a bridge stage");
    let table = bridge["bridge"].as_table().expect("[stage.bridge]");
    let config = BridgeConfig::parse(&toml::to_string(table).unwrap())
        .unwrap_or_else(|e| panic!("the bridge table is refused: {e}"));
    let inbound: Vec<RosMessage> = config.ros2_in.iter().map(|r| r.message).collect();
    for needed in [
        RosMessage::CameraImage,
        RosMessage::CameraInfo,
        RosMessage::Odometry,
    ] {
        assert!(inbound.contains(&needed), "no {needed:?} in: {inbound:?}");
    }
    assert_eq!(
        inbound
            .iter()
            .filter(|m| **m == RosMessage::CameraImage)
            .count(),
        2,
        "colour and depth"
    );
    assert!(
        config
            .ros2_out
            .iter()
            .any(|r| r.message == RosMessage::CmdVel && r.topic == "/cmd_vel"),
        "the controller's velocity goes to /cmd_vel"
    );
    assert!(config.ros2_camera_height_m.is_some_and(|h| h > 0.0));

    // Every stage is one of cgfm's own binaries, and the graph has the stages a robot
    // needs.
    let names: Vec<&str> = stages.iter().map(|s| s["name"].as_str().unwrap()).collect();
    for needed in [
        "bridge",
        "perception",
        "mapping",
        "field",
        "reasoning",
        "planner",
        "controller",
        "goals",
    ] {
        assert!(names.contains(&needed), "no {needed} stage: {names:?}");
    }
    for stage in stages {
        let command = stage["command"].as_str().unwrap();
        assert!(
            command.starts_with("cgfm-"),
            "stage {} runs `{command}`, not a cgfm binary",
            stage["name"]
        );
    }
}
