//! The crate layering of docs/architecture.md, checked against the manifests: every
//! workspace crate depends only on the workspace crates its row allows, and nothing on
//! the robot's side reaches the simulator, even through another crate.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// What each crate may use (normal dependencies), as docs/architecture.md's table says.
const ALLOWED: &[(&str, &[&str])] = &[
    ("cgfm-core", &[]),
    ("cgfm-embed", &[]),
    ("cgfm-wire", &["cgfm-core"]),
    ("cgfm-bus", &["cgfm-wire"]),
    ("cgfm-stage", &["cgfm-bus", "cgfm-wire", "cgfm-embed"]),
    ("cgfm-launch", &["cgfm-bus", "cgfm-wire"]),
    ("cgfm-perception", &["cgfm-core", "cgfm-embed"]),
    ("cgfm-picture", &["cgfm-core"]),
    ("cgfm-agent", &["cgfm-core", "cgfm-embed"]),
    ("cgfm-reason", &["cgfm-core", "cgfm-agent", "cgfm-picture"]),
    (
        "cgfm-stages",
        &[
            "cgfm-wire",
            "cgfm-stage",
            "cgfm-core",
            "cgfm-agent",
            "cgfm-embed",
            "cgfm-perception",
            "cgfm-picture",
        ],
    ),
    ("cgfm-sim", &["cgfm-core", "cgfm-picture"]),
    ("cgfm-scene-import", &["cgfm-sim"]),
    (
        "cgfm-eval",
        &[
            "cgfm-core",
            "cgfm-embed",
            "cgfm-agent",
            "cgfm-sim",
            "cgfm-picture",
        ],
    ),
    (
        "cgfm-sim-stage",
        &[
            "cgfm-core",
            "cgfm-wire",
            "cgfm-stage",
            "cgfm-stages",
            "cgfm-agent",
            "cgfm-eval",
            "cgfm-sim",
            "cgfm-picture",
            "cgfm-embed",
            "cgfm-perception",
        ],
    ),
    (
        "cgfm-graph-stages",
        &[
            "cgfm-agent",
            "cgfm-core",
            "cgfm-embed",
            "cgfm-reason",
            "cgfm-stage",
            "cgfm-stages",
        ],
    ),
    (
        "cgfm-perception-stage",
        &[
            "cgfm-perception",
            "cgfm-stage",
            "cgfm-stages",
            "cgfm-sim-stage",
            "cgfm-wire",
        ],
    ),
    ("cgfm-frame-source", &["cgfm-stage"]),
    ("cgfm-frame-sink", &["cgfm-stage"]),
    ("cgfm-bridge", &["cgfm-core", "cgfm-wire", "cgfm-stage"]),
    ("cgfm-record", &["cgfm-core", "cgfm-wire", "cgfm-stage"]),
    (
        "cgfm-view",
        &["cgfm-core", "cgfm-wire", "cgfm-stage", "cgfm-record"],
    ),
    ("cgfm-py", &["cgfm-wire"]),
];

/// Crates that may use anything (the CLI and the process tests).
const ANYTHING: &[&str] = &["cgfm", "cgfm-system-tests"];

/// The robot's side: neither they nor what they use may reach these, and their own
/// tests may not either (`cargo tree -p cgfm-stages -i cgfm-sim` must find nothing).
const ROBOT: &[&str] = &[
    "cgfm-reason",
    "cgfm-agent",
    "cgfm-stages",
    "cgfm-graph-stages",
    "cgfm-core",
    "cgfm-wire",
    "cgfm-bus",
    "cgfm-stage",
    "cgfm-launch",
    "cgfm-perception",
    "cgfm-embed",
    "cgfm-picture",
    "cgfm-bridge",
    "cgfm-record",
    "cgfm-view",
    "cgfm-py",
];
const SIMULATOR: &[&str] = &["cgfm-sim", "cgfm-eval", "cgfm-sim-stage"];

struct Manifest {
    normal: BTreeSet<String>,
    dev: BTreeSet<String>,
}

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

fn cgfm_keys(table: Option<&toml::Value>) -> BTreeSet<String> {
    table
        .and_then(toml::Value::as_table)
        .map(|t| {
            t.keys()
                .filter(|k| k.starts_with("cgfm"))
                .cloned()
                .collect()
        })
        .unwrap_or_default()
}

