//! Lock-step process graph == in-process evaluation: `cgfm demo` (the simulator and the
//! agent as separate processes over iceoryx2, config/sim.toml) and the in-process runner
//! behind `cgfm eval` give identical per-subtask results for the same seed, on two
//! episodes (seeds 1 and 2, two subtasks each, 80-action budget, to keep CI fast), and
//! the demo's report.json equals `cgfm eval --episodes 1`'s JSON for the same seed. The
//! demo graph's perception process (the simulator's detector on `sim/truth`) may be
//! killed mid-episode without changing a bit: it continues its detector stream from its
//! checkpoint. One graph running episodes back to back (`CGFM_DEMO_EPISODES`, what
//! `cgfm soak` does) gives each episode the in-process run's results too: no stage
//! carries one episode's state into the next.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use cgfm_sim_stage::{EpisodeResult, demo_episode};
use cgfm_stages::MappingCheckpoint;
use cgfm_system_tests::{
    Launcher, Scratch, assert_same_outcomes, binary, downstream_stages_toml, in_process_outcomes,
    in_process_outcomes_at, kill_9, stage_toml, unique_domain, wait_until,
};

const SUBTASKS: usize = 2;
const MAX_STEPS: u32 = 80;

fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

/// Runs seed 1's episode (`KILL_SUBTASKS` subtasks) on the demo graph's stages, killing the
/// perception process with SIGKILL mid-episode when `kill` is set; returns the result and
/// mapping's last checkpoint (its scene graph and grid).
fn perception_run(kill: bool) -> (EpisodeResult, MappingCheckpoint) {
    let domain = unique_domain(if kill {
        "lockstep-kill"
    } else {
        "lockstep-whole"
    });
    let scratch = Scratch::new(&domain);
    let result_path = scratch.path("result.json");
    let mapping_checkpoint = scratch.path("mapping-checkpoint.bin");
    let mut graph = stage_toml(
        "sim",
        &binary("cgfm-sim-stage"),
        &format!(
            r#""--truth", "--seed", "1", "--min-subtasks", "{KILL_SUBTASKS}", "--max-subtasks", "{KILL_SUBTASKS}", "--max-steps", "{KILL_MAX_STEPS}", "--result", "{}""#,
            result_path.display()
        ),
        20,
        "on-failure",
    );
    graph.push_str(&stage_toml(
        "perception",
        &binary("cgfm-perception"),
        &format!(
            r#""--sim-truth", "--checkpoint", "{}""#,
            scratch.path("perception-checkpoint.bin").display()
        ),
        20,
        "on-failure",
    ));
    graph.push_str(&stage_toml(
        "mapping",
        &binary("cgfm-mapping"),
        &format!(r#""--checkpoint", "{}""#, mapping_checkpoint.display()),
        20,
        "on-failure",
    ));
    graph.push_str(&downstream_stages_toml());
    let graph = scratch.write("graph.toml", &graph);
    let launcher = Launcher::start(&graph, &domain, &[]);
    if kill {
        let stages = launcher.wait_for(Duration::from_secs(60), "the graph acting", |s| {
            s.iter()
                .find(|s| s.name == "planner")
                .is_some_and(|p| p.metrics.counters.messages_out >= 40)
        });
        assert!(
            !result_path.exists(),
            "the episode ended before the kill; lengthen it (KILL_SUBTASKS, KILL_MAX_STEPS)"
        );
        let perception = stages
            .iter()
            .find(|s| s.name == "perception")
            .and_then(|s| s.pid)
            .expect("perception runs");
        kill_9(perception);
    }
    let text = wait_until(Duration::from_secs(180), "the episode's result", || {
        std::fs::read_to_string(&result_path).ok()
    });
    if kill {
        assert!(
            launcher.stage("perception").restarts >= 1,
            "perception was restarted"
        );
    }
    // Reasoning explored on the field stage's frontiers (C_t, U_t), not its own.
    let reasoning = launcher.stage("reasoning");
    let received = reasoning.metrics.gauge("frontiers_received").unwrap_or(0.0);
    assert!(
        received > 0.0 && reasoning.metrics.gauge("frontiers_local") == Some(0.0),
        "reasoning's frontiers: {received} frames from the field stage, {:?} its own",
        reasoning.metrics.gauge("frontiers_local")
    );
    // One text model in the graph: reasoning embedded through mapping's `embed/text`
    // service and never loaded ONNX Runtime; mapping did.
    let mapping = launcher.stage("mapping");
    assert!(
        mapping.metrics.gauge("embed_texts").unwrap_or(0.0) > 0.0,
        "mapping served no embedding: {:?}",
        mapping.metrics.gauge("embed_requests")
    );
    let maps = |pid: Option<u32>| {
        std::fs::read_to_string(format!("/proc/{}/maps", pid.expect("a running stage")))
            .expect("the stage's memory maps")
    };
    for stage in [&reasoning, &launcher.stage("field")] {
        assert!(
            !maps(stage.pid).contains("libonnxruntime"),
            "{} loaded ONNX Runtime",
            stage.name
        );
    }
    assert!(
        maps(mapping.pid).contains("libonnxruntime"),
        "mapping holds the model (the check above can see the library)"
    );
    drop(launcher);
    let result: EpisodeResult = serde_json::from_str(&text).expect("result.json parses");
    let checkpoint = MappingCheckpoint::read(&mapping_checkpoint)
        .expect("readable mapping checkpoint")
        .expect("mapping checkpointed");
    (result, checkpoint)
}

const KILL_SUBTASKS: usize = 3;
const KILL_MAX_STEPS: u32 = 200;

#[test]
fn perception_killed_mid_episode_changes_no_result() {
    let (whole, whole_map) = perception_run(false);
    let (killed, killed_map) = perception_run(true);
    let in_process = in_process_outcomes(1, KILL_SUBTASKS, KILL_MAX_STEPS);
    assert_same_outcomes(&whole.outcomes, &in_process, "seed 1");
    assert_same_outcomes(&killed.outcomes, &in_process, "seed 1, perception killed");
    // Outcomes can survive a few different detections; the scene graph cannot (every
    // detection's score and box is in it): the restarted detector continued the stream.
    assert!(whole_map.graph.node_count() > 0, "the graph has nodes");
    assert!(
        killed_map.graph == whole_map.graph,
        "the scene graph after the kill differs from the one without it"
    );
    assert!(
        killed_map.grid == whole_map.grid,
        "the occupancy grid differs"
    );
}

#[test]
fn lock_step_graph_matches_in_process_run_for_two_episodes() {
    let scratch = Scratch::new(&unique_domain("lockstep"));
    // Seed 1 twice in the same run folder: the second run must not continue the first's
    // checkpoints (mapping's graph, perception's detector stream).
    for seed in [1u64, 2, 1] {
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
        assert_eq!(graph.episode_id, demo.episode.episode_id);
        assert_eq!(graph.outcomes.len(), SUBTASKS);
        assert_same_outcomes(
            &graph.outcomes,
            &in_process_outcomes(seed, SUBTASKS, MAX_STEPS),
            &format!("seed {seed}"),
        );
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

#[test]
fn episodes_back_to_back_in_one_graph_match_in_process_runs() {
    const EPISODES: usize = 2;
    let domain = unique_domain("lockstep-episodes");
    let scratch = Scratch::new(&domain);
    let graph = scratch.write(
        "sim.toml",
        &std::fs::read_to_string(workspace_root().join("config/sim.toml")).expect("sim.toml"),
    );
    let run = scratch.path("run");
    std::fs::create_dir_all(&run).expect("run folder");
    let (subtasks, max_steps, episodes) = (
        SUBTASKS.to_string(),
        MAX_STEPS.to_string(),
        EPISODES.to_string(),
    );
    let env: [(&str, &std::ffi::OsStr); 6] = [
        ("CGFM_DEMO_SEED", "1".as_ref()),
        ("CGFM_DEMO_EPISODES", episodes.as_ref()),
        ("CGFM_DEMO_MIN_SUBTASKS", subtasks.as_ref()),
        ("CGFM_DEMO_MAX_SUBTASKS", subtasks.as_ref()),
        ("CGFM_DEMO_MAX_STEPS", max_steps.as_ref()),
        ("CGFM_RUN_DIR", run.as_os_str()),
    ];
    let launcher = Launcher::start_with_env(&graph, &domain, &[], &env, Duration::from_secs(60));
    let lines = wait_until(
        Duration::from_secs(300),
        "both episodes in episodes.jsonl",
        || {
            let text = std::fs::read_to_string(run.join("episodes.jsonl")).ok()?;
            let lines: Vec<String> = text.lines().map(str::to_owned).collect();
            (lines.len() >= EPISODES).then_some(lines)
        },
    );
    drop(launcher);
    for (index, line) in lines.iter().enumerate() {
        let episode: EpisodeResult = serde_json::from_str(line).expect("an episode line");
        let demo = cgfm_sim_stage::demo_episode_at(1, index, (SUBTASKS, SUBTASKS), MAX_STEPS)
            .expect("episode");
        assert_eq!(episode.episode_id, demo.episode.episode_id);
        assert_same_outcomes(
            &episode.outcomes,
            &in_process_outcomes_at(1, index, SUBTASKS, MAX_STEPS),
            &format!("seed 1, episode {index} of one graph"),
        );
    }
}
