//! `cgfm bench bus` end to end, tiny: two sizes, both transports, real subscriber
//! processes. Checks the JSON rows' shape, that nothing was lost or corrupted, and that
//! the statistics are ordered; and the mixed profile's rows (every channel, both
//! transports, all at once).

use std::process::Command;

use cgfm_system_tests::{Scratch, binary, unique_domain};

#[test]
fn bench_bus_writes_complete_rows_without_losses() {
    let scratch = Scratch::new(&unique_domain("bench-bus"));
    let json = scratch.path("bus.json");
    let csv = scratch.path("bus.csv");
    let output = Command::new(binary("cgfm"))
        .args(["bench", "bus", "--sizes", "1KiB,256KiB", "--count", "40"])
        .args(["--warmup", "5", "--rate-hz", "100", "--subscribers", "2"])
        .arg("--json")
        .arg(&json)
        .arg("--csv")
        .arg(&csv)
        .output()
        .expect("run cgfm bench bus");
    let stdout = String::from_utf8_lossy(&output.stdout);
    println!("{stdout}");
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let rows: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(&json).expect("json file")).expect("JSON rows");
    let mut seen: Vec<(String, u64)> = rows
        .iter()
        .map(|r| {
            (
                r["transport"].as_str().expect("transport").to_owned(),
                r["size_bytes"].as_u64().expect("size"),
            )
        })
        .collect();
    seen.sort();
    assert_eq!(
        seen,
        [
            ("iceoryx2".into(), 1024),
            ("iceoryx2".into(), 262144),
            ("unix-socket".into(), 1024),
            ("unix-socket".into(), 262144)
        ]
    );
    for row in &rows {
        assert_eq!(row["mode"], "event", "{row}");
        assert_eq!(row["subscribers"], 2, "{row}");
        assert_eq!(row["sent"], 40, "{row}");
        assert_eq!(row["lost"], 0, "{row}");
        assert_eq!(row["corrupt"], 0, "{row}");
        let us = |key: &str| {
            row[key]
                .as_f64()
                .unwrap_or_else(|| panic!("{key} in {row}"))
        };
        assert!(us("p50_us") > 0.0, "{row}");
        assert!(
            us("p50_us") <= us("p99_us") && us("p99_us") <= us("p999_us"),
            "{row}"
        );
        assert!(us("p999_us") <= us("max_us"), "{row}");
        // Reading every byte comes after the sample is available.
        assert!(us("read_p50_us") >= us("p50_us"), "{row}");
    }
    let csv = std::fs::read_to_string(&csv).expect("csv file");
    assert_eq!(csv.lines().count(), 5, "{csv}");
    assert!(
        csv.starts_with("channel,transport,size_bytes,mode,subscribers"),
        "{csv}"
    );
}

#[test]
fn the_mixed_profile_runs_every_channel_on_both_transports() {
    let scratch = Scratch::new(&unique_domain("bench-bus-mixed"));
    let json = scratch.path("mixed.json");
    let output = Command::new(binary("cgfm"))
        .args(["bench", "bus", "--profile", "mixed", "--duration-s", "1"])
        .args(["--warmup", "3", "--json"])
        .arg(&json)
        .output()
        .expect("run cgfm bench bus --profile mixed");
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let rows: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(&json).expect("json file")).expect("JSON rows");
    let mut seen: Vec<(String, String, u64, u64, u64)> = rows
        .iter()
        .map(|r| {
            assert_eq!(r["corrupt"], 0, "{r}");
            (
                r["transport"].as_str().expect("transport").to_owned(),
                r["channel"].as_str().expect("channel").to_owned(),
                r["size_bytes"].as_u64().expect("size"),
                r["subscribers"].as_u64().expect("subscribers"),
                r["sent"].as_u64().expect("sent"),
            )
        })
        .collect();
    seen.sort();
    let expected: Vec<(String, String, u64, u64, u64)> = ["iceoryx2", "unix-socket"]
        .iter()
        .flat_map(|t| {
            [
                ("rgbd", 640 * 480 * 7, 3, 30),
                ("small-1", 256, 1, 100),
                ("small-2", 256, 1, 100),
                ("small-3", 256, 1, 100),
            ]
            .map(|(c, size, subs, sent)| (t.to_string(), c.to_string(), size, subs, sent))
        })
        .collect();
    assert_eq!(seen, expected);
    assert!(
        stdout.contains("target: iceoryx2 RGB-D p99 ≤ 300 µs"),
        "{stdout}"
    );
    assert!(
        stdout.contains("target: iceoryx2 lost 0 on every channel"),
        "{stdout}"
    );
}
