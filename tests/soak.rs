//! A short `cgfm soak` of the demo graph: every stage and the launcher are sampled about
//! once a second, the RSS and CPU values are plausible, soak.json, soak.csv and the PNG
//! plot agree, and memory stays within bounds sized for a short run (one-subtask
//! episodes end every second or so; a slope bound of 32 MiB/min over the second half
//! catches, e.g., a 640×480 RGB-D frame kept per episode, about 140 MiB/min, while the
//! field stage's RSS, which rises and falls by a few MiB with every building, measured
//! up to 15 MiB/min over such a short half). A soak that misses its targets exits
//! non-zero and says so.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::path::PathBuf;
use std::process::Command;

use cgfm_system_tests::{Scratch, binary, unique_domain};

fn demo_graph() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/sim.toml")
}

/// `cgfm soak` of the demo graph with one-subtask episodes, a sample a second, and `args`.
fn soak(out: &std::path::Path, args: &[&str]) -> std::process::Output {
    Command::new(binary("cgfm"))
        .args(["soak", "--sample-every-s", "1"])
        .args(["--min-subtasks", "1", "--max-subtasks", "1"])
        .args(args)
        .arg("--config")
        .arg(demo_graph())
        .arg("--out")
        .arg(out)
        .env("CGFM_LOG", "warn")
        .output()
        .expect("run cgfm soak")
}

#[test]
fn short_soak_samples_every_stage() {
    let scratch = Scratch::new(&unique_domain("soak"));
    let out = scratch.path("soak");
    let output = soak(
        &out,
        &[
            "--duration-s",
            "30",
            "--max-steps",
            "40",
            "--max-slope-kib-per-min",
            "32768",
            "--max-growth",
            "0.25",
        ],
    );
    eprintln!("{}", String::from_utf8_lossy(&output.stdout));
    assert!(
        output.status.success(),
        "cgfm soak failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("soak.json")).expect("soak.json"))
            .expect("JSON");

    // Every stage of the graph file, plus the launcher, has a summary.
    let graph = cgfm_launch::GraphConfig::load(&demo_graph()).expect("graph file");
    let summary = report["summary"].as_array().expect("summary");
    let mut expected: Vec<String> = graph.stages.iter().map(|s| s.name.clone()).collect();
    expected.push("launcher".into());
    for name in &expected {
        let s = summary
            .iter()
            .find(|s| s["process"] == name.as_str())
            .unwrap_or_else(|| panic!("no samples of {name}: {report}"));
        let samples = s["samples"].as_u64().unwrap_or(0);
        assert!(
            (22..=32).contains(&samples),
            "{name}: {samples} samples in 30 s"
        );
        for key in ["start_rss_kib", "end_rss_kib", "max_rss_kib"] {
            let kib = s[key].as_u64().unwrap_or(0);
            assert!(
                (1024..4 * 1024 * 1024).contains(&kib),
                "{name}: {key} {kib} KiB"
            );
        }
        assert!(s["max_rss_kib"].as_u64() >= s["end_rss_kib"].as_u64());
        assert!(
            s["slope_kib_per_min"].as_f64().is_some_and(f64::is_finite),
            "{s}"
        );
    }
    // A stage with `heap_reserve_mib` reports its reservation, and the reservation is
    // resident from the first sample on; every stage reports its heap in use.
    let mut reserved = 0;
    for stage in &graph.stages {
        let s = summary
            .iter()
            .find(|s| s["process"] == stage.name.as_str())
            .expect("summary");
        assert!(
            s["heap_in_use_max_kib"].as_u64().is_some_and(|k| k > 0),
            "{s}"
        );
        let mib: Option<u64> = stage
            .env
            .get(cgfm_launch::config::HEAP_RESERVE_ENV)
            .map(|v| v.parse().expect("MiB"));
        assert_eq!(
            s["heap_reserved_kib"].as_u64(),
            mib.map(|m| m * 1024),
            "{s}"
        );
        if let Some(mib) = mib {
            reserved += 1;
            assert!(s["start_rss_kib"].as_u64() >= Some(mib * 1024), "{s}");
        }
    }
    assert!(
        reserved >= 3,
        "the demo graph reserves the heaps of its small stages"
    );
    // The verdict: an episode ended, every process has its numbers and met the targets.
    assert_eq!(report["pass"], true, "{}", report["summary"]);
    let first_end = report["first_episode_end_s"]
        .as_f64()
        .expect("an episode ended");
    assert!(first_end < 15.0, "first episode ended at {first_end} s");
    assert_eq!(report["targets"]["max_slope_kib_per_min"], 32768.0);
    for s in summary {
        assert_eq!(s["pass"], true, "{s}");
        assert!(s["rss_after_first_episode_kib"].as_u64().is_some(), "{s}");
        let growth = s["growth_after_first_episode"].as_f64().expect("growth");
        assert!((0.0..=0.25).contains(&growth), "{s}");
        let slope = s["slope_kib_per_min"].as_f64().expect("slope");
        assert!(slope <= 32768.0, "{s}");
    }
    // The graph's memory is a sum of stages at one moment: at least any stage's peak.
    let graph_kib = report["graph_max_rss_kib"].as_u64().expect("graph RSS");
    for s in summary.iter().filter(|s| s["process"] != "launcher") {
        assert!(graph_kib >= s["max_rss_kib"].as_u64().expect("max"), "{s}");
    }
    assert!(report["graph_rss_target_met"].is_boolean());
    let samples = report["samples"].as_array().expect("samples");
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()) as f64;
    for sample in samples {
        if let Some(cpu) = sample["cpu_percent"].as_f64() {
            assert!(
                (0.0..=100.0 * cores + 20.0).contains(&cpu),
                "implausible CPU {sample}"
            );
        }
        let t_s = sample["t_s"].as_f64().expect("t_s");
        assert!((0.0..35.0).contains(&t_s), "{sample}");
        // VmRSS's parts, read from the same /proc/<pid>/status, add up to it.
        let part = |key: &str| {
            sample[key]
                .as_u64()
                .unwrap_or_else(|| panic!("{key}: {sample}"))
        };
        assert_eq!(
            part("anon_kib") + part("file_kib") + part("shmem_kib"),
            part("rss_kib"),
            "{sample}"
        );
    }
    assert!(
        samples
            .iter()
            .any(|s| s["cpu_percent"].as_f64().is_some_and(|c| c > 0.0)),
        "some stage used CPU"
    );

    let csv = std::fs::read_to_string(out.join("soak.csv")).expect("soak.csv");
    assert_eq!(
        csv.lines().count(),
        samples.len() + 1,
        "one CSV row per sample"
    );
    let png = std::fs::read(out.join("soak.png")).expect("soak.png");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // IHDR: width and height, big-endian, right after the signature and chunk header.
    let width = u32::from_be_bytes([png[16], png[17], png[18], png[19]]);
    let height = u32::from_be_bytes([png[20], png[21], png[22], png[23]]);
    assert_eq!((width, height), (960, 540));
}

#[test]
fn a_soak_that_misses_its_targets_fails() {
    let scratch = Scratch::new(&unique_domain("soak-miss"));
    let out = scratch.path("soak");
    // No process can keep its RSS 100 % below where it was: every one misses.
    let output = soak(
        &out,
        &["--duration-s", "6", "--max-steps", "20", "--max-growth=-1"],
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success(),
        "a missed target must fail: {stdout}"
    );
    assert!(stderr.contains("memory targets MISSED"), "{stderr}");
    assert!(stdout.contains("MISSED: "), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("soak.json")).expect("soak.json"))
            .expect("JSON");
    assert_eq!(report["pass"], false);
}
