//! Free-running mode (docs/process-graph.md): the simulator renders a frame every tick (its
//! rate_hz is the camera rate) and applies the newest action; mapping, field, reasoning and
//! planner work on the newest data without waiting for one another. A short episode runs to
//! the end with every subtask scored, every stage reports end-to-end latencies, and no
//! stage restarted.

use std::time::Duration;

use cgfm_sim_stage::EpisodeResult;
use cgfm_system_tests::{Launcher, Scratch, free_running_graph, unique_domain, wait_until};

const MAX_STEPS: u32 = 40;

#[test]
fn free_running_graph_completes_an_episode_and_reports_latencies() {
    let domain = unique_domain("free-running");
    let scratch = Scratch::new(&domain);
    let result_path = scratch.path("result.json");
    let graph = free_running_graph(&scratch, &result_path, 2, MAX_STEPS);
    let graph = scratch.write("graph.toml", &graph);
    let launcher = Launcher::start(&graph, &domain, &[]);
    let stages = launcher.wait_for(Duration::from_secs(60), "every stage's outputs", |stages| {
        ["mapping", "field", "reasoning", "planner"]
            .iter()
            .all(|name| {
                stages.iter().any(|s| {
                    s.name == *name && s.metrics.gauge("e2e_samples").is_some_and(|n| n >= 5.0)
                })
            })
    });
    for name in ["mapping", "field", "reasoning", "planner"] {
        let s = stages.iter().find(|s| s.name == name).expect("stage");
        let p50 = s.metrics.gauge("e2e_p50_ms").unwrap_or(f64::NAN);
        eprintln!(
            "{name}: e2e p50 {p50:.1} ms, {:?} outputs",
            s.metrics.gauge("e2e_samples")
        );
        // An output cannot come before its frame was stamped, the quantiles are ordered,
        // and nothing waits for a minute in a graph that runs at the camera's rate.
        let q = |g: &str| s.metrics.gauge(g).unwrap_or(f64::NAN);
        let (p90, p99, max) = (q("e2e_p90_ms"), q("e2e_p99_ms"), q("e2e_max_ms"));
        assert!(
            p50 > 0.0 && p50 <= p90 && p90 <= p99 && p99 <= max && max < 60_000.0,
            "{name}: e2e p50 {p50} p90 {p90} p99 {p99} max {max} ms"
        );
        // Building the stage is reported; the stages with a text embedder (mapping,
        // reasoning; the field gets its query from reasoning) load a model.
        let startup = q("startup_ms");
        assert!(
            startup.is_finite() && (0.0..60_000.0).contains(&startup),
            "{name}: startup {startup} ms"
        );
        if name == "mapping" || name == "reasoning" {
            assert!(
                startup > 1.0,
                "{name} loads the embedder: startup {startup} ms"
            );
        }
    }
    let result: EpisodeResult =
        wait_until(Duration::from_secs(120), "the episode's result", || {
            std::fs::read_to_string(&result_path)
                .ok()
                .and_then(|text| serde_json::from_str(&text).ok())
        });
    assert_eq!(result.outcomes.len(), 2, "every subtask was scored");
    for o in &result.outcomes {
        assert!(o.actions >= 1 && o.actions <= MAX_STEPS, "{o:?}");
        assert!((0.0..=1.0).contains(&o.spl), "{o:?}");
    }
    for s in launcher.status() {
        assert_eq!(s.restarts, 0, "{} restarted", s.name);
    }
}
