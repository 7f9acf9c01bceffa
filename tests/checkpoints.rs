//! Durable checkpoints (docs/drills.md, "Checkpoints"): the mapping stage restores an
//! intact checkpoint; a truncated, corrupt, oversized, other-version or pre-envelope one
//! is named in its log, moved aside, and mapping starts empty and stays up (no crash
//! loop). With the checkpoint's folder on a full tmpfs (a private mount namespace,
//! `unshare -m`), checkpointing is reported failing in `ctl status` while mapping keeps
//! integrating frames, and recovers once there is space again.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use cgfm_core::camera::t_world_camera;
use cgfm_core::detection::{Detection, ObservationView};
use cgfm_core::graph::{GraphConfig, SceneGraph};
use cgfm_launch::control::StageStatus;
use cgfm_stages::{Checkpointed, MAX_CHECKPOINT_BYTES, MappingCheckpoint, write_checkpoint};
use cgfm_system_tests::{
    Launcher, Scratch, binary, downstream_stages_toml, stage_toml, unique_domain, wait_until,
};
use nalgebra::{Point3, Vector3};
use nix::sys::signal::{Signal, kill, killpg};
use nix::unistd::Pid;

/// A checkpoint holding `nodes` scene-graph nodes (chairs a metre apart).
fn checkpoint_with_nodes(nodes: usize) -> MappingCheckpoint {
    let mut graph = SceneGraph::new();
    let detections: Vec<Detection> = (0..nodes)
        .map(|i| Detection {
            category: "chair".into(),
            attributes: vec![],
            score: 0.9,
            centroid_world: Point3::new(i as f64 * 3.0, 0.0, 0.5),
            extent_world_m: Vector3::new(0.5, 0.5, 0.5),
            feature: vec![],
            view: ObservationView {
                frame_seq: 1,
                t_world_camera: t_world_camera(0.0, 0.0, 0.0, 1.2),
                bbox_px: [0, 0, 10, 10],
                quality: 1.0,
                crop: None,
            },
        })
        .collect();
    graph.integrate(&GraphConfig::default(), 1, &detections);
    assert_eq!(graph.node_count(), nodes);
    MappingCheckpoint {
        episode_id: Some("checkpoint-test".into()),
        last_batch: None,
        verdicts_through: None,
        graph,
        grid: None,
    }
}

