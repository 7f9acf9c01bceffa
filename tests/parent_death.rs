//! A SIGKILLed launcher takes its stages with it: every stage process is spawned with
//! `cgfm_bus::die_with_parent`, so the kernel kills it when the launcher dies. The next
//! launcher on the same domain removes what the dead processes left behind.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use cgfm_system_tests::{Scratch, binary, ctl_status, dead_nodes, unique_domain, wait_until};
use nix::sys::signal::{Signal, kill, killpg};
use nix::unistd::Pid;

/// A launcher in its own process group; dropping it kills the whole group, so a failing
/// test leaves no stage behind.
struct Group(Child);

impl Drop for Group {
    fn drop(&mut self) {
        let _ = killpg(Pid::from_raw(self.0.id() as i32), Signal::SIGKILL);
        let _ = self.0.wait();
    }
}

fn example_graph() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/example.toml")
}

fn launch(domain: &str, scratch: &Scratch, log_name: &str, extra: &[&str]) -> Group {
    let log = std::fs::File::create(scratch.path(log_name)).expect("launcher log");
    let child = Command::new(binary("cgfm"))
        .arg("launch")
        .arg(example_graph())
        .args(["--domain", domain])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(log.try_clone().expect("log file"))
        .stderr(log)
        .process_group(0)
        .spawn()
        .expect("start cgfm launch");
    Group(child)
}

/// Gone, or a zombie waiting for whoever adopted it to reap it: either way not running.
fn process_ended(pid: u32) -> bool {
    if kill(Pid::from_raw(pid as i32), None).is_err() {
        return true;
    }
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| {
            let after_name = stat.rsplit_once(')')?.1;
            after_name
                .split_whitespace()
                .next()
                .map(|s| s == "Z" || s == "X")
        })
        .unwrap_or(true)
}

#[test]
fn stages_die_with_a_sigkilled_launcher_and_the_next_launcher_cleans_up() {
    let domain = unique_domain("parent-death");
    let scratch = Scratch::new(&domain);
    let mut launcher = launch(&domain, &scratch, "first.log", &[]);
    let stages = wait_until(Duration::from_secs(10), "every stage running", || {
        ctl_status(&domain).filter(|s| s.len() == 2 && s.iter().all(|s| s.state == "running"))
    });
    let stage_pids: Vec<u32> = stages.iter().filter_map(|s| s.pid).collect();
    assert_eq!(stage_pids.len(), 2, "{stages:?}");

    let killed = Instant::now();
    kill(Pid::from_raw(launcher.0.id() as i32), Signal::SIGKILL).expect("kill -9 launcher");
    launcher.0.wait().expect("reap launcher");
    wait_until(
        Duration::from_secs(1),
        "every stage gone within 1 s",
        || {
            stage_pids
                .iter()
                .all(|&pid| process_ended(pid))
                .then_some(())
        },
    );
    eprintln!(
        "stages {stage_pids:?} gone {:.0} ms after kill -9 of the launcher",
        killed.elapsed().as_secs_f64() * 1e3
    );
    let stale = dead_nodes(&domain);
    eprintln!("dead nodes left by the killed processes: {stale:?}");
    assert!(
        stale.len() >= 3,
        "the launcher and both stages died without cleaning up: {stale:?}"
    );

    // A new launcher on the same domain starts despite the leftovers (socket file, dead
    // nodes) and cleans them; after its clean shutdown nothing of the domain is left.
    let mut second = launch(&domain, &scratch, "second.log", &["--for", "1.5"]);
    let exit = wait_until(
        Duration::from_secs(15),
        "the second launcher's exit",
        || second.0.try_wait().expect("wait launcher"),
    );
    assert!(
        exit.success(),
        "second launcher: {exit}\n{}",
        std::fs::read_to_string(scratch.path("second.log")).unwrap_or_default()
    );
    let left_nodes = cgfm_bus::list_nodes(&domain).expect("list nodes");
    let left_services = cgfm_bus::list_services(&domain).expect("list services");
    assert!(left_nodes.is_empty(), "nodes left: {left_nodes:?}");
    assert!(left_services.is_empty(), "services left: {left_services:?}");
}
