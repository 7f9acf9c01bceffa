//! Bad graph files: arbitrary text, mutated valid files and out-of-range values give a
//! typed [`ConfigError`], never a panic; whatever is accepted satisfies the documented
//! ranges (docs/launcher.md).

use std::path::Path;
use std::time::Duration;

use cgfm_launch::GraphConfig;
use proptest::prelude::*;

/// A valid file with every key; `/bin/sh` exists on every machine the suite runs on.
const VALID: &str = r#"domain = "cgfm"
stop_timeout_ms = 2000

[[stage]]
name = "source"
command = "/bin/sh"
args = ["-c", "sleep 1"]
env = { CGFM_LOG = "debug" }
rate_hz = 30
restart = "on-failure"
max_restarts = 5
restart_window_s = 60
restart_delay_ms = 100
max_restart_delay_ms = 5000
health_timeout_ms = 1000
startup_timeout_ms = 5000

[[stage]]
name = "sink"
command = "/bin/sh"
rate_hz = 10
restart = "always"
"#;

fn parse(text: &str) -> Result<GraphConfig, cgfm_launch::ConfigError> {
    GraphConfig::parse(text, Path::new("fuzz.toml"), Path::new("/"))
}

/// What every accepted graph must satisfy, whatever text it came from.
fn check_accepted(graph: &GraphConfig) -> Result<(), TestCaseError> {
    let mut names: Vec<&str> = graph.stages.iter().map(|s| s.name.as_str()).collect();
    let count = names.len();
    names.sort_unstable();
    names.dedup();
    prop_assert_eq!(names.len(), count, "duplicate stage names accepted");
    for stage in &graph.stages {
        prop_assert!(
            cgfm_bus::validate_name(&stage.name).is_ok(),
            "{}",
            stage.name
        );
        if let Some(rate_hz) = stage.rate_hz {
            prop_assert!(rate_hz > 0.0 && rate_hz <= 10_000.0, "rate_hz {}", rate_hz);
        }
        prop_assert!(stage.health_timeout >= Duration::from_millis(200));
        if let Some(mib) = stage.env.get(cgfm_launch::config::HEAP_RESERVE_ENV) {
            let mib: u64 = mib
                .parse()
                .map_err(|e| TestCaseError::fail(format!("{mib}: {e}")))?;
            prop_assert!(
                (1..=cgfm_bus::MAX_HEAP_RESERVE_MIB).contains(&mib),
                "heap_reserve_mib {}",
                mib
            );
        }
    }
    Ok(())
}

#[test]
fn the_valid_file_is_accepted() {
    let graph = parse(VALID).expect("valid file");
    assert_eq!(graph.stages.len(), 2);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_text_never_panics(text in "\\PC{0,400}") {
        if let Ok(graph) = parse(&text) {
            check_accepted(&graph)?;
        }
    }

    #[test]
    fn toml_shaped_text_never_panics(
        lines in prop::collection::vec(
            prop_oneof![
                Just("[[stage]]".to_owned()),
                "(name|command|rate_hz|heap_reserve_mib|restart|max_restarts|health_timeout_ms|startup_timeout_ms|restart_delay_ms|args|env|domain|stop_timeout_ms|bogus) = (\"[a-z/ ]{0,8}\"|-?[0-9]{1,12}|-?[0-9]{1,3}\\.[0-9]{1,3}|nan|inf|-inf|true|\\[\\]|\\{\\})",
            ],
            0..16,
        )
    ) {
        if let Ok(graph) = parse(&lines.join("\n")) {
            check_accepted(&graph)?;
        }
    }

    #[test]
    fn mutated_valid_files_never_panic(
        edits in prop::collection::vec((any::<prop::sample::Index>(), 0u8..3, any::<char>()), 1..6)
    ) {
        let mut text: Vec<char> = VALID.chars().collect();
        for (at, kind, c) in edits {
            if text.is_empty() {
                break;
            }
            let i = at.index(text.len());
            match kind {
                0 => text[i] = c,
                1 => {
                    text.remove(i);
                }
                _ => text.insert(i, c),
            }
        }
        let text: String = text.into_iter().collect();
        if let Ok(graph) = parse(&text) {
            check_accepted(&graph)?;
        }
    }

    #[test]
    fn out_of_range_numbers_are_refused_by_key(
        key in prop::sample::select(vec!["rate_hz", "health_timeout_ms"]),
        value in prop_oneof![
            Just("0".to_owned()),
            Just("nan".to_owned()),
            Just("inf".to_owned()),
            Just("-inf".to_owned()),
            (-1_000_000i64..=0).prop_map(|v| v.to_string()),
            Just("1e300".to_owned()),
        ],
    ) {
        let text = format!("[[stage]]\nname = \"a\"\ncommand = \"/bin/sh\"\n{key} = {value}\n");
        let error = parse(&text).expect_err("out of range must be refused");
        let message = error.to_string();
        prop_assert!(message.contains(key), "{} does not name {}", message, key);
    }
}
