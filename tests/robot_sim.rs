//! The robot graph's own stages as processes: operator goals through `cgfm goal` and the
//! `goals` stage (queue, lifecycle, cancel, bad goals, no graph), and the controller's
//! safety stops over the bus (e-stop within one control period, stale odometry → zero).
//! This test process plays the base driver and the planner: it publishes odometry and a
//! route and reads `control/cmd_vel`. And the whole robot graph of config/sim-robot.toml
//! on the robot-like simulator: an operator goal reached with continuous motion; and
//! `cgfm robot-eval` on config/sim-robot-eval.toml: an episode run and scored with
//! continuous motion.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::path::PathBuf;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use cgfm_bus::Bus;
use cgfm_system_tests::{Launcher, Scratch, binary, stage_toml, unique_domain, wait_until};
use cgfm_wire::control::{ControlMode, EStop, VelocityCommand};
use cgfm_wire::nav::RoutePath;
use cgfm_wire::sensor::Odometry;

fn goal(domain: &str, args: &[&str]) -> Output {
    Command::new(binary("cgfm"))
        .arg("goal")
        .args(["--domain", domain])
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("run cgfm goal")
}

fn text(output: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&output.stdout),
        String::from_utf8_lossy(&output.stderr)
    )
}

#[test]
fn goal_without_a_running_graph_is_a_clear_error_not_a_hang() {
    let domain = unique_domain("goal-nograph");
    let started = Instant::now();
    let output = goal(&domain, &["--category", "sofa", "--wait"]);
    assert!(!output.status.success());
    let said = text(&output);
    assert!(said.contains("no goal stage answered"), "{said}");
    assert!(
        started.elapsed() < Duration::from_secs(15),
        "took {:?}",
        started.elapsed()
    );
    // Bad goals are refused before anything is sent.
    let empty = goal(&domain, &["  "]);
    assert!(!empty.status.success());
    assert!(text(&empty).contains("empty"), "{}", text(&empty));
    let missing = goal(&domain, &["--image", "/nonexistent/photo.png"]);
    assert!(
        text(&missing).contains("/nonexistent/photo.png"),
        "{}",
        text(&missing)
    );
}

fn robot_graph(domain: &str, scratch: &Scratch) -> Launcher {
    let mut graph = format!("domain = \"{domain}\"\n");
    graph += &stage_toml("goals", &binary("cgfm-goals"), "", 20, "on-failure");
    graph += &stage_toml(
        "controller",
        &binary("cgfm-controller"),
        "",
        20,
        "on-failure",
    );
    let file = scratch.write("robot.toml", &graph);
    Launcher::start(&file, domain, &[])
}

/// Reads every pending velocity command.
fn commands(sub: &cgfm_bus::MessageSubscriber<VelocityCommand>) -> Vec<VelocityCommand> {
    let mut all = Vec::new();
    sub.receive_all(|c| all.extend(c.ok()))
        .expect("receive cmd_vel");
    all
}

