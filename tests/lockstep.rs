//! Lock-step process graph == in-process evaluation: `cgfm demo` (the simulator and the
//! agent as separate processes over iceoryx2, config/sim.toml) and the in-process runner
//! behind `cgfm eval` give identical per-subtask results for the same seed, on two
//! episodes (seeds 1 and 2, two subtasks each, 80-action budget, to keep CI fast), and
//! the demo's report.json equals `cgfm eval --episodes 1`'s JSON for the same seed.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::path::PathBuf;
use std::process::Command;

use cgfm_agent::Policy;
use cgfm_eval::runner::run_episode;
use cgfm_sim_stage::{EpisodeResult, demo_episode};
use cgfm_system_tests::{Scratch, binary, test_embedder, unique_domain};

const SUBTASKS: usize = 2;
const MAX_STEPS: u32 = 80;

fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

#[test]
fn lock_step_graph_matches_in_process_run_for_two_episodes() {
    let scratch = Scratch::new(&unique_domain("lockstep"));
    let embedder = test_embedder();
    for seed in [1u64, 2] {
        let out = scratch.path(&format!("demo-{seed}"));
        let output = Command::new(binary("cgfm"))
            .args(["demo", "--seed", &seed.to_string()])
            .args(["--min-subtasks", &SUBTASKS.to_string()])
            .args(["--max-subtasks", &SUBTASKS.to_string()])
            .args(["--max-steps", &MAX_STEPS.to_string()])
            .arg("--config")
            .arg(workspace_root().join("config/sim.toml"))
            .arg("--out")
            .arg(&out)
            .args(["--timeout-s", "300"])
            .env("CGFM_LOG", "warn")
            .output()
            .expect("run cgfm demo");
        assert!(
            output.status.success(),
            "cgfm demo --seed {seed} failed:\n{}",
            String::from_utf8_lossy(&output.stderr)
        );
        let text = std::fs::read_to_string(out.join("result.json")).expect("result.json");
        let graph: EpisodeResult = serde_json::from_str(&text).expect("result.json parses");
        let report: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join("report.json")).expect("report.json"),
        )
        .expect("report.json parses");
        for key in [
            "policy", "episodes", "subtasks", "overall", "category", "language", "image",
        ] {
            assert!(report.get(key).is_some(), "report.json lacks `{key}`");
        }

        let demo = demo_episode(seed, (SUBTASKS, SUBTASKS), MAX_STEPS).expect("episode");
        let in_process = run_episode(
            &demo.scene,
            &demo.episode,
            Policy::Cgfm,
            &embedder,
            &demo.run,
            false,
        )
        .expect("in-process episode");
        assert_eq!(graph.episode_id, demo.episode.episode_id);
        assert_eq!(
            graph.outcomes.len(),
            in_process.len(),
            "seed {seed}: subtask count"
        );
        assert_eq!(graph.outcomes.len(), SUBTASKS);
        for (g, p) in graph.outcomes.iter().zip(&in_process) {
            let p = &p.outcome;
            let what = format!("seed {seed}, subtask {}", p.subtask_index);
            assert_eq!(g.subtask_index, p.subtask_index, "{what}");
            assert_eq!(g.modality, p.modality, "{what}: modality");
            assert_eq!(g.goal, p.goal, "{what}: goal");
            assert_eq!(g.success, p.success, "{what}: success");
            assert_eq!(g.actions, p.actions, "{what}: actions");
            // Bit-identical: the same code saw the same frames in the same order.
            assert_eq!(g.spl.to_bits(), p.spl.to_bits(), "{what}: SPL");
            assert_eq!(g.path_m.to_bits(), p.path_m.to_bits(), "{what}: path");
            assert_eq!(
                g.shortest_m.to_bits(),
                p.shortest_m.to_bits(),
                "{what}: shortest path"
            );
            assert!(g.actions > 0, "{what}: the agent acted");
        }
        assert!(
            out.join("pictures/subtask_00.png").is_file(),
            "seed {seed}: subtask picture"
        );

        // The report equals `cgfm eval`'s JSON for the same episode (docs/process-graph.md).
        let eval_json = scratch.path(&format!("eval-{seed}.json"));
        let output = Command::new(binary("cgfm"))
            .args(["eval", "--episodes", "1", "--seed", &seed.to_string()])
            .args(["--min-subtasks", &SUBTASKS.to_string()])
            .args(["--max-subtasks", &SUBTASKS.to_string()])
            .args(["--max-steps", &MAX_STEPS.to_string()])
            .args(["--threads", "1"])
            .arg("--json")
            .arg(&eval_json)
            .env("CGFM_LOG", "warn")
            .output()
            .expect("run cgfm eval");
        assert!(
            output.status.success(),
            "cgfm eval --seed {seed} failed:\n{}",
            String::from_utf8_lossy(&output.stderr)
        );
        let eval: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&eval_json).expect("eval JSON"))
                .expect("eval JSON parses");
        for key in [
            "policy", "episodes", "subtasks", "overall", "category", "language", "image",
        ] {
            assert_eq!(
                report[key], eval[key],
                "seed {seed}: report.json and cgfm eval disagree on `{key}`"
            );
        }
    }
}
