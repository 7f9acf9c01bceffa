//! A graph whose stage gives up ends at once and says why; a launcher started by another
//! cgfm command goes with it (docs/drills.md, "Failing loudly").
//!
//! - `cgfm launch --for 60` of a graph whose `broken` stage exits 1 at once ends within 1 s
//!   of the stage giving up (the launcher log's timestamp of "gave up" against the exit),
//!   non-zero, quoting the stage's last stderr line.
//! - `cgfm demo` of the same graph ends non-zero in seconds, not after its 30-minute
//!   timeout, and its error quotes the same line.
//! - SIGTERM to `cgfm demo` and SIGKILL to `cgfm soak`: their launcher and its stages are
//!   gone within 1 s, and the launcher stopped them cleanly (no node of the domain left).

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use cgfm_launch::LineTail;
use cgfm_system_tests::{Scratch, binary, sink_stage, source_stage, unique_domain, wait_until};
use nix::sys::signal::{Signal, kill, killpg};
use nix::unistd::Pid;

const LAST_WORDS: &str = "broken: no models directory found under /nowhere; run scripts/setup.sh";

/// The example source and a stage that writes [`LAST_WORDS`] to stderr and exits 1, given
/// up after 2 quick restarts.
fn broken_graph(scratch: &Scratch) -> std::path::PathBuf {
    let broken = format!(
        "[[stage]]\nname = \"broken\"\ncommand = \"sh\"\nargs = [\"-c\", \"echo starting >&2; echo '{LAST_WORDS}' >&2; exit 1\"]\nmax_restarts = 2\nrestart_delay_ms = 50\n"
    );
    scratch.write("broken.toml", &format!("{}{broken}", source_stage("")))
}

/// A process in its own group, SIGKILLed with the whole group on drop, so a failing test
/// leaves nothing behind.
struct Group(Child);

impl Drop for Group {
    fn drop(&mut self) {
        let _ = killpg(Pid::from_raw(self.0.id() as i32), Signal::SIGKILL);
        let _ = self.0.wait();
    }
}

fn spawn_group(command: &mut Command, log: &Path) -> Group {
    let log = std::fs::File::create(log).expect("log file");
    Group(
        command
            .stdin(Stdio::null())
            .stdout(log.try_clone().expect("log file"))
            .stderr(log)
            .process_group(0)
            .spawn()
            .expect("spawn"),
    )
}

