//! Introspection of a launched graph: `ctl status` carries each stage's input rate,
//! messages in/out, last latency, frame age, per-channel activity and gauges from its
//! heartbeats; `ctl topics` joins them into channels with publishers and subscribers.

use std::time::Duration;

use cgfm_system_tests::{Launcher, Scratch, sink_stage, source_stage, unique_domain};

#[test]
fn status_and_topics_show_the_rates_of_a_running_graph() {
    let domain = unique_domain("introspect");
    let scratch = Scratch::new(&domain);
    let report = scratch.path("sink.json");
    // The source ticks at 50 Hz; the sink reads every frame.
    let graph = scratch.write(
        "graph.toml",
        &format!("{}{}", source_stage(""), sink_stage(&report, &[], "")),
    );
    let launcher = Launcher::start(&graph, &domain, &[]);
    // Rates are over ≈ 2 s of heartbeats: wait until the window is full.
    let stages = launcher.wait_for(Duration::from_secs(8), "a full rate window", |s| {
        s.iter().all(|st| st.uptime_s.is_some_and(|u| u > 2.5))
    });
    let source = stages.iter().find(|s| s.name == "source").expect("source");
    let sink = stages.iter().find(|s| s.name == "sink").expect("sink");

    let out = &source.metrics.channels;
    assert_eq!(out.len(), 1, "{out:?}");
    assert_eq!(out[0].channel, "sensor/rgbd");
    assert!(
        (30.0..=60.0).contains(&out[0].rate_hz),
        "source publishes at ≈ 50 Hz: {out:?}"
    );
    let m = &sink.metrics;
    assert!((30.0..=60.0).contains(&m.rate_hz), "sink input rate: {m:?}");
    assert!(m.counters.messages_in > 50, "{m:?}");
    assert!(
        m.last_latency_ms.is_some_and(|l| (0.0..50.0).contains(&l)),
        "{m:?}"
    );
    // The source stamps CLOCK_MONOTONIC capture times: the age is known and small.
    assert!(m.last_frame_age_ms.is_some_and(|a| a < 100.0), "{m:?}");
    assert_eq!(m.counters.rejected_inputs, 0);
    let intact = m.gauge("frames_intact").expect("sink gauge");
    assert!(
        intact > 50.0 && intact <= m.counters.messages_in as f64,
        "{m:?}"
    );
    assert_eq!(m.gauge("frames_corrupt"), Some(0.0));

    let table = launcher.ctl(&["status"]);
    assert!(table.status.success());
    let table = String::from_utf8_lossy(&table.stdout);
    println!("{table}");
    assert!(
        table.contains("rate_hz") && table.contains("lat_ms"),
        "{table}"
    );

    let topics = launcher.ctl(&["topics", "--json"]);
    assert!(
        topics.status.success(),
        "{}",
        String::from_utf8_lossy(&topics.stderr)
    );
    let topics: serde_json::Value = serde_json::from_slice(&topics.stdout).expect("JSON");
    let rgbd = topics["topics"]
        .as_array()
        .expect("topic list")
        .iter()
        .find(|t| t["channel"] == "sensor/rgbd")
        .unwrap_or_else(|| panic!("no sensor/rgbd in {topics}"));
    assert_eq!(rgbd["delivery"], "latest-only");
    assert_eq!(rgbd["publishers"][0]["stage"], "source");
    assert_eq!(rgbd["subscribers"][0]["stage"], "sink");
    let rate_hz = rgbd["rate_hz"].as_f64().expect("rate");
    assert!((30.0..=60.0).contains(&rate_hz), "{rgbd}");
    let table = launcher.ctl(&["topics"]);
    println!("{}", String::from_utf8_lossy(&table.stdout));
}