/// The parsed `Cargo.toml` of every member under `crates/` and `bin/`.
fn member_manifests() -> Vec<toml::Value> {
    let root = workspace_root();
    let mut out = Vec::new();
    for folder in ["crates", "bin"] {
        for entry in std::fs::read_dir(root.join(folder)).expect("member folder") {
            let path = entry.expect("entry").path().join("Cargo.toml");
            let Ok(text) = std::fs::read_to_string(&path) else {
                continue;
            };
            out.push(toml::from_str(&text).expect("valid manifest"));
        }
    }
    out
}

/// Every member's workspace dependencies, by package name (the system tests' own too).
fn manifests() -> BTreeMap<String, Manifest> {
    let tests =
        std::fs::read_to_string(workspace_root().join("tests/Cargo.toml")).expect("manifest");
    let tests: toml::Value = toml::from_str(&tests).expect("valid manifest");
    std::iter::once(tests)
        .chain(member_manifests())
        .map(|value| {
            let name = value["package"]["name"]
                .as_str()
                .expect("package name")
                .to_owned();
            let manifest = Manifest {
                normal: cgfm_keys(value.get("dependencies")),
                dev: cgfm_keys(value.get("dev-dependencies")),
            };
            (name, manifest)
        })
        .collect()
}

#[test]
fn every_crate_uses_only_what_its_layer_allows() {
    let manifests = manifests();
    let allowed: BTreeMap<&str, &[&str]> = ALLOWED.iter().copied().collect();
    for (name, manifest) in &manifests {
        if ANYTHING.contains(&name.as_str()) {
            continue;
        }
        let Some(row) = allowed.get(name.as_str()) else {
            panic!("{name} has no row in docs/architecture.md's table (and ALLOWED here)");
        };
        let extra: Vec<&String> = manifest
            .normal
            .iter()
            .filter(|d| !row.contains(&d.as_str()))
            .collect();
        assert!(
            extra.is_empty(),
            "{name} depends on {extra:?}, which its layer does not allow"
        );
    }
    for name in allowed.keys() {
        assert!(manifests.contains_key(*name), "{name} is not a member");
    }
}

#[test]
fn nothing_on_the_robots_side_reaches_the_simulator() {
    let manifests = manifests();
    for &robot in ROBOT {
        let own = &manifests[robot];
        // What the crate and its tests use, and everything that uses in turn.
        let mut reached: BTreeSet<String> = own.normal.union(&own.dev).cloned().collect();
        let mut todo: Vec<String> = reached.iter().cloned().collect();
        while let Some(next) = todo.pop() {
            for dep in manifests
                .get(&next)
                .map(|m| &m.normal)
                .into_iter()
                .flatten()
            {
                if reached.insert(dep.clone()) {
                    todo.push(dep.clone());
                }
            }
        }
        let bad: Vec<&&str> = SIMULATOR.iter().filter(|s| reached.contains(**s)).collect();
        assert!(bad.is_empty(), "{robot} reaches {bad:?}");
    }
}

#[test]
fn only_the_bridge_uses_zenoh() {
    let users: Vec<String> = member_manifests()
        .iter()
        .filter(|value| {
            ["dependencies", "dev-dependencies"]
                .iter()
                .any(|section| value.get(section).and_then(|t| t.get("zenoh")).is_some())
        })
        .map(|value| value["package"]["name"].as_str().unwrap_or("?").to_owned())
        .collect();
    assert_eq!(users, ["cgfm-bridge"]);
}

/// The package of every binary a member declares (`[[bin]] name`).
fn binary_packages() -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    for value in member_manifests() {
        let package = value["package"]["name"].as_str().expect("package name");
        for bin in value
            .get("bin")
            .and_then(toml::Value::as_array)
            .into_iter()
            .flatten()
        {
            if let Some(name) = bin.get("name").and_then(toml::Value::as_str) {
                out.insert(name.to_owned(), package.to_owned());
            }
        }
    }
    out
}

