//! Fault injection on the bus (docs/drills.md, "Bus faults"):
//!
//! - a reader that stops reading: the field stage of a free-running episode is SIGSTOPped
//!   for 5 s. Its writer (mapping) keeps working at its rate, the other reader of the
//!   same lossless channel (reasoning, on `graph/delta`) keeps receiving, nothing is
//!   reported undelivered before the stopped reader's queue is full, and after SIGCONT
//!   the stopped reader receives what was sent meanwhile and the episode completes with
//!   no restart;
//! - a stage that floods a channel at ten times the rate of its regular writer: the
//!   regular writer and the reader keep their rates and heartbeats, nobody restarts.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::time::{Duration, Instant};

use cgfm_launch::control::StageStatus;
use cgfm_sim_stage::EpisodeResult;
use cgfm_system_tests::{
    Launcher, Scratch, channel_messages, free_running_graph, sink_stage, source_stage,
    unique_domain, wait_until,
};
use cgfm_wire::status::Direction;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;

const STOP: Duration = Duration::from_secs(5);

fn pid_of(stages: &[StageStatus], name: &str) -> i32 {
    let pid = stages
        .iter()
        .find(|s| s.name == name)
        .and_then(|s| s.pid)
        .unwrap_or_else(|| panic!("{name} has no pid: {stages:?}"));
    i32::try_from(pid).expect("pid fits i32")
}

fn undelivered(stages: &[StageStatus], name: &str) -> u64 {
    stages
        .iter()
        .find(|s| s.name == name)
        .map_or(0, |s| s.metrics.counters.undelivered)
}

/// Resumes the stopped process whatever the test does next, so that a failed assertion
/// does not leave a stopped stage that the launcher's teardown must wait for.
struct Resume(i32);

impl Drop for Resume {
    fn drop(&mut self) {
        let _ = kill(Pid::from_raw(self.0), Signal::SIGCONT);
    }
}

#[test]
fn a_stopped_reader_costs_its_writer_a_bounded_wait_and_catches_up() {
    let domain = unique_domain("bus-stopped-reader");
    let scratch = Scratch::new(&domain);
    let result_path = scratch.path("result.json");
    let graph = scratch.write(
        "graph.toml",
        &free_running_graph(&scratch, &result_path, 2, 200),
    );
    let launcher = Launcher::start(&graph, &domain, &[]);
    let mapped =
        |stages: &[StageStatus]| channel_messages(stages, "mapping", "sensor/rgbd", Direction::In);
    let deltas_out =
        |stages: &[StageStatus]| channel_messages(stages, "mapping", "graph/delta", Direction::Out);
    let deltas_in = |stages: &[StageStatus], reader: &str| {
        channel_messages(stages, reader, "graph/delta", Direction::In)
    };
    let before = launcher.wait_for(Duration::from_secs(60), "the graph at work", |stages| {
        ["field", "reasoning"]
            .iter()
            .all(|reader| deltas_in(stages, reader) >= 5)
            && mapped(stages) >= 5
    });
    // The writer's pace with every reader reading, over as long as the stop will last.
    std::thread::sleep(STOP);
    let at_stop = launcher.status();
    let field = pid_of(&at_stop, "field");
    kill(Pid::from_raw(field), Signal::SIGSTOP).expect("SIGSTOP field");
    let resume = Resume(field);
    let stopped_at = Instant::now();
    std::thread::sleep(STOP);
    let at_resume = launcher.status();
    let stopped_for = stopped_at.elapsed();
    kill(Pid::from_raw(field), Signal::SIGCONT).expect("SIGCONT field");
    drop(resume);

    let frames_before = mapped(&at_stop) - mapped(&before);
    let frames_during = mapped(&at_resume) - mapped(&at_stop);
    let sent_during = deltas_out(&at_resume) - deltas_out(&at_stop);
    let other_reader_during = deltas_in(&at_resume, "reasoning") - deltas_in(&at_stop, "reasoning");
    let undelivered_during = undelivered(&at_resume, "mapping") - undelivered(&at_stop, "mapping");
    eprintln!(
        "field stopped {stopped_for:?}: mapping handled {frames_during} frames (the 5 s before: \
         {frames_before}), sent {sent_during} delta batches, {undelivered_during} undelivered; \
         reasoning received {other_reader_during}"
    );
    // The writer's cost of a stalled reader is bounded: it keeps handling frames.
    assert!(
        frames_during * 2 >= frames_before && frames_during >= 10,
        "mapping slowed down while field was stopped: {frames_during} frames against \
         {frames_before} in as long before"
    );
    // The other reader of the lossless channel keeps receiving everything.
    assert!(
        other_reader_during + 2 >= sent_during && sent_during >= 10,
        "reasoning got {other_reader_during} of {sent_during} delta batches while field was stopped"
    );
    // Lossless: nothing is given up on before the stopped reader's queue (256) is full.
    let queue_len = match cgfm_wire::graph::DELTA.delivery {
        cgfm_wire::Delivery::Lossless { queue_len, .. } => queue_len as u64,
        cgfm_wire::Delivery::LatestOnly => panic!("graph/delta must be lossless"),
    };
    assert!(
        undelivered_during <= sent_during.saturating_sub(queue_len),
        "{undelivered_during} undelivered of {sent_during} sent with a {queue_len}-message queue"
    );

    // Resumed, the reader gets what was queued for it and heartbeats again.
    let sent_by_resume = deltas_out(&at_resume);
    let undelivered_total = undelivered(&at_resume, "mapping");
    launcher.wait_for(Duration::from_secs(30), "field to catch up", |stages| {
        deltas_in(stages, "field") + undelivered_total >= sent_by_resume
            && stages
                .iter()
                .find(|s| s.name == "field")
                .and_then(|s| s.ms_since_heartbeat)
                .is_some_and(|ms| ms < 1000)
    });
    let result: EpisodeResult =
        wait_until(Duration::from_secs(180), "the episode's result", || {
            std::fs::read_to_string(&result_path)
                .ok()
                .and_then(|text| serde_json::from_str(&text).ok())
        });
    assert_eq!(result.outcomes.len(), 2, "every subtask was scored");
    for s in launcher.status() {
        assert_eq!(s.restarts, 0, "{} restarted", s.name);
    }
}

