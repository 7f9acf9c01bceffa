//! `cgfm drill` on the demo graph (config/sim.toml): two kill -9s of non-simulator stages
//! during a short episode. Every killed stage comes back within 2 s (debug binaries; the
//! release target is 1 s, see `two_kills_during_an_episode`), the scene
//! graph's node count never drops, the episode completes and no iceoryx2 node or service
//! of the domain is left after shutdown. A missed target is also a non-zero exit of the
//! drill itself (`drill_exits_non_zero_on_a_missed_target`).

use std::path::PathBuf;
use std::process::Command;

use cgfm_system_tests::{Scratch, binary, unique_domain};

#[test]
fn two_kills_during_an_episode() {
    let scratch = Scratch::new(&unique_domain("drill"));
    let json = scratch.path("drill.json");
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/sim.toml");
    let output = Command::new(binary("cgfm"))
        .args(["drill", "--kills", "2", "--every-s", "1.5", "--seed", "7"])
        .args([
            "--min-subtasks",
            "3",
            "--max-subtasks",
            "3",
            "--max-steps",
            "200",
        ])
        .args(["--episode-timeout-s", "240"])
        // The release target is 1 s (the drill's default). These are debug stage
        // binaries on CI's two cores: a respawn that loads the embedding model measured
        // 0.9–1.7 s here, so the test holds them to 2 s and prints what it measured.
        .args(["--respawn-target-ms", "2000"])
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(scratch.path("run"))
        .arg("--json")
        .arg(&json)
        .env("CGFM_LOG", "warn")
        .output()
        .expect("run cgfm drill");
    let stdout = String::from_utf8_lossy(&output.stdout);
    eprintln!("{stdout}");
    assert!(
        output.status.success(),
        "cgfm drill failed: {}\n{}",
        String::from_utf8_lossy(&output.stderr),
        std::fs::read_to_string(scratch.path("run/launcher.log")).unwrap_or_default()
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&json).expect("drill.json")).expect("JSON");
    let kills = report["per_kill"].as_array().expect("per_kill");
    assert_eq!(
        report["kills"], 2,
        "both kills happened during the episode: {report}"
    );
    assert_eq!(kills.len(), 2);
    for kill in kills {
        assert_ne!(
            kill["stage"], "sim",
            "the simulator is not a default victim"
        );
        let respawn_ms = kill["respawn_ms"].as_f64().expect("the stage came back");
        // The target given to the drill; the drill exits non-zero past it too.
        assert!(respawn_ms <= 2000.0, "respawn took {respawn_ms} ms: {kill}");
        assert_ne!(kill["new_pid"], kill["killed_pid"]);
    }
    assert_eq!(report["node_count_dropped"], false, "{report}");
    assert_eq!(report["episode_completed"], true, "{report}");
    assert_eq!(report["stale_resources"], 0, "{report}");
    assert!(
        kills
            .iter()
            .any(|k| k["nodes_before"].as_u64().is_some_and(|n| n > 0)),
        "the graph had nodes when a stage was killed: {report}"
    );
}

#[test]
fn drill_exits_non_zero_on_a_missed_target() {
    // An episode that cannot complete in 1 s: the drill misses "episode completed" and
    // must say so in its exit code, not only in its table.
    let scratch = Scratch::new(&unique_domain("drill-missed"));
    let json = scratch.path("drill.json");
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/sim.toml");
    let output = Command::new(binary("cgfm"))
        .args(["drill", "--kills", "0", "--episode-timeout-s", "1"])
        .args(["--min-subtasks", "3", "--max-subtasks", "3"])
        .arg("--config")
        .arg(&config)
        .arg("--out")
        .arg(scratch.path("run"))
        .arg("--json")
        .arg(&json)
        .env("CGFM_LOG", "warn")
        .output()
        .expect("run cgfm drill");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success(), "{stderr}");
    assert!(stderr.contains("drill targets missed"), "{stderr}");
    assert!(stderr.contains("the episode did not complete"), "{stderr}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&json).expect("drill.json")).expect("JSON");
    assert_eq!(report["episode_completed"], false, "{report}");
}