/// `scripts/demo.sh` builds only some packages (the tests build all): every stage of the
/// demo's graph must come from one of them, or a fresh clone's demo cannot start it.
#[test]
fn the_demo_script_builds_every_stage_of_the_demo_graph() {
    let root = workspace_root();
    let script = std::fs::read_to_string(root.join("scripts/demo.sh")).expect("demo.sh");
    let build = script
        .lines()
        .find(|l| l.trim_start().starts_with("cargo build"))
        .expect("demo.sh builds with cargo");
    let words: Vec<&str> = build.split_whitespace().collect();
    let built: BTreeSet<&str> = words
        .windows(2)
        .filter(|w| w[0] == "-p")
        .map(|w| w[1])
        .collect();
    let graph: toml::Value = toml::from_str(
        &std::fs::read_to_string(root.join("config/sim.toml")).expect("config/sim.toml"),
    )
    .expect("valid graph");
    let packages = binary_packages();
    let stages = graph["stage"].as_array().expect("stages");
    assert!(stages.len() >= 6, "the demo graph's stages");
    for stage in stages {
        let command = stage["command"].as_str().expect("command");
        let package = packages
            .get(command)
            .unwrap_or_else(|| panic!("no member declares the binary {command}"));
        assert!(
            built.contains(package.as_str()),
            "config/sim.toml runs {command} (package {package}), which demo.sh does not build: {build}"
        );
    }
}

/// Every proc macro this workspace builds on Linux is in the root manifest's
/// `[profile.dev.package]` at `opt-level = 0` (the table says why), and every crate named
/// there at 0 is still in the build: a dependency update that brings a new proc macro
/// shows here, not as a slower CI.
#[test]
fn proc_macros_are_built_unoptimised() {
    let root = workspace_root();
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let output = std::process::Command::new(cargo)
        .args(["metadata", "--offline", "--format-version", "1"])
        .args(["--filter-platform", "x86_64-unknown-linux-gnu"])
        .arg("--manifest-path")
        .arg(root.join("Cargo.toml"))
        .output()
        .expect("running cargo metadata");
    assert!(
        output.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    let metadata: serde_json::Value =
        serde_json::from_slice(&output.stdout).expect("cargo metadata's JSON");
    let built: BTreeSet<&str> = metadata["resolve"]["nodes"]
        .as_array()
        .expect("resolve nodes")
        .iter()
        .filter_map(|n| n["id"].as_str())
        .collect();
    let packages = metadata["packages"].as_array().expect("packages");
    let in_build: Vec<&serde_json::Value> = packages
        .iter()
        .filter(|p| p["id"].as_str().is_some_and(|id| built.contains(id)))
        .collect();
    let names: BTreeSet<&str> = in_build.iter().filter_map(|p| p["name"].as_str()).collect();
    let proc_macros: BTreeSet<&str> = in_build
        .iter()
        .filter(|p| {
            p["targets"].as_array().is_some_and(|targets| {
                targets.iter().any(|t| {
                    t["kind"]
                        .as_array()
                        .is_some_and(|k| k.iter().any(|k| k == "proc-macro"))
                })
            })
        })
        .filter_map(|p| p["name"].as_str())
        .collect();
    assert!(proc_macros.contains("serde_derive"), "{proc_macros:?}");

    let manifest: toml::Value = toml::from_str(
        &std::fs::read_to_string(root.join("Cargo.toml")).expect("the root Cargo.toml"),
    )
    .expect("the root Cargo.toml parses");
    let table = manifest["profile"]["dev"]["package"]
        .as_table()
        .expect("[profile.dev.package]");
    let unoptimised: BTreeSet<&str> = table
        .iter()
        .filter(|(_, v)| v.get("opt-level").and_then(toml::Value::as_integer) == Some(0))
        .map(|(k, _)| k.as_str())
        .collect();
    let missing: Vec<&&str> = proc_macros.difference(&unoptimised).collect();
    assert!(
        missing.is_empty(),
        "proc macros built optimised (add them to [profile.dev.package] in Cargo.toml with opt-level = 0): {missing:?}"
    );
    let stale: Vec<&&str> = unoptimised.difference(&names).collect();
    assert!(
        stale.is_empty(),
        "[profile.dev.package] names crates no longer in the build: {stale:?}"
    );
}