fn wait_exit(
    child: &mut Child,
    timeout: Duration,
    log: &Path,
) -> (std::process::ExitStatus, SystemTime) {
    let started = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            return (status, SystemTime::now());
        }
        assert!(
            started.elapsed() < timeout,
            "still running after {timeout:?}:\n{}",
            std::fs::read_to_string(log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The log's lines without colour codes.
fn clean_lines(log: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(log).expect("log");
    let tail = LineTail::new(100_000);
    for line in text.lines() {
        tail.push(line);
    }
    tail.lines()
}

/// Seconds since the epoch of a tracing line's leading RFC 3339 UTC timestamp
/// (`2026-12-18T15:40:01.123456Z …`).
fn timestamp_s(line: &str) -> Option<f64> {
    let stamp = line.split_whitespace().next()?.strip_suffix('Z')?;
    let (date, time) = stamp.split_once('T')?;
    let mut ymd = date.split('-').map(|p| p.parse::<i64>());
    let (y, m, d) = (ymd.next()?.ok()?, ymd.next()?.ok()?, ymd.next()?.ok()?);
    let mut hms = time.split(':');
    let (h, min) = (
        hms.next()?.parse::<f64>().ok()?,
        hms.next()?.parse::<f64>().ok()?,
    );
    let s = hms.next()?.parse::<f64>().ok()?;
    // Days since the epoch of a proleptic Gregorian date (Howard Hinnant's days_from_civil).
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * ((m + 9) % 12) + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    Some(days as f64 * 86_400.0 + h * 3600.0 + min * 60.0 + s)
}

#[test]
fn a_stage_that_gives_up_ends_a_for_run_within_1_s_quoting_its_stderr() {
    let domain = unique_domain("give-up");
    let scratch = Scratch::new(&domain);
    let graph = broken_graph(&scratch);
    let log = scratch.path("launcher.log");
    let started = Instant::now();
    let mut launcher = spawn_group(
        Command::new(binary("cgfm"))
            .arg("launch")
            .arg(&graph)
            .args(["--domain", &domain, "--for", "60"])
            .env("CGFM_LOG", "info")
            .env("NO_COLOR", "1"),
        &log,
    );
    let (status, ended) = wait_exit(&mut launcher.0, Duration::from_secs(30), &log);
    eprintln!(
        "launcher ended after {:.2} s: {status}",
        started.elapsed().as_secs_f64()
    );
    let lines = clean_lines(&log);
    let text = lines.join("\n");
    assert!(
        !status.success(),
        "a failed stage must fail the run:\n{text}"
    );
    let gave_up = lines
        .iter()
        .find(|l| l.contains("gave up"))
        .unwrap_or_else(|| panic!("no `gave up` line:\n{text}"));
    let gave_up_s = timestamp_s(gave_up).unwrap_or_else(|| panic!("no timestamp: {gave_up}"));
    let ended_s = ended
        .duration_since(UNIX_EPOCH)
        .expect("clock")
        .as_secs_f64();
    let after_ms = (ended_s - gave_up_s) * 1e3;
    eprintln!("the launcher exited {after_ms:.0} ms after the stage gave up");
    assert!(
        (0.0..1000.0).contains(&after_ms),
        "exited {after_ms:.0} ms after `{gave_up}`"
    );
    // The closing error names the stage, why it is down and what it last said.
    let error = lines
        .iter()
        .position(|l| l.starts_with("error:"))
        .unwrap_or_else(|| panic!("no closing error:\n{text}"));
    let closing = lines[error..].join("\n");
    assert!(closing.contains("`broken`"), "{closing}");
    assert!(closing.contains("gave up after 2 restarts"), "{closing}");
    assert!(
        closing.contains(&format!("broken: {LAST_WORDS}")),
        "{closing}"
    );
    // Every other stage was stopped on the way out.
    assert!(
        cgfm_bus::list_nodes(&domain).expect("nodes").is_empty(),
        "nodes left after the run"
    );
}

#[test]
fn a_plain_launch_keeps_running_without_the_failed_stage() {
    let domain = unique_domain("give-up-plain");
    let scratch = Scratch::new(&domain);
    let graph = broken_graph(&scratch);
    let log = scratch.path("launcher.log");
    let mut launcher = spawn_group(
        Command::new(binary("cgfm"))
            .arg("launch")
            .arg(&graph)
            .args(["--domain", &domain]),
        &log,
    );
    let status = wait_until(Duration::from_secs(20), "broken failed", || {
        let output = Command::new(binary("cgfm"))
            .args(["ctl", "--domain", &domain, "status", "--json"])
            .output()
            .ok()?;
        let value: serde_json::Value = serde_json::from_slice(&output.stdout).ok()?;
        let stages = value["stages"].as_array()?.clone();
        (stages[1]["state"] == "failed").then_some(stages)
    });
    // `ctl status --json` quotes the failed stage's last stderr lines.
    let last = status[1]["last_stderr"].as_array().expect("last_stderr");
    assert_eq!(
        last.last().and_then(|l| l.as_str()),
        Some(LAST_WORDS),
        "{status:?}"
    );
    std::thread::sleep(Duration::from_millis(500));
    assert!(
        launcher.0.try_wait().expect("wait").is_none(),
        "without --for or --exit-on-failure the rest of the graph keeps running"
    );
}

#[test]
fn demo_ends_in_seconds_when_a_stage_gives_up() {
    let domain = unique_domain("demo-give-up");
    let scratch = Scratch::new(&domain);
    let graph = broken_graph(&scratch);
    let log = scratch.path("demo.log");
    let started = Instant::now();
    let mut demo = spawn_group(
        Command::new(binary("cgfm"))
            .arg("demo")
            .arg("--config")
            .arg(&graph)
            .arg("--out")
            .arg(scratch.path("run"))
            .env("NO_COLOR", "1"),
        &log,
    );
    let (status, _) = wait_exit(&mut demo.0, Duration::from_secs(30), &log);
    let took = started.elapsed();
    let lines = clean_lines(&log);
    let text = lines.join("\n");
    assert!(!status.success(), "{text}");
    assert!(took < Duration::from_secs(15), "took {took:?}:\n{text}");
    // demo's own error, which quotes the launcher's last lines.
    let error = lines
        .iter()
        .rposition(|l| l.starts_with("error: the launcher ended"))
        .unwrap_or_else(|| panic!("no closing error:\n{text}"));
    let closing = lines[error..].join("\n");
    assert!(closing.contains("before the episode finished"), "{closing}");
    assert!(closing.contains(LAST_WORDS), "{closing}");
}

/// Process ids whose parent is `parent` (from /proc).
fn children_of(parent: u32) -> Vec<u32> {
    let mut children = Vec::new();
    for entry in std::fs::read_dir("/proc").expect("/proc").flatten() {
        let Some(pid) = entry
            .file_name()
            .to_str()
            .and_then(|n| n.parse::<u32>().ok())
        else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        if ppid == Some(parent) {
            children.push(pid);
        }
    }
    children
}

/// Gone, or a zombie nobody reaped yet: either way not running.
fn process_ended(pid: u32) -> bool {
    if kill(Pid::from_raw(pid as i32), None).is_err() {
        return true;
    }
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| {
            let state = stat
                .rsplit_once(')')?
                .1
                .split_whitespace()
                .next()?
                .to_owned();
            Some(state == "Z" || state == "X")
        })
        .unwrap_or(true)
}

/// Starts `command` (a cgfm command that launches config/example.toml-like graph), waits
/// for its launcher and both stages, sends `signal` to the command and checks that
/// launcher and stages are gone within 1 s and the domain has no node left.
fn parent_dies(command: &mut Command, domain_prefix: &str, signal: Signal, scratch: &Scratch) {
    let log = scratch.path("parent.log");
    let mut parent = spawn_group(command, &log);
    let parent_pid = parent.0.id();
    let (launcher, stages) = wait_until(Duration::from_secs(30), "launcher and two stages", || {
        let launcher = *children_of(parent_pid).first()?;
        let stages = children_of(launcher);
        (stages.len() == 2).then_some((launcher, stages))
    });
    let domain = format!("{domain_prefix}-{parent_pid}");
    wait_until(Duration::from_secs(30), "both stages heartbeating", || {
        let output = Command::new(binary("cgfm"))
            .args(["ctl", "--domain", &domain, "status", "--json"])
            .output()
            .ok()?;
        let value: serde_json::Value = serde_json::from_slice(&output.stdout).ok()?;
        value["stages"]
            .as_array()?
            .iter()
            .all(|s| s["state"] == "running")
            .then_some(())
    });
    let killed = Instant::now();
    kill(Pid::from_raw(parent_pid as i32), signal).expect("signal the parent");
    parent.0.wait().expect("reap the parent");
    let mut all = stages.clone();
    all.push(launcher);
    wait_until(
        Duration::from_secs(1),
        "launcher and stages gone within 1 s",
        || all.iter().all(|&pid| process_ended(pid)).then_some(()),
    );
    eprintln!(
        "{signal:?} to {parent_pid}: launcher {launcher} and stages {stages:?} gone after {:.0} ms",
        killed.elapsed().as_secs_f64() * 1e3
    );
    // The launcher got SIGTERM and stopped its stages itself: nothing of the domain is left.
    let nodes = cgfm_bus::list_nodes(&domain).expect("nodes");
    assert!(nodes.is_empty(), "nodes left: {nodes:?}");
}

fn example_graph(scratch: &Scratch) -> std::path::PathBuf {
    let report = scratch.path("sink.json");
    scratch.write(
        "example.toml",
        &format!("{}{}", source_stage(""), sink_stage(&report, &[], "")),
    )
}

#[test]
fn sigterm_to_demo_takes_its_launcher_and_stages_along() {
    let scratch = Scratch::new(&unique_domain("demo-sigterm"));
    let graph = example_graph(&scratch);
    parent_dies(
        Command::new(binary("cgfm"))
            .arg("demo")
            .arg("--config")
            .arg(&graph)
            .arg("--out")
            .arg(scratch.path("run")),
        "demo",
        Signal::SIGTERM,
        &scratch,
    );
}

#[test]
fn sigkill_to_soak_takes_its_launcher_and_stages_along() {
    let scratch = Scratch::new(&unique_domain("soak-sigkill"));
    let graph = example_graph(&scratch);
    parent_dies(
        Command::new(binary("cgfm"))
            .args(["soak", "--duration-s", "60", "--sample-every-s", "1"])
            .arg("--config")
            .arg(&graph)
            .arg("--out")
            .arg(scratch.path("run")),
        "soak",
        Signal::SIGKILL,
        &scratch,
    );
}
