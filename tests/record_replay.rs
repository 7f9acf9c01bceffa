//! Recording and replay (docs/recording.md): `cgfm demo --record` writes an MCAP file
//! that an independent reader (PyPI `mcap` with Foxglove's protobuf schemas from PyPI
//! `foxglove-schemas-protobuf`, installed into `.venv` by scripts/setup.sh) reads back —
//! channels, schemas, counts, and a viewer grid equal to the recorded map; lock-step
//! replay of that file through the robot's stages reproduces the demo's report.json bit
//! for bit; a copy cut in the middle of a chunk is replayed up to the cut and fails.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use cgfm_system_tests::{Scratch, binary, unique_domain};
use cgfm_wire::Message;
use cgfm_wire::nav::NavAction;
use cgfm_wire::sensor::Odometry;
use cgfm_wire::task::{Goal, SubtaskResult};

const SUBTASKS: usize = 2;
const MAX_STEPS: u32 = 60;

fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

fn python() -> PathBuf {
    let python = workspace_root().join(".venv/bin/python");
    assert!(
        python.is_file(),
        "{} is missing: run scripts/setup.sh (it installs mcap and foxglove-schemas-protobuf)",
        python.display()
    );
    python
}

fn text(output: &Output) -> String {
    format!(
        "{}\n{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

/// Reads the recording with the PyPI `mcap` reader and prints what the test checks.
const CHECK_RECORDING: &str = r#"
import json, struct, sys
from mcap.reader import make_reader
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

channels, counts, last = {}, {}, {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    for schema, channel, message in reader.iter_messages():
        channels[channel.topic] = {
            "encoding": channel.message_encoding,
            "schema": schema.name if schema else None,
            "schema_encoding": schema.encoding if schema else None,
            "metadata": dict(channel.metadata),
        }
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        last[channel.topic] = message.data
    summary = reader.get_summary()
    metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    chunks = sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)

# The last map as the viewer channel has it ...
grid = Grid()
grid.ParseFromString(last["viewer/map"])
viewer_cells = [grid.data[i] for i in range(0, len(grid.data), grid.cell_stride)]
# ... and as the raw channel has it (packed: seq, stamp, origin x, y, resolution, w, h;
# then one byte per cell, state in bits 0-1).
raw = last["map/occupancy"]
seq, stamp, ox, oy, res, w, h = struct.unpack_from("<QQdddII", raw, 0)
raw_cells = [b & 3 for b in raw[48:]]
scene = SceneUpdate()
scene.ParseFromString(last["viewer/scene"])
middle = chunks[len(chunks) // 2]
print(json.dumps({
    "channels": channels,
    "counts": counts,
    "metadata": metadata,
    "grid": {"columns": grid.column_count, "cell": grid.cell_size.x,
             "x": grid.pose.position.x, "fields": [f.name for f in grid.fields],
             "equal": viewer_cells == raw_cells, "cells": len(raw_cells),
             "raw": [w, h, res, ox], "known": sum(1 for c in raw_cells if c != 0)},
    "chunks": len(chunks),
    "cut_at": middle[0] + middle[1] // 2,
}))
"#;

fn demo(out: &Path, record: &Path) -> Output {
    Command::new(binary("cgfm"))
        .args(["demo", "--seed", "1"])
        .args(["--min-subtasks", &SUBTASKS.to_string()])
        .args(["--max-subtasks", &SUBTASKS.to_string()])
        .args(["--max-steps", &MAX_STEPS.to_string()])
        .arg("--config")
        .arg(workspace_root().join("config/sim.toml"))
        .arg("--out")
        .arg(out)
        .arg("--record")
        .arg(record)
        .args(["--timeout-s", "300"])
        .env("CGFM_LOG", "warn")
        .output()
        .expect("run cgfm demo")
}

fn replay(file: &Path, out: &Path) -> Output {
    Command::new(binary("cgfm"))
        .arg("replay")
        .arg(file)
        .arg("--lockstep")
        .arg("--out")
        .arg(out)
        .arg("--config")
        .arg(workspace_root().join("config/replay.toml"))
        .env("CGFM_LOG", "warn")
        .output()
        .expect("run cgfm replay")
}

#[test]
fn a_recorded_demo_reads_back_replays_to_the_same_report_and_a_cut_copy_fails() {
    let python = python();
    let scratch = Scratch::new(&unique_domain("record"));
    let demo_dir = scratch.path("demo");
    let recording = scratch.path("run.mcap");
    let output = demo(&demo_dir, &recording);
    assert!(
        output.status.success(),
        "cgfm demo --record:\n{}",
        text(&output)
    );

    // An independent reader.
    let check = Command::new(&python)
        .arg("-c")
        .arg(CHECK_RECORDING)
        .arg(&recording)
        .output()
        .expect("run the Python MCAP reader");
    assert!(
        check.status.success(),
        "the Python reader:\n{}",
        text(&check)
    );
    let seen: serde_json::Value = serde_json::from_slice(&check.stdout).expect("the reader's JSON");
    let channels = &seen["channels"];
    for (topic, schema, id) in [
        ("task/goal", "cgfm.task.Goal", Goal::SCHEMA_ID),
        (
            "task/result",
            "cgfm.task.SubtaskResult",
            SubtaskResult::SCHEMA_ID,
        ),
        (
            "sensor/odometry",
            "cgfm.sensor.Odometry",
            Odometry::SCHEMA_ID,
        ),
        ("nav/action", "cgfm.nav.NavAction", NavAction::SCHEMA_ID),
    ] {
        let id = id.to_string();
        let c = &channels[topic];
        assert_eq!(c["encoding"], "cgfm", "{topic}: {c}");
        assert_eq!(c["schema"], schema, "{topic}: {c}");
        assert_eq!(c["schema_encoding"], "cgfm-envelope", "{topic}: {c}");
        assert_eq!(c["metadata"]["cgfm.schema_id"], id.as_str(), "{topic}: {c}");
    }
    assert_eq!(
        channels["sensor/rgbd"]["schema"],
        "cgfm.sensor.RgbdFrame.v1"
    );
    for (topic, schema) in [
        ("viewer/map", "foxglove.Grid"),
        ("viewer/field", "foxglove.Grid"),
        ("viewer/scene", "foxglove.SceneUpdate"),
        ("viewer/tf", "foxglove.FrameTransform"),
        ("viewer/log", "foxglove.Log"),
        ("viewer/camera/color", "foxglove.RawImage"),
    ] {
        let c = &channels[topic];
        assert_eq!(c["encoding"], "protobuf", "{topic}: {c}");
        assert_eq!(c["schema"], schema, "{topic}: {c}");
    }
    let counts = &seen["counts"];
    let result: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(demo_dir.join("result.json")).expect("result.json"),
    )
    .expect("result.json parses");
    let actions: u64 = result["outcomes"]
        .as_array()
        .expect("outcomes")
        .iter()
        .map(|o| o["actions"].as_u64().expect("actions"))
        .sum();
    assert_eq!(counts["task/result"], SUBTASKS as u64, "{counts}");
    // One frame per action (re-sends are recorded too: never fewer).
    let frames = counts["sensor/rgbd"].as_u64().expect("frames");
    assert!(frames >= actions, "{frames} frames for {actions} actions");
    assert!(counts["nav/action"].as_u64().expect("actions") >= actions);
    let grid = &seen["grid"];
    assert_eq!(grid["equal"], true, "viewer grid == recorded map: {grid}");
    assert!(grid["known"].as_u64().expect("known") > 100, "{grid}");
    assert_eq!(grid["columns"], grid["raw"][0], "{grid}");
    let dropped = &seen["metadata"]["cgfm.recorder"];
    assert!(dropped.is_object(), "recorder statistics: {seen}");

    // The recording's own viewer channels, drawn: the map the Python reader decoded,
    // scene-graph nodes and the robot's path.
    let picture = scratch.path("glance.png");
    let output = Command::new(binary("cgfm"))
        .arg("replay")
        .arg(&recording)
        .arg("--picture")
        .arg(&picture)
        .output()
        .expect("run cgfm replay --picture");
    let said = text(&output);
    assert!(output.status.success(), "cgfm replay --picture:\n{said}");
    let png = std::fs::read(&picture).expect("the picture");
    assert!(png.starts_with(b"\x89PNG"), "not a PNG");
    let number_before = |word: &str| -> u64 {
        let at = said
            .find(word)
            .unwrap_or_else(|| panic!("no `{word}` in {said}"));
        said[..at]
            .split_whitespace()
            .last()
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no number before `{word}` in {said}"))
    };
    assert!(
        said.contains(&format!("map {}×", grid["columns"])),
        "{said} vs {grid}"
    );
    assert!(number_before(" nodes") > 0, "{said}");
    assert!(number_before(" poses") > 1, "{said}");

    // Lock-step replay through the robot's stages: the same report, bit for bit.
    let replay_dir = scratch.path("replay");
    let output = replay(&recording, &replay_dir);
    assert!(output.status.success(), "cgfm replay:\n{}", text(&output));
    let expected = std::fs::read(demo_dir.join("report.json")).expect("demo report.json");
    let replayed = std::fs::read(replay_dir.join("report.json")).expect("replay report.json");
    assert!(
        expected == replayed,
        "replayed report differs:\n{}\nvs.\n{}",
        String::from_utf8_lossy(&expected),
        String::from_utf8_lossy(&replayed)
    );
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(replay_dir.join("replay.json")).expect("replay.json"),
    )
    .expect("replay.json parses");
    assert_eq!(summary["frames_published"], actions, "{summary}");
    assert_eq!(summary["actions_compared"], actions, "{summary}");

    // A copy cut in the middle of a chunk: replayed up to the cut, then an error.
    let cut_at = seen["cut_at"].as_u64().expect("cut offset") as usize;
    assert!(seen["chunks"].as_u64().expect("chunks") >= 3, "{seen}");
    let bytes = std::fs::read(&recording).expect("recording");
    let cut = scratch.path("cut.mcap");
    std::fs::write(&cut, &bytes[..cut_at]).expect("write the cut copy");
    let cut_dir = scratch.path("replay-cut");
    let output = replay(&cut, &cut_dir);
    let said = text(&output);
    assert!(!output.status.success(), "a cut file must fail:\n{said}");
    assert!(said.contains("ends inside a record"), "{said}");
    assert!(said.contains(&format!("{cut_at} bytes")), "{said}");
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(cut_dir.join("replay.json")).expect("replay.json of the cut"),
    )
    .expect("replay.json parses");
    let replayed = summary["frames_published"].as_u64().expect("frames");
    assert!(
        replayed > 0 && replayed < actions,
        "replayed {replayed} of {actions} frames"
    );
    assert_eq!(summary["mismatches"], serde_json::json!([]), "{summary}");
    assert!(
        !cut_dir.join("report.json").exists(),
        "no report from a cut file"
    );
}

#[test]
fn bad_arguments_name_what_is_wrong() {
    let scratch = Scratch::new(&unique_domain("record-args"));
    let output = Command::new(binary("cgfm"))
        .args(["record", "--channels", "sensor/rgbd,sensor/lidar", "--out"])
        .arg(scratch.path("x.mcap"))
        .output()
        .expect("run cgfm record");
    assert!(!output.status.success());
    assert!(text(&output).contains("sensor/lidar"), "{}", text(&output));

    let missing = scratch.path("missing.mcap");
    let output = Command::new(binary("cgfm"))
        .arg("replay")
        .arg(&missing)
        .output()
        .expect("run cgfm replay");
    assert!(!output.status.success());
    assert!(text(&output).contains("missing.mcap"), "{}", text(&output));

    let garbage = scratch.write("garbage.mcap", "not an mcap file at all");
    let output = Command::new(binary("cgfm"))
        .arg("replay")
        .arg(&garbage)
        .output()
        .expect("run cgfm replay");
    assert!(!output.status.success());
    assert!(
        text(&output).contains("garbage.mcap") && text(&output).contains("MCAP"),
        "{}",
        text(&output)
    );
}