fn mapping_stage(checkpoint: &Path) -> String {
    stage_toml(
        "mapping",
        &binary("cgfm-mapping"),
        &format!(r#""--checkpoint", "{}""#, checkpoint.display()),
        20,
        "on-failure",
    )
}

fn gauge(stage: &StageStatus, name: &str) -> Option<f64> {
    stage.metrics.gauge(name)
}

#[test]
fn an_unusable_checkpoint_is_named_and_mapping_starts_empty() {
    const NODES: usize = 4;
    let domain = unique_domain("checkpoints");
    let scratch = Scratch::new(&domain);
    let path = scratch.path("mapping-checkpoint.bin");
    write_checkpoint(&path, &checkpoint_with_nodes(NODES)).expect("write");
    let good = std::fs::read(&path).expect("read");
    let mut corrupt = good.clone();
    corrupt[20] ^= 0x01;
    let mut other_version = good[..good.len() - 4].to_vec();
    other_version[6..8].copy_from_slice(&(MappingCheckpoint::VERSION + 1).to_le_bytes());
    let crc = crc32(&other_version);
    other_version.extend_from_slice(&crc.to_le_bytes());
    let pre_envelope =
        bincode::serde::encode_to_vec(checkpoint_with_nodes(NODES), bincode::config::standard())
            .expect("bincode");
    let other = format!(
        "version {}, this build reads version",
        MappingCheckpoint::VERSION + 1
    );
    let cases: [(&str, Option<Vec<u8>>, &str); 6] = [
        ("intact", Some(good.clone()), "restored the scene graph"),
        (
            "truncated",
            Some(good[..good.len() - 9].to_vec()),
            "truncated",
        ),
        ("corrupt", Some(corrupt), "corrupt (CRC-32"),
        ("other-version", Some(other_version), other.as_str()),
        ("oversized", None, "more than the limit"),
        ("pre-envelope", Some(pre_envelope), "not a cgfm checkpoint"),
    ];
    for (case, bytes, logged) in cases {
        let run = scratch.path(case);
        std::fs::create_dir_all(&run).expect("dir");
        let checkpoint = run.join("mapping-checkpoint.bin");
        match &bytes {
            Some(bytes) => std::fs::write(&checkpoint, bytes).expect("write"),
            None => std::fs::File::create(&checkpoint)
                .and_then(|f| f.set_len(MAX_CHECKPOINT_BYTES + 1))
                .expect("sparse file"),
        }
        let graph = scratch.write(&format!("{case}.toml"), &mapping_stage(&checkpoint));
        let launcher = Launcher::start(&graph, &format!("{domain}-{case}"), &[]);
        let stages = launcher.wait_for(Duration::from_secs(20), "mapping's gauges", |s| {
            gauge(&s[0], "checkpoint_rejected").is_some()
        });
        // Still the same process a while later: no crash loop.
        std::thread::sleep(Duration::from_millis(1500));
        let later = launcher.stage("mapping");
        let log = launcher.log_text();
        assert_eq!(
            (later.state.as_str(), later.restarts, later.pid),
            ("running", 0, stages[0].pid),
            "{case}: {later:?}\n{log}"
        );
        assert!(
            log.contains(logged),
            "{case}: `{logged}` not in the log:\n{log}"
        );
        let nodes = gauge(&later, "graph_nodes");
        let rejected = gauge(&later, "checkpoint_rejected");
        let aside = run.join("mapping-checkpoint.bin.rejected");
        if case == "intact" {
            assert_eq!((nodes, rejected), (Some(NODES as f64), Some(0.0)), "{case}");
            assert!(!aside.exists());
        } else {
            assert_eq!((nodes, rejected), (Some(0.0), Some(1.0)), "{case}: {log}");
            assert!(
                log.contains("starting with an empty graph"),
                "{case}: {log}"
            );
            assert!(aside.exists(), "{case}: the bad file was moved aside");
        }
        eprintln!("{case}: ok");
    }
}

/// CRC-32 (IEEE), bit by bit: the test's own, not the code under test's.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in bytes {
        crc ^= u32::from(byte);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// Why `unshare -m` with a tmpfs cannot run here, if it cannot.
fn no_private_mounts() -> Option<String> {
    let probe = std::env::temp_dir().join(format!("cgfm-unshare-probe-{}", std::process::id()));
    std::fs::create_dir_all(&probe).ok()?;
    let output = Command::new("unshare")
        .args(["-m", "--propagation", "private", "sh", "-c"])
        .arg("mount -t tmpfs -o size=64k tmpfs \"$1\"")
        .args(["sh", &probe.display().to_string()])
        .output();
    let _ = std::fs::remove_dir(&probe);
    match output {
        Ok(o) if o.status.success() => None,
        Ok(o) => Some(format!(
            "unshare -m + mount tmpfs failed: {}",
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Err(e) => Some(format!("unshare is not available: {e}")),
    }
}

/// A launcher inside its own mount namespace, killed with its process group on drop.
struct Namespaced {
    child: Child,
    domain: String,
    log: PathBuf,
}

impl Namespaced {
    fn status(&self) -> Option<Vec<StageStatus>> {
        let output = Command::new(binary("cgfm"))
            .args(["ctl", "--domain", &self.domain, "status", "--json"])
            .output()
            .ok()?;
        let value: serde_json::Value = serde_json::from_slice(&output.stdout).ok()?;
        serde_json::from_value(value["stages"].clone()).ok()
    }

    fn mapping(&self) -> Option<StageStatus> {
        self.status()?.into_iter().find(|s| s.name == "mapping")
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Runs `sh -c script` inside the launcher's mount namespace.
    fn in_namespace(&self, script: &str) -> std::process::Output {
        Command::new("nsenter")
            .args(["-t", &self.child.id().to_string(), "-m", "sh", "-c", script])
            .output()
            .expect("nsenter")
    }
}

impl Drop for Namespaced {
    fn drop(&mut self) {
        let pid = Pid::from_raw(self.child.id() as i32);
        let _ = kill(pid, Signal::SIGTERM);
        let started = Instant::now();
        while started.elapsed() < Duration::from_secs(5)
            && matches!(self.child.try_wait(), Ok(None))
        {
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = killpg(pid, Signal::SIGKILL);
        let _ = self.child.wait();
        let _ = cgfm_bus::remove_stale_resources(&self.domain);
        if std::thread::panicking() {
            eprintln!("--- launcher log ---\n{}", self.log_text());
        }
    }
}

#[test]
fn a_full_disk_is_reported_and_mapping_keeps_running() {
    if let Some(reason) = no_private_mounts() {
        eprintln!("SKIPPED: {reason}");
        return;
    }
    let domain = unique_domain("checkpoint-enospc");
    let scratch = Scratch::new(&domain);
    let full = scratch.path("full");
    std::fs::create_dir_all(&full).expect("dir");
    let checkpoint = full.join("mapping-checkpoint.bin");
    let mut graph = stage_toml(
        "sim",
        &binary("cgfm-sim-stage"),
        &format!(
            // Long enough that frames still come after the disk has space again.
            r#""--seed", "1", "--min-subtasks", "8", "--max-subtasks", "8", "--max-steps", "500", "--result", "{}""#,
            scratch.path("result.json").display()
        ),
        20,
        "on-failure",
    );
    graph.push_str(&mapping_stage(&checkpoint));
    graph.push_str(&downstream_stages_toml());
    let graph = scratch.write("graph.toml", &graph);
    let log = scratch.path("launcher.log");
    let file = std::fs::File::create(&log).expect("log");
    // A 16 MiB tmpfs over `full`, filled to the last byte, seen only by the launcher and
    // its stages.
    let script = r#"mount -t tmpfs -o size=16m tmpfs "$1" || exit 97
dd if=/dev/zero of="$1/filler" bs=4k >/dev/null 2>&1
exec "$2" launch "$3" --domain "$4""#;
    let child = Command::new("unshare")
        .args(["-m", "--propagation", "private", "sh", "-c", script, "sh"])
        .arg(&full)
        .arg(binary("cgfm"))
        .arg(&graph)
        .arg(&domain)
        .stdin(Stdio::null())
        .stdout(file.try_clone().expect("log"))
        .stderr(file)
        .process_group(0)
        .spawn()
        .expect("unshare");
    let launcher = Namespaced {
        child,
        domain: domain.clone(),
        log,
    };
    let mapping = wait_until(Duration::from_secs(90), "failed checkpoints", || {
        let mapping = launcher.mapping()?;
        (gauge(&mapping, "checkpoint_failures")? >= 3.0 && gauge(&mapping, "delta_seq")? >= 3.0)
            .then_some(mapping)
    });
    let text = launcher.log_text();
    assert_eq!(
        gauge(&mapping, "checkpoint_failing"),
        Some(1.0),
        "{mapping:?}"
    );
    assert_eq!(
        (mapping.state.as_str(), mapping.restarts),
        ("running", 0),
        "mapping keeps running: {mapping:?}\n{text}"
    );
    assert!(text.contains("No space left on device"), "{text}");
    let table = Command::new(binary("cgfm"))
        .args(["ctl", "--domain", &domain, "status"])
        .output()
        .expect("ctl status");
    let table = String::from_utf8_lossy(&table.stdout);
    assert!(
        table.contains("mapping: checkpointing is failing"),
        "{table}"
    );
    // Frames keep coming through mapping while it cannot checkpoint.
    let seq = gauge(&mapping, "delta_seq").unwrap_or(0.0);
    wait_until(Duration::from_secs(60), "more frames integrated", || {
        (gauge(&launcher.mapping()?, "delta_seq")? > seq + 2.0).then_some(())
    });

    // Space again: the next write succeeds and the gauge clears.
    let freed = launcher.in_namespace(&format!("rm {}/filler", full.display()));
    assert!(freed.status.success(), "{freed:?}");
    let mapping = wait_until(Duration::from_secs(60), "checkpointing again", || {
        let mapping = launcher.mapping()?;
        (gauge(&mapping, "checkpoint_failing")? == 0.0).then_some(mapping)
    });
    assert_eq!(mapping.restarts, 0, "{mapping:?}");
    // The size of what was written is reported (the graph's distance to the limit).
    let bytes = gauge(&mapping, "checkpoint_bytes").unwrap_or(0.0);
    assert!(
        bytes > 0.0 && bytes <= cgfm_stages::MAX_CHECKPOINT_BYTES as f64,
        "checkpoint_bytes {bytes}: {mapping:?}"
    );
    let copy = launcher.in_namespace(&format!("cat {}", checkpoint.display()));
    assert!(copy.status.success(), "{copy:?}");
    let copied = scratch.path("copied.bin");
    std::fs::write(&copied, &copy.stdout).expect("write copy");
    let restored = MappingCheckpoint::read(&copied)
        .expect("a whole checkpoint")
        .expect("present");
    eprintln!(
        "checkpoint after recovery: {} nodes, {} bytes",
        restored.graph.node_count(),
        copy.stdout.len()
    );
}
