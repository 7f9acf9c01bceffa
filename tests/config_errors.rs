//! Bad graph files are refused before anything starts, naming file, stage and key.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::process::Command;

use cgfm_system_tests::{Scratch, binary, source_stage, unique_domain};

fn launch(graph: &std::path::Path, domain: &str) -> (bool, String) {
    let output = Command::new(binary("cgfm"))
        .args(["launch"])
        .arg(graph)
        .args(["--domain", domain, "--for", "1"])
        .output()
        .expect("run cgfm launch");
    (
        output.status.success(),
        String::from_utf8_lossy(&output.stderr).into_owned(),
    )
}

#[test]
fn each_config_error_exits_non_zero_naming_the_key() {
    let domain = unique_domain("config");
    let scratch = Scratch::new(&domain);
    let good = source_stage("");
    let cases = [
        (
            "unknown-key",
            good.replace("rate_hz", "rate_hzz"),
            "stage `source`: unknown key `rate_hzz`",
        ),
        (
            "missing-binary",
            good.replace("cgfm-frame-source\"", "cgfm-no-such-stage\""),
            "stage `source`: key `command`",
        ),
        (
            "bad-rate",
            good.replace("rate_hz = 50", "rate_hz = 0"),
            "stage `source`: key `rate_hz`",
        ),
        (
            "bad-rate-type",
            good.replace("rate_hz = 50", "rate_hz = \"fast\""),
            "stage `source`: key `rate_hz`",
        ),
        (
            "duplicate",
            format!("{good}{good}"),
            "stage `source`: key `name`: duplicate stage name",
        ),
        (
            "bad-policy",
            good.replace("restart_delay_ms = 50", "restart = \"sometimes\""),
            "stage `source`: key `restart`",
        ),
        (
            "top-level",
            format!("domian = \"x\"\n{good}"),
            "unknown key `domian`",
        ),
    ];
    for (name, text, expected) in cases {
        let file = scratch.write(&format!("{name}.toml"), &text);
        let (ok, stderr) = launch(&file, &domain);
        assert!(!ok, "{name}: must be refused");
        assert!(
            stderr.contains(&file.display().to_string()),
            "{name}: names the file: {stderr}"
        );
        assert!(
            stderr.contains(expected),
            "{name}: {stderr:?} lacks {expected:?}"
        );
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    }
    // Nothing was started: no node ever joined the domain.
    assert!(cgfm_bus::list_nodes(&domain).expect("list").is_empty());
    assert!(!cgfm_launch::control::socket_path(&domain).exists());
}