#[test]
fn goals_queue_cancel_and_the_controller_stops_safely() {
    let domain = unique_domain("robot-goals");
    let scratch = Scratch::new(&domain);
    let _launcher = robot_graph(&domain, &scratch);

    let first = goal(&domain, &["--category", "sofa"]);
    assert!(first.status.success(), "{}", text(&first));
    assert!(
        text(&first).contains("goal 1 accepted (0 ahead"),
        "{}",
        text(&first)
    );

    // A second goal queues behind the first; a waiting client sees it cancelled.
    let waiting = Command::new(binary("cgfm"))
        .args(["goal", "--domain", &domain, "--category", "bed", "--wait"])
        .args(["--wait-timeout-s", "60"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start cgfm goal --wait");
    // Until the waiting client's goal is queued, goal 2 does not exist yet.
    wait_until(Duration::from_secs(20), "goal 2 cancelled", || {
        let cancel = goal(&domain, &["--cancel", "2"]);
        text(&cancel).contains("cancelled goal 2").then_some(())
    });
    let waited = waiting.wait_with_output().expect("cgfm goal --wait ends");
    assert!(
        !waited.status.success(),
        "a cancelled goal is not a success"
    );
    assert!(text(&waited).contains("Cancelled"), "{}", text(&waited));

    // Goal 1 is active: the controller drives along a fresh route.
    let bus = Bus::open(&domain, "test-base").expect("bus");
    let odometry = bus.publisher::<Odometry>().expect("odometry publisher");
    let path = bus.publisher::<RoutePath>().expect("path publisher");
    let estop = bus.publisher::<EStop>().expect("estop publisher");
    let cmd_vel = bus
        .subscriber::<VelocityCommand>()
        .expect("cmd_vel subscriber");
    let feed = |seq: u64| {
        odometry
            .publish(&Odometry {
                frame_seq: seq,
                subtask_index: 0,
                x_m: 0.0,
                y_m: 0.0,
                yaw_rad: 0.0,
            })
            .expect("publish odometry");
        path.publish(&RoutePath {
            waypoints_m: vec![[0.0, 0.0], [5.0, 0.0]],
            route_id: 1,
            frame_seq: seq,
            turn: 0,
        })
        .expect("publish path");
    };
    let mut seq = 0;
    wait_until(
        Duration::from_secs(10),
        "the controller tracks the route",
        || {
            seq += 1;
            feed(seq);
            std::thread::sleep(Duration::from_millis(50));
            commands(&cmd_vel)
                .iter()
                .any(|c| c.mode == ControlMode::Tracking && c.linear_m_s > 0.0)
                .then_some(())
        },
    );

    // E-stop: a zero command within one control period (50 ms) of the engage. Commands
    // carry the CLOCK_MONOTONIC time they were computed, so the latency is exact.
    let since = |from_ns: u64, c: &VelocityCommand| {
        Duration::from_nanos(c.stamp_ns.saturating_sub(from_ns))
    };
    let engaged_ns = cgfm_bus::monotonic_now_ns();
    estop
        .publish(&EStop {
            source: "test".into(),
            engaged: true,
        })
        .expect("publish estop");
    let stopped = wait_until(
        Duration::from_secs(2),
        "a zero command after the e-stop",
        || {
            commands(&cmd_vel)
                .into_iter()
                .find(|c| c.mode == ControlMode::EStop && c.stamp_ns >= engaged_ns)
        },
    );
    let took = since(engaged_ns, &stopped);
    println!("e-stop → zero command after {took:?}");
    assert_eq!((stopped.linear_m_s, stopped.angular_rad_s), (0.0, 0.0));
    assert!(
        took <= Duration::from_millis(50),
        "took {took:?}, more than a control period"
    );
    estop
        .publish(&EStop {
            source: "test".into(),
            engaged: false,
        })
        .expect("publish release");

    // Stale odometry: once the base stops publishing, zero after 0.5 s.
    feed(seq + 1);
    let quiet_ns = cgfm_bus::monotonic_now_ns();
    let stale = wait_until(Duration::from_secs(3), "zero on stale odometry", || {
        commands(&cmd_vel)
            .into_iter()
            .find(|c| c.mode == ControlMode::StaleOdometry)
    });
    let took = since(quiet_ns, &stale);
    println!("odometry silent → zero command after {took:?}");
    assert_eq!((stale.linear_m_s, stale.angular_rad_s), (0.0, 0.0));
    // 0.5 s from reception, counted from the tick before it (0.45..0.55 s), plus a period.
    assert!(took >= Duration::from_millis(400), "too early: {took:?}");
    assert!(took <= Duration::from_millis(650), "too late: {took:?}");

    // Cancelling the active goal holds the base (no goal, no motion).
    let cancel = goal(&domain, &["--cancel"]);
    assert!(
        text(&cancel).contains("cancelled goal 1"),
        "{}",
        text(&cancel)
    );
}

/// The house of `cgfm-sim-stage --robot --seed ROBOT_SEED`, with an object of
/// `ROBOT_GOAL` near the start (2.6 m away, in the kitchen it starts in; the only one).
const ROBOT_SEED: u64 = 6;
const ROBOT_GOAL: &str = "fridge";

fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

/// config/sim-robot.toml as this test runs it: every command from the target folder, the
/// simulator's arguments replaced by `sim_args`, and health and start-up timeouts
/// generous enough for debug builds on a loaded machine.
fn sim_robot_graph(domain: &str, scratch: &Scratch, sim_args: &[&str]) -> PathBuf {
    test_graph(
        "sim-robot.toml",
        &[
            "sim",
            "mapping",
            "field",
            "reasoning",
            "planner",
            "goals",
            "controller",
        ],
        domain,
        scratch,
        sim_args,
    )
}

/// `config/<file>` as a test runs it (see [`sim_robot_graph`]); `stages` are the names
/// it must have, in order.
fn test_graph(
    file: &str,
    stages: &[&str],
    domain: &str,
    scratch: &Scratch,
    sim_args: &[&str],
) -> PathBuf {
    let path = workspace_root().join("config").join(file);
    let text = std::fs::read_to_string(&path).expect("the graph file reads");
    let mut graph: toml::Table = text.parse().expect("the graph file parses");
    graph.insert("domain".into(), domain.into());
    let entries = graph
        .get_mut("stage")
        .and_then(toml::Value::as_array_mut)
        .expect("[[stage]] entries");
    let mut names = Vec::new();
    for stage in entries.iter_mut() {
        let stage = stage.as_table_mut().expect("a stage table");
        let name = stage["name"].as_str().expect("stage name").to_owned();
        let command = stage["command"].as_str().expect("stage command").to_owned();
        stage.insert(
            "command".into(),
            binary(&command).display().to_string().into(),
        );
        if name == "sim" {
            let args: Vec<toml::Value> = sim_args.iter().map(|a| (*a).into()).collect();
            stage.insert("args".into(), args.into());
        }
        stage.insert("health_timeout_ms".into(), 20_000.into());
        stage.insert("startup_timeout_ms".into(), 60_000.into());
        names.push(name);
    }
    assert_eq!(names, stages, "config/{file} changed shape");
    scratch.write(file, &toml::to_string(&graph).expect("graph TOML"))
}

fn gauge(stage: &cgfm_launch::control::StageStatus, name: &str) -> Option<f64> {
    stage
        .metrics
        .gauges
        .iter()
        .find(|(n, _)| n == name)
        .map(|(_, v)| *v)
}

#[test]
fn the_robot_graph_on_the_simulator_reaches_an_operator_goal() {
    let domain = unique_domain("sim-robot");
    let scratch = Scratch::new(&domain);
    let seed = ROBOT_SEED.to_string();
    // A small camera keeps a debug build near its 15 Hz.
    let graph = sim_robot_graph(
        &domain,
        &scratch,
        &[
            "--robot", "--seed", &seed, "--width", "160", "--height", "120",
        ],
    );
    let launcher = Launcher::start_with_env(&graph, &domain, &[], &[], Duration::from_secs(90));

    let started = Instant::now();
    let output = goal(
        &domain,
        &["--category", ROBOT_GOAL, "--wait", "--wait-timeout-s", "75"],
    );
    let took = started.elapsed();
    let sim = launcher.stage("sim");
    let travelled = gauge(&sim, "travelled_m").unwrap_or(0.0);
    let frames = gauge(&sim, "frames").unwrap_or(0.0);
    println!(
        "goal `{ROBOT_GOAL}` (seed {ROBOT_SEED}): {} after {:.1} s, {travelled:.2} m driven, {frames} frames ({:.1} Hz)",
        if output.status.success() {
            "succeeded"
        } else {
            "not reached"
        },
        took.as_secs_f64(),
        frames / sim.uptime_s.unwrap_or(f64::NAN),
    );
    assert!(
        output.status.success(),
        "cgfm goal --wait: {}\n--- launcher log ---\n{}",
        text(&output),
        launcher.log_text()
    );
    assert!(text(&output).contains("Succeeded"), "{}", text(&output));
    assert!(travelled > 0.1, "the robot drove: {travelled} m");
    let controller = launcher.stage("controller");
    assert!(
        gauge(&controller, "tracking").unwrap_or(0.0) > 0.0,
        "the controller tracked the route: {:?}",
        controller.metrics.gauges
    );
    assert!(
        launcher.status().iter().all(|s| s.restarts == 0),
        "no stage restarted: {:?}",
        launcher.status()
    );
}

#[test]
fn robot_eval_runs_and_scores_an_episode_with_continuous_motion() {
    let domain = unique_domain("robot-eval");
    let scratch = Scratch::new(&domain);
    // The graph cgfm robot-eval launches, with a camera a debug build keeps up with.
    let graph = test_graph(
        "sim-robot-eval.toml",
        &[
            "sim",
            "mapping",
            "field",
            "reasoning",
            "planner",
            "controller",
        ],
        &domain,
        &scratch,
        &[
            "--robot",
            "--episode-goals",
            "--width",
            "160",
            "--height",
            "120",
        ],
    );
    let out = scratch.path("run");
    let started = Instant::now();
    let output = Command::new(binary("cgfm"))
        .args(["robot-eval", "--seeds", "6", "--episodes", "1"])
        .args(["--min-subtasks", "2", "--max-subtasks", "2"])
        .args(["--subtask-time-s", "20", "--policies", "cgfm"])
        .args(["--timeout-s", "240", "--config"])
        .arg(&graph)
        .arg("--out")
        .arg(&out)
        .stdin(Stdio::null())
        .output()
        .expect("run cgfm robot-eval");
    println!(
        "cgfm robot-eval: {:.1} s\n{}",
        started.elapsed().as_secs_f64(),
        text(&output)
    );
    assert!(output.status.success(), "{}", text(&output));
    let said = text(&output);
    assert!(said.contains("| cgfm |"), "the SR/SPL table: {said}");

    // The run's own record: both subtasks, each ended by a Stop or by its 20 s.
    let lines =
        std::fs::read_to_string(out.join("cgfm-seed6/episodes.jsonl")).expect("episodes.jsonl");
    let episodes: Vec<serde_json::Value> = lines
        .lines()
        .map(|l| serde_json::from_str(l).expect("an episode line"))
        .collect();
    assert_eq!(episodes.len(), 1);
    let outcomes = episodes[0]["outcomes"].as_array().expect("outcomes");
    assert_eq!(outcomes.len(), 2);
    let mut ended_by_time = 0;
    for o in outcomes {
        let reason = o["end_reason"].as_str().expect("end reason");
        assert!(
            reason == "stopped" || reason == "time budget exhausted",
            "{reason}"
        );
        ended_by_time += usize::from(reason == "time budget exhausted");
        if o["success"].as_bool() == Some(true) {
            assert_eq!(reason, "stopped", "success needs a Stop");
            assert!(o["spl"].as_f64().is_some_and(|spl| spl > 0.0 && spl <= 1.0));
        }
        assert!(o["shortest_m"].as_f64().is_some_and(|m| m > 0.0), "{o}");
    }
    let driven: f64 = outcomes.iter().filter_map(|o| o["path_m"].as_f64()).sum();
    assert!(driven > 0.2, "the robot drove {driven} m");
    // The referee's gauges agree with the record.
    let status = std::fs::read_to_string(out.join("cgfm-seed6/status.md")).expect("status.md");
    let sim_row = status
        .lines()
        .find(|l| l.starts_with("| sim |"))
        .expect("the sim stage's row");
    assert!(
        sim_row.contains(&format!(", timeouts {ended_by_time}"))
            && sim_row.contains(&format!(", stops {}", 2 - ended_by_time)),
        "{sim_row}"
    );
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("report.json")).expect("report.json"),
    )
    .expect("report parses");
    assert_eq!(report["per_seed"][0][0]["policy"], "cgfm");
}