#[test]
fn a_flooding_writer_leaves_the_others_their_rates() {
    let domain = unique_domain("bus-flood");
    let scratch = Scratch::new(&domain);
    let report = scratch.path("sink.json");
    // The regular writer at 50 Hz, the reader at 20 Hz, and a second writer of the same
    // channel at ten times the regular one's rate.
    let mut graph = source_stage("");
    graph.push_str(&sink_stage(&report, &[], ""));
    graph.push_str(
        &source_stage("")
            .replace("name = \"source\"", "name = \"flood\"")
            .replace("rate_hz = 50", "rate_hz = 500"),
    );
    let graph = scratch.write("graph.toml", &graph);
    let launcher = Launcher::start(&graph, &domain, &[]);
    let out = |stages: &[StageStatus], name: &str| {
        channel_messages(stages, name, "sensor/rgbd", Direction::Out)
    };
    let ticks = |stages: &[StageStatus], name: &str| {
        stages
            .iter()
            .find(|s| s.name == name)
            .map_or(0, |s| s.metrics.counters.ticks)
    };
    let start = launcher.wait_for(Duration::from_secs(30), "all three at work", |stages| {
        out(stages, "source") >= 20 && out(stages, "flood") >= 100 && ticks(stages, "sink") >= 10
    });
    let window = Duration::from_secs(4);
    let t0 = Instant::now();
    std::thread::sleep(window);
    let end = launcher.status();
    let secs = t0.elapsed().as_secs_f64();
    let rate = |f: &dyn Fn(&[StageStatus]) -> u64| (f(&end) - f(&start)) as f64 / secs;
    let source_hz = rate(&|s| out(s, "source"));
    let flood_hz = rate(&|s| out(s, "flood"));
    let sink_hz = rate(&|s| ticks(s, "sink"));
    let sink_in_hz = rate(&|s| channel_messages(s, "sink", "sensor/rgbd", Direction::In));
    eprintln!(
        "source {source_hz:.1} Hz, flood {flood_hz:.1} Hz, sink ticks {sink_hz:.1} Hz, \
         sink receives {sink_in_hz:.1} Hz"
    );
    // Heartbeats carry the counters, so a status poll shows them up to a heartbeat late:
    // the bounds leave a quarter of the rate for that and for a loaded machine.
    assert!(
        flood_hz >= 5.0 * source_hz,
        "the flood is not one: {flood_hz:.1} Hz"
    );
    assert!(
        source_hz >= 0.75 * 50.0,
        "source at {source_hz:.1} Hz of 50"
    );
    assert!(
        sink_hz >= 0.75 * 20.0,
        "sink ticks at {sink_hz:.1} Hz of 20"
    );
    for s in &end {
        assert_eq!(s.restarts, 0, "{} restarted", s.name);
        assert!(
            s.ms_since_heartbeat.is_some_and(|ms| ms < 1000),
            "{} stopped heartbeating: {:?}",
            s.name,
            s.ms_since_heartbeat
        );
    }
}
