//! kill -9 a stage: it is respawned within a second, frames resume, and no stale
//! iceoryx2 resources are left behind.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::time::{Duration, Instant};

use cgfm_system_tests::{
    Launcher, Scratch, dead_nodes, kill_9, read_report, sink_stage, source_stage, unique_domain,
    wait_until,
};

fn graph(scratch: &Scratch) -> (std::path::PathBuf, std::path::PathBuf) {
    let report = scratch.path("sink.json");
    let graph = scratch.write(
        "graph.toml",
        &format!("{}{}", source_stage(""), sink_stage(&report, &[], "")),
    );
    (graph, report)
}

/// Kills `stage`, returns its new pid once status shows it running again, and how long
/// the respawn took.
fn kill_and_wait_respawn(launcher: &Launcher, stage: &str) -> (u32, Duration) {
    let old_pid = launcher.stage(stage).pid.expect("stage has a process");
    let killed_at = Instant::now();
    kill_9(old_pid);
    let respawned = launcher.wait_for(Duration::from_secs(5), "respawned stage", |stages| {
        stages
            .iter()
            .any(|s| s.name == stage && s.pid.is_some_and(|p| p != old_pid))
    });
    let spawn_delay = killed_at.elapsed();
    eprintln!("kill -9 {stage}: new process visible in ctl status after {spawn_delay:?}");
    let new = respawned.iter().find(|s| s.name == stage).expect("stage");
    assert_eq!(new.restarts, 1, "{new:?}");
    assert!(
        new.last_exit
            .as_deref()
            .is_some_and(|e| e.contains("signal: 9")),
        "{new:?}"
    );
    launcher.wait_for(
        Duration::from_secs(5),
        "respawned stage running",
        |stages| {
            stages
                .iter()
                .any(|s| s.name == stage && s.state == "running")
        },
    );
    (new.pid.expect("pid"), spawn_delay)
}

#[test]
fn killed_consumer_is_respawned_and_frames_resume() {
    let domain = unique_domain("kill-sink");
    let scratch = Scratch::new(&domain);
    let (graph, report) = graph(&scratch);
    let launcher = Launcher::start(&graph, &domain, &[]);
    wait_until(Duration::from_secs(5), "first frames", || {
        read_report(&report).filter(|r| r.intact >= 5)
    });

    let (new_pid, spawn_delay) = kill_and_wait_respawn(&launcher, "sink");
    assert!(
        spawn_delay < Duration::from_secs(1),
        "respawn took {spawn_delay:?}"
    );

    let resumed = wait_until(Duration::from_secs(5), "frames at the new sink", || {
        read_report(&report).filter(|r| r.pid == new_pid && r.intact >= 10)
    });
    assert_eq!(resumed.corrupt, 0, "{resumed:?}");
    assert!(
        dead_nodes(&domain).is_empty(),
        "stale nodes: {:?}",
        dead_nodes(&domain)
    );
}

#[test]
fn killed_source_is_respawned_and_frames_resume() {
    let domain = unique_domain("kill-source");
    let scratch = Scratch::new(&domain);
    let (graph, report) = graph(&scratch);
    let launcher = Launcher::start(&graph, &domain, &[]);
    wait_until(Duration::from_secs(5), "first frames", || {
        read_report(&report).filter(|r| r.intact >= 5)
    });

    let (_, spawn_delay) = kill_and_wait_respawn(&launcher, "source");
    assert!(
        spawn_delay < Duration::from_secs(1),
        "respawn took {spawn_delay:?}"
    );

    // The sink heard about the restart (its sequence reset) and keeps receiving.
    let before = wait_until(
        Duration::from_secs(5),
        "peer-restart event at the sink",
        || read_report(&report).filter(|r| r.peer_restarts.iter().any(|p| p == "source")),
    );
    let after = wait_until(Duration::from_secs(5), "frames from the new source", || {
        read_report(&report).filter(|r| r.intact >= before.intact + 10)
    });
    assert_eq!(after.corrupt, 0, "{after:?}");
    assert_eq!(
        launcher.stage("sink").restarts,
        0,
        "the consumer was not disturbed"
    );
    assert!(
        dead_nodes(&domain).is_empty(),
        "stale nodes: {:?}",
        dead_nodes(&domain)
    );
}
