//! Two hosts on one machine: two iceoryx2 domains joined *only* by two `cgfm-bridge`
//! stages over Zenoh TCP on 127.0.0.1 (multicast scouting off). Host A runs the
//! simulator and mapping, host B field, reasoning and planner. The lock-step episode
//! gives exactly the per-subtask results of the in-process run behind `cgfm eval` for
//! the same seed (bit for bit on SPL and path lengths), as the one-domain graph does in
//! tests/lockstep.rs. Then reasoning on B is killed with SIGKILL mid-episode: it is
//! respawned, rebuilds its graph replica through the snapshot service carried as a
//! Zenoh query, and the episode still completes.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::ffi::OsStr;
use std::path::Path;
use std::time::{Duration, Instant};

use cgfm_launch::control::StageStatus;
use cgfm_sim_stage::{EpisodeResult, demo_episode};
use cgfm_system_tests::{
    Launcher, Scratch, assert_same_outcomes, binary, in_process_outcomes, kill_9, stage_toml,
    unique_domain,
};

const SUBTASKS: usize = 2;
const MAX_STEPS: u32 = 80;

/// A port nobody listens on right now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Channels from host A (sim, mapping) to host B (field, reasoning, planner) and back.
const A_TO_B: &[&str] = &[
    "task/goal",
    "sensor/odometry",
    "map/occupancy",
    "graph/delta",
];
const B_TO_A: &[&str] = &["nav/action", "reason/verdict"];

fn bridge_stage(robot: &str, endpoint: &str, out: &[&str], in_: &[&str], service: &str) -> String {
    let mut text = stage_toml("bridge", &binary("cgfm-bridge"), "", 500, "on-failure");
    text.push_str(&format!(
        "\n[stage.bridge]\nrobot = \"{robot}\"\n{endpoint}\n"
    ));
    for channel in out {
        text.push_str(&format!("[[stage.bridge.out]]\nchannel = \"{channel}\"\n"));
    }
    for channel in in_ {
        text.push_str(&format!("[[stage.bridge.in]]\nchannel = \"{channel}\"\n"));
    }
    // The graph snapshot, and the text embeddings: host B's reasoning embeds through
    // mapping's model on host A.
    for carried in ["graph/snapshot", "embed/text"] {
        text.push_str(&format!(
            "[[stage.bridge.{service}]]\nservice = \"{carried}\"\n"
        ));
    }
    text
}

fn host_b_graph(robot: &str, port: u16) -> String {
    let mut text = String::new();
    for (name, command) in [
        ("field", "cgfm-field"),
        ("reasoning", "cgfm-reasoning"),
        ("planner", "cgfm-planner"),
    ] {
        text.push_str(&stage_toml(name, &binary(command), "", 20, "on-failure"));
    }
    text.push_str(&bridge_stage(
        robot,
        &format!("listen = [\"tcp/127.0.0.1:{port}\"]"),
        B_TO_A,
        A_TO_B,
        "service_in",
    ));
    text
}

fn host_a_graph(robot: &str, port: u16) -> String {
    let mut text = String::new();
    for (name, command) in [("sim", "cgfm-sim-stage"), ("mapping", "cgfm-mapping")] {
        text.push_str(&stage_toml(name, &binary(command), "", 20, "on-failure"));
    }
    text.push_str(&bridge_stage(
        robot,
        &format!("connect = [\"tcp/127.0.0.1:{port}\"]"),
        A_TO_B,
        B_TO_A,
        "service_out",
    ));
    text
}

/// Host A is torn down first (fields drop in declaration order).
struct TwoHosts {
    a: Launcher,
    b: Launcher,
}

fn start_two_hosts(scratch: &Scratch, tag: &str, seed: u64, run_dir: &Path) -> TwoHosts {
    let port = free_port();
    let robot = format!("robot-{tag}");
    let a_graph = scratch.write(&format!("{tag}-a.toml"), &host_a_graph(&robot, port));
    let b_graph = scratch.write(&format!("{tag}-b.toml"), &host_b_graph(&robot, port));
    let seed = seed.to_string();
    let subtasks = SUBTASKS.to_string();
    let steps = MAX_STEPS.to_string();
    let b_dir = run_dir.join("host-b");
    std::fs::create_dir_all(&b_dir).unwrap();
    let env_for = |dir: &Path| -> Vec<(&'static str, std::ffi::OsString)> {
        vec![
            ("CGFM_DEMO_SEED", seed.clone().into()),
            ("CGFM_DEMO_MIN_SUBTASKS", subtasks.clone().into()),
            ("CGFM_DEMO_MAX_SUBTASKS", subtasks.clone().into()),
            ("CGFM_DEMO_MAX_STEPS", steps.clone().into()),
            ("CGFM_RUN_DIR", dir.as_os_str().to_owned()),
            ("CGFM_REASONER", "rule".into()),
        ]
    };
    let (b_vars, a_vars) = (env_for(&b_dir), env_for(run_dir));
    let b_env: Vec<(&str, &OsStr)> = b_vars.iter().map(|(k, v)| (*k, v.as_os_str())).collect();
    let a_env: Vec<(&str, &OsStr)> = a_vars.iter().map(|(k, v)| (*k, v.as_os_str())).collect();
    // B listens, so it goes first; A's bridge connects to it.
    let b = Launcher::start_with_env(
        &b_graph,
        &unique_domain(&format!("{tag}-b")),
        &[],
        &b_env,
        Duration::from_secs(90),
    );
    let a = Launcher::start_with_env(
        &a_graph,
        &unique_domain(&format!("{tag}-a")),
        &[],
        &a_env,
        Duration::from_secs(90),
    );
    TwoHosts { a, b }
}

