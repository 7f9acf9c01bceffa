//! `cgfm drill` on the demo graph (config/sim.toml): two kill -9s of non-simulator stages
//! during a short episode. Every killed stage comes back, the scene graph's node count
//! never drops, the episode completes and no iceoryx2 node or service of the domain is
//! left after shutdown.

use std::path::PathBuf;
use std::process::Command;

use cgfm_system_tests::{Scratch, binary, unique_domain};

#[test]
fn two_kills_during_an_episode() {
    let scratch = Scratch::new(&unique_domain("drill"));
    let json = scratch.path("drill.json");
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/sim.toml");
    let output = Command::new(binary("cgfm"))
        .args(["drill", "--kills", "2", "--every-s", "1", "--seed", "7"])
        .args([
            "--min-subtasks",
            "3",
            "--max-subtasks",
            "3",
            "--max-steps",
            "200",
        ])
        .args(["--episode-timeout-s", "240"])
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
        // The target is 1 s (reported by the drill); the bound here leaves room for a
        // loaded CI machine while still catching a respawn that waits out a timeout.
        assert!(respawn_ms < 5000.0, "respawn took {respawn_ms} ms: {kill}");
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
