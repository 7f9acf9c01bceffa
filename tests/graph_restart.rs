//! The lock-step graph survives losing stages mid-episode (docs/process-graph.md): during
//! one episode
//! `ctl restart mapping`, then `ctl replace field -- <same binary>`, then kill -9 of
//! `reasoning`. Mapping reloads graph, grid and delta sequence from its checkpoint
//! (written every frame); field and reasoning rebuild their replicas from mapping's
//! snapshot; the simulator re-sends the waiting frame. The episode runs to the end with
//! valid results, and the graph's node count (mapping's checkpoint and its `graph_nodes`
//! gauge) never drops. After each step the stages holding a replica show that they
//! resynchronised (`resyncs` ≥ 1) and hold mapping's graph (`replica_nodes` equals
//! mapping's `graph_nodes`). The episode is long enough that all three steps happen.

use std::time::{Duration, Instant};

use cgfm_launch::control::StageStatus;
use cgfm_sim_stage::EpisodeResult;
use cgfm_stages::MappingCheckpoint;
use cgfm_system_tests::{
    Launcher, Scratch, binary, downstream_stages_toml, kill_9, stage_toml, unique_domain,
    wait_until,
};

const MAX_STEPS: u32 = 200;
const SUBTASKS: usize = 5;

/// Waits until each of `stages` has resynchronised its replica since its process started
/// (`resyncs` ≥ 1) and holds as many nodes as mapping's graph.
fn assert_resynced(launcher: &Launcher, stages: &[&str], when: &str) {
    let gauge = |s: &StageStatus, name: &str| s.metrics.gauge(name);
    launcher.wait_for(
        Duration::from_secs(30),
        &format!("{when}: {stages:?} resynced to mapping's graph"),
        |all| {
            let Some(mapping_nodes) = all
                .iter()
                .find(|s| s.name == "mapping" && s.state == "running")
                .and_then(|m| gauge(m, "graph_nodes"))
            else {
                return false;
            };
            stages.iter().all(|name| {
                all.iter().any(|s| {
                    s.name == *name
                        && s.state == "running"
                        && gauge(s, "resyncs").is_some_and(|r| r >= 1.0)
                        && gauge(s, "replica_nodes") == Some(mapping_nodes)
                })
            })
        },
    );
}