fn gauge(stage: &StageStatus, name: &str) -> f64 {
    stage.metrics.gauge(name).unwrap_or(f64::NAN)
}

fn wait_for_result(hosts: &TwoHosts, result: &Path, timeout: Duration) -> EpisodeResult {
    let started = Instant::now();
    loop {
        if let Ok(text) = std::fs::read_to_string(result)
            && let Ok(parsed) = serde_json::from_str::<EpisodeResult>(&text)
        {
            return parsed;
        }
        assert!(
            started.elapsed() < timeout,
            "no result.json after {timeout:?}\n--- host A ---\n{}\n--- host B ---\n{}",
            hosts.a.log_text(),
            hosts.b.log_text()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn two_domains_joined_by_zenoh_bridges_match_the_in_process_run_bit_for_bit() {
    let scratch = Scratch::new(&unique_domain("two-hosts"));
    let seed = 1u64;
    let run_dir = scratch.path("run");
    std::fs::create_dir_all(&run_dir).unwrap();
    let hosts = start_two_hosts(&scratch, "eq", seed, &run_dir);
    let episode_started = Instant::now();
    let graph = wait_for_result(
        &hosts,
        &run_dir.join("result.json"),
        Duration::from_secs(300),
    );
    // For the record (debug build): nothing is asserted on time.
    eprintln!(
        "two hosts: result.json {:.1} s after host A's stages were running",
        episode_started.elapsed().as_secs_f64()
    );

    // Only the bridges joined the hosts, and nothing was lost or refused on the link.
    let bridge_a = hosts.a.stage("bridge");
    let bridge_b = hosts.b.stage("bridge");
    for (host, bridge) in [("A", &bridge_a), ("B", &bridge_b)] {
        assert!(
            gauge(bridge, "bridge_sent") > 0.0,
            "host {host}: {:?}",
            bridge.metrics.gauges
        );
        assert!(gauge(bridge, "bridge_published") > 0.0, "host {host}");
        assert_eq!(gauge(bridge, "bridge_refused"), 0.0, "host {host}");
        assert_eq!(gauge(bridge, "bridge_gaps"), 0.0, "host {host}");
    }
    eprintln!(
        "two hosts: A sent {} published {}; B sent {} published {}; B forwarded {} snapshot request(s)",
        gauge(&bridge_a, "bridge_sent"),
        gauge(&bridge_a, "bridge_published"),
        gauge(&bridge_b, "bridge_sent"),
        gauge(&bridge_b, "bridge_published"),
        gauge(&bridge_b, "bridge_requests_forwarded"),
    );
    drop(hosts);

    let demo = demo_episode(seed, (SUBTASKS, SUBTASKS), MAX_STEPS).expect("episode");
    assert_eq!(graph.episode_id, demo.episode.episode_id);
    assert_eq!(graph.outcomes.len(), SUBTASKS);
    assert_same_outcomes(
        &graph.outcomes,
        &in_process_outcomes(seed, SUBTASKS, MAX_STEPS),
        &format!("seed {seed}, two hosts"),
    );
}

#[test]
fn kill_9_of_the_remote_reasoning_stage_and_the_episode_still_completes() {
    let scratch = Scratch::new(&unique_domain("two-hosts-kill"));
    let run_dir = scratch.path("run");
    std::fs::create_dir_all(&run_dir).unwrap();
    let hosts = start_two_hosts(&scratch, "kill", 2, &run_dir);

    // Wait until the episode is under way on B (reasoning has acted), then SIGKILL it.
    let acting = hosts
        .b
        .wait_for(Duration::from_secs(120), "reasoning acting", |stages| {
            stages
                .iter()
                .any(|s| s.name == "planner" && s.metrics.counters.messages_out >= 5)
        });
    let reasoning = acting.iter().find(|s| s.name == "reasoning").unwrap();
    kill_9(reasoning.pid.expect("reasoning runs"));
    hosts
        .b
        .wait_for(Duration::from_secs(60), "reasoning respawned", |stages| {
            stages
                .iter()
                .any(|s| s.name == "reasoning" && s.restarts >= 1 && s.state == "running")
        });

    let graph = wait_for_result(
        &hosts,
        &run_dir.join("result.json"),
        Duration::from_secs(300),
    );
    assert_eq!(graph.outcomes.len(), SUBTASKS, "every subtask scored");
    let bridge_b = hosts.b.stage("bridge");
    let bridge_a = hosts.a.stage("bridge");
    assert!(
        gauge(&bridge_b, "bridge_requests_forwarded") >= 1.0,
        "the respawned replica's snapshot crossed the link: {:?}",
        bridge_b.metrics.gauges
    );
    assert!(gauge(&bridge_a, "bridge_queries_answered") >= 1.0);
    assert_eq!(gauge(&bridge_a, "bridge_refused"), 0.0);
    assert_eq!(gauge(&bridge_b, "bridge_refused"), 0.0);
}
