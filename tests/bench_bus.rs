//! `cgfm bench bus` end to end, tiny: two sizes, both transports, real subscriber
//! processes. Checks the JSON rows' shape, that nothing was lost or corrupted, and that
//! the statistics are ordered.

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
        csv.starts_with("transport,size_bytes,mode,subscribers"),
        "{csv}"
    );
}