#[test]
fn episode_completes_through_restart_replace_and_kill() {
    let domain = unique_domain("graph-restart");
    let scratch = Scratch::new(&domain);
    let result_path = scratch.path("result.json");
    let checkpoint_path = scratch.path("mapping-checkpoint.bin");
    let mut max_nodes = 0usize;
    let mut check_nodes = |when: &str| {
        let nodes = MappingCheckpoint::read(&checkpoint_path)
            .expect("readable checkpoint")
            .map_or(0, |c| c.graph.node_count());
        eprintln!("{when}: mapping's checkpoint holds {nodes} nodes");
        // Mapping prunes and merges nodes as it goes, so the count may dip by a few
        // between two reads; a restart that lost the graph would start again from none.
        assert!(
            nodes * 5 >= max_nodes * 4,
            "{when}: node count dropped from {max_nodes} to {nodes}"
        );
        max_nodes = max_nodes.max(nodes);
    };
    let mut graph = stage_toml(
        "sim",
        &binary("cgfm-sim-stage"),
        &format!(
            r#""--seed", "1", "--min-subtasks", "{SUBTASKS}", "--max-subtasks", "{SUBTASKS}", "--max-steps", "{MAX_STEPS}", "--result", "{}""#,
            result_path.display()
        ),
        20,
        "on-failure",
    );
    graph.push_str(&stage_toml(
        "mapping",
        &binary("cgfm-mapping"),
        &format!(r#""--checkpoint", "{}""#, checkpoint_path.display()),
        20,
        "on-failure",
    ));
    graph.push_str(&downstream_stages_toml());
    let graph = scratch.write("graph.toml", &graph);
    let launcher = Launcher::start(&graph, &domain, &[]);
    let planner_out = |stages: &[StageStatus]| {
        stages
            .iter()
            .find(|s| s.name == "planner")
            .map_or(0, |s| s.metrics.counters.messages_out)
    };
    // Within one mapping process, nodes kept plus nodes it pruned or merged away never
    // fall; a restarted one starts from its checkpoint (checked above) and its own count.
    let mut gauge_max: Option<(u32, f64)> = None;
    let mut check_gauge = |stages: &[StageStatus], when: &str| {
        let Some(mapping) = stages
            .iter()
            .find(|s| s.name == "mapping" && s.state == "running")
        else {
            return;
        };
        let (Some(pid), Some(nodes), Some(removed)) = (
            mapping.pid,
            mapping.metrics.gauge("graph_nodes"),
            mapping.metrics.gauge("nodes_removed"),
        ) else {
            return;
        };
        let seen = nodes + removed;
        if let Some((last_pid, last)) = gauge_max
            && last_pid == pid
        {
            assert!(
                seen >= last,
                "{when}: graph_nodes + nodes_removed dropped from {last} to {seen}"
            );
        }
        gauge_max = Some((pid, seen));
    };
    let stages = launcher.wait_for(Duration::from_secs(60), "the graph acting", |s| {
        planner_out(s) >= 30
    });
    check_gauge(&stages, "before the restarts");
    check_nodes("before the restarts");

    // 1. ctl restart mapping.
    let old = launcher.stage("mapping").pid.expect("mapping pid");
    let acted = planner_out(&launcher.status());
    let t = Instant::now();
    let output = launcher.ctl(&["restart", "mapping"]);
    assert!(output.status.success(), "ctl restart mapping: {output:?}");
    let stages = launcher.wait_for(Duration::from_secs(30), "mapping back, graph acting", |s| {
        s.iter()
            .any(|m| m.name == "mapping" && m.state == "running" && m.pid != Some(old))
            && planner_out(s) > acted
    });
    eprintln!(
        "ctl restart mapping: acting again after {:.2} s",
        t.elapsed().as_secs_f64()
    );
    check_gauge(&stages, "after restarting mapping");
    check_nodes("after restarting mapping");
    // Told that mapping restarted, both replica holders fetched its snapshot.
    assert_resynced(
        &launcher,
        &["field", "reasoning"],
        "after restarting mapping",
    );

    // 2. ctl replace field -- <same binary>.
    let old = launcher.stage("field").pid.expect("field pid");
    let acted = planner_out(&launcher.status());
    let t = Instant::now();
    let field_bin = binary("cgfm-field");
    let output = launcher.ctl(&["replace", "field", "--", &field_bin.display().to_string()]);
    assert!(output.status.success(), "ctl replace field: {output:?}");
    let stages = launcher.wait_for(
        Duration::from_secs(30),
        "field replaced, graph acting",
        |s| {
            s.iter().any(|m| {
                m.name == "field" && m.state == "running" && m.pid.is_some_and(|p| p != old)
            }) && planner_out(s) > acted
        },
    );
    eprintln!(
        "ctl replace field: acting again after {:.2} s",
        t.elapsed().as_secs_f64()
    );
    check_gauge(&stages, "after replacing field");
    check_nodes("after replacing field");
    // The new field process joined late: its replica came from the snapshot.
    assert_resynced(&launcher, &["field"], "after replacing field");

    // 3. kill -9 reasoning. The episode must still be running: this step is not optional.
    assert!(
        !result_path.exists(),
        "the episode ended before the kill step; lengthen it (SUBTASKS)"
    );
    {
        let old = launcher.stage("reasoning").pid.expect("reasoning pid");
        let acted = planner_out(&launcher.status());
        let t = Instant::now();
        kill_9(old);
        launcher.wait_for(Duration::from_secs(30), "reasoning respawned", |s| {
            s.iter().any(|m| {
                m.name == "reasoning"
                    && m.state == "running"
                    && m.restarts >= 1
                    && m.pid.is_some_and(|p| p != old)
            })
        });
        let respawned_s = t.elapsed().as_secs_f64();
        let stages = launcher.wait_for(Duration::from_secs(30), "acting after the kill", |s| {
            planner_out(s) > acted || result_path.exists()
        });
        eprintln!(
            "kill -9 reasoning: respawned after {respawned_s:.2} s, acting again after {:.2} s",
            t.elapsed().as_secs_f64()
        );
        check_gauge(&stages, "after killing reasoning");
        check_nodes("after killing reasoning");
        assert_resynced(&launcher, &["reasoning"], "after killing reasoning");
    }

    let result: EpisodeResult =
        wait_until(Duration::from_secs(240), "the episode's result", || {
            std::fs::read_to_string(&result_path)
                .ok()
                .and_then(|text| serde_json::from_str(&text).ok())
        });
    assert_eq!(result.outcomes.len(), SUBTASKS, "every subtask was scored");
    for o in &result.outcomes {
        assert!(o.actions >= 1 && o.actions <= MAX_STEPS, "{o:?}");
        assert!((0.0..=1.0).contains(&o.spl), "{o:?}");
        assert!(o.path_m.is_finite() && o.path_m >= 0.0, "{o:?}");
        assert!(o.success || o.spl == 0.0, "{o:?}");
    }
    check_nodes("at the end");
    assert!(max_nodes > 0, "the graph has nodes");
    assert_eq!(
        launcher.stage("sim").restarts,
        0,
        "the simulator never restarted"
    );
    eprintln!(
        "episode completed; outcomes {:?}",
        result
            .outcomes
            .iter()
            .map(|o| (o.success, o.actions))
            .collect::<Vec<_>>()
    );
}
