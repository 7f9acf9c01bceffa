//! Owner-only access (docs/drills.md, "Owner-only access"): another user — the attacker's
//! half runs as uid 65534 through `setpriv --reuid=65534 --regid=65534 --clear-groups` —
//! cannot connect to a launcher's control socket (its folder is 0700; and when that
//! folder is opened up on purpose, `SO_PEERCRED` still refuses the connection), cannot
//! open a bus channel of the graph to publish on it, and cannot hijack a launcher folder
//! by creating it first. The iceoryx2 folders and the global management segment are
//! owner-only once a node opened.
//!
//! Needs root (to switch uid) and setpriv; without either each test prints why it did
//! not run and passes.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::io::{BufRead, BufReader, Write};
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::net::UnixStream;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use cgfm_system_tests::{Scratch, binary, sink_stage, source_stage, unique_domain, wait_until};
use nix::sys::signal::{Signal, kill, killpg};
use nix::unistd::{Pid, geteuid};

const ATTACK_VAR: &str = "CGFM_ACCESS_ATTACK";
const ATTACKER_UID: &str = "65534";

/// Why these tests cannot run here, if they cannot.
fn cannot_run() -> Option<String> {
    if !geteuid().is_root() {
        return Some(format!(
            "not root (uid {}): cannot switch to uid {ATTACKER_UID}",
            geteuid()
        ));
    }
    let found = Command::new("setpriv")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    (!found).then(|| "setpriv is not installed (util-linux)".to_owned())
}

macro_rules! require_setpriv {
    () => {
        if let Some(reason) = cannot_run() {
            eprintln!("SKIPPED: {reason}");
            return;
        }
    };
}

/// The attacker's side: `connect:<socket>` or `publish:<domain>`; prints one line
/// `ATTACK SUCCEEDED: …` or `ATTACK REFUSED: …`.
#[test]
#[ignore = "the attacker's half of the access tests; they run it as uid 65534"]
fn attacker() {
    let Ok(attack) = std::env::var(ATTACK_VAR) else {
        return;
    };
    let outcome = match attack.split_once(':') {
        Some(("connect", socket)) => connect_and_ask(Path::new(socket)),
        Some(("publish", domain)) => publish_shutdown(domain),
        _ => Err(format!("unknown attack `{attack}`")),
    };
    match outcome {
        Ok(what) => println!("ATTACK SUCCEEDED: {what}"),
        Err(why) => println!("ATTACK REFUSED: {why}"),
    }
}

fn connect_and_ask(socket: &Path) -> Result<String, String> {
    let mut stream =
        UnixStream::connect(socket).map_err(|e| format!("connect {}: {e}", socket.display()))?;
    stream
        .set_read_timeout(Some(Duration::from_secs(5)))
        .map_err(|e| e.to_string())?;
    stream
        .write_all(b"{\"request\":\"status\"}\n")
        .map_err(|e| format!("write: {e}"))?;
    let mut line = String::new();
    BufReader::new(&stream)
        .read_line(&mut line)
        .map_err(|e| format!("read: {e}"))?;
    if line.contains("\"stages\"") {
        Ok(format!("the launcher answered: {line}"))
    } else {
        Err(format!("the launcher answered: {}", line.trim()))
    }
}

fn publish_shutdown(domain: &str) -> Result<String, String> {
    let bus = cgfm_bus::Bus::open(domain, "intruder").map_err(|e| format!("open node: {e}"))?;
    let events = bus
        .publisher::<cgfm_wire::launcher::LauncherEvent>()
        .map_err(|e| format!("open launcher/events: {e}"))?;
    events
        .publish(&cgfm_wire::launcher::LauncherEvent::Shutdown)
        .map_err(|e| format!("publish: {e}"))?;
    Ok("published Shutdown on launcher/events".to_owned())
}

/// Runs the attacker's side as uid 65534 and returns its verdict line.
fn attack(attack: &str) -> String {
    let output = Command::new("setpriv")
        .args([
            &format!("--reuid={ATTACKER_UID}"),
            &format!("--regid={ATTACKER_UID}"),
            "--clear-groups",
        ])
        .arg(std::env::current_exe().expect("test binary"))
        .args(["--exact", "attacker", "--include-ignored", "--nocapture"])
        .env(ATTACK_VAR, attack)
        .env("CGFM_LOG", "off")
        .output()
        .expect("run setpriv");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let verdict = stdout
        .lines()
        .find(|l| l.starts_with("ATTACK "))
        .map(str::to_owned);
    eprintln!("uid {ATTACKER_UID}, {attack}: {verdict:?}");
    verdict.unwrap_or_else(|| {
        panic!(
            "the attacker gave no verdict ({}):\n{stdout}\n{}",
            output.status,
            String::from_utf8_lossy(&output.stderr)
        )
    })
}

/// Runs `command` as uid 65534 (e.g. `mkdir`).
fn as_attacker(program: &str, args: &[&str]) -> Output {
    Command::new("setpriv")
        .args([
            &format!("--reuid={ATTACKER_UID}"),
            &format!("--regid={ATTACKER_UID}"),
            "--clear-groups",
            program,
        ])
        .args(args)
        .output()
        .expect("run setpriv")
}

/// A `cgfm launch` with its own XDG_RUNTIME_DIR, in its own process group (killed with it
/// on drop).
struct Graph {
    child: Child,
    domain: String,
    xdg: PathBuf,
    log: PathBuf,
}

impl Graph {
    fn start(scratch: &Scratch, domain: &str, xdg: &Path, extra: &[&str]) -> Self {
        let report = scratch.path("sink.json");
        let graph = scratch.write(
            "graph.toml",
            &format!("{}{}", source_stage(""), sink_stage(&report, &[], "")),
        );
        let log = scratch.path("launcher.log");
        let file = std::fs::File::create(&log).expect("log");
        let child = Command::new(binary("cgfm"))
            .arg("launch")
            .arg(&graph)
            .args(["--domain", domain])
            .args(extra)
            .env("XDG_RUNTIME_DIR", xdg)
            .stdin(Stdio::null())
            .stdout(file.try_clone().expect("log"))
            .stderr(file)
            .process_group(0)
            .spawn()
            .expect("cgfm launch");
        Self {
            child,
            domain: domain.to_owned(),
            xdg: xdg.to_owned(),
            log,
        }
    }

    fn ctl(&self, args: &[&str]) -> Output {
        Command::new(binary("cgfm"))
            .args(["ctl", "--domain", &self.domain])
            .args(args)
            .env("XDG_RUNTIME_DIR", &self.xdg)
            .output()
            .expect("cgfm ctl")
    }

    fn wait_running(&self) {
        wait_until(Duration::from_secs(20), "every stage running", || {
            let output = self.ctl(&["status", "--json"]);
            let value: serde_json::Value = serde_json::from_slice(&output.stdout).ok()?;
            let stages = value["stages"].as_array()?;
            (stages.len() == 2 && stages.iter().all(|s| s["state"] == "running")).then_some(())
        });
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn dir(&self) -> PathBuf {
        self.xdg.join("cgfm").join(&self.domain)
    }
}

impl Drop for Graph {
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
    }
}

fn mode(path: &Path) -> u32 {
    std::fs::symlink_metadata(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .permissions()
        .mode()
        & 0o7777
}

/// A folder anyone may enter and write, as /tmp is.
fn shared_folder(path: &Path) {
    std::fs::create_dir_all(path).expect("create");
    std::fs::set_permissions(path, PermissionsExt::from_mode(0o1777)).expect("chmod 1777");
    // The attacker must reach it from the scratch folder down.
    let mut parent = path.parent();
    while let Some(dir) = parent {
        if dir.starts_with(std::env::temp_dir().join("cgfm-tests")) {
            std::fs::set_permissions(dir, PermissionsExt::from_mode(0o755)).expect("chmod 755");
        }
        parent = dir.parent();
    }
}

#[test]
fn another_user_cannot_use_the_control_socket() {
    require_setpriv!();
    let domain = unique_domain("access-socket");
    let scratch = Scratch::new(&domain);
    let xdg = scratch.path("xdg");
    shared_folder(&xdg);
    let graph = Graph::start(&scratch, &domain, &xdg, &[]);
    graph.wait_running();
    let socket = graph.dir().join("launcher.sock");
    assert_eq!(mode(&xdg.join("cgfm")), 0o700);
    assert_eq!(mode(&graph.dir()), 0o700);
    assert_eq!(mode(&socket) & 0o777, 0o600);

    // The 0700 folder keeps the attacker from the socket.
    let verdict = attack(&format!("connect:{}", socket.display()));
    assert!(verdict.starts_with("ATTACK REFUSED"), "{verdict}");
    assert!(verdict.contains("Permission denied"), "{verdict}");

    // Opened up on purpose, the socket is reachable, and the launcher refuses the peer.
    for (path, mode) in [
        (xdg.join("cgfm"), 0o755),
        (graph.dir(), 0o755),
        (socket.clone(), 0o777),
    ] {
        std::fs::set_permissions(&path, PermissionsExt::from_mode(mode)).expect("chmod");
    }
    let verdict = attack(&format!("connect:{}", socket.display()));
    assert!(verdict.starts_with("ATTACK REFUSED"), "{verdict}");
    assert!(
        verdict.contains(&format!(
            "refused a control connection from uid {ATTACKER_UID}"
        )),
        "{verdict}"
    );
    assert!(
        graph.log_text().contains("refused a control connection"),
        "{}",
        graph.log_text()
    );
    // The owner's own `ctl` now refuses the opened-up folder too.
    let output = graph.ctl(&["status"]);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("wider than 0700"), "{stderr}");
}

#[test]
fn another_user_cannot_publish_on_the_graphs_channels() {
    require_setpriv!();
    let domain = unique_domain("access-bus");
    let scratch = Scratch::new(&domain);
    let xdg = scratch.path("xdg");
    shared_folder(&xdg);
    let graph = Graph::start(&scratch, &domain, &xdg, &[]);
    graph.wait_running();

    // A Shutdown on launcher/events would stop every stage of the graph.
    let verdict = attack(&format!("publish:{domain}"));
    assert!(verdict.starts_with("ATTACK REFUSED"), "{verdict}");
    std::thread::sleep(Duration::from_millis(500));
    let output = graph.ctl(&["status", "--json"]);
    let value: serde_json::Value = serde_json::from_slice(&output.stdout).expect("status");
    let stages = value["stages"].as_array().expect("stages");
    assert!(
        stages
            .iter()
            .all(|s| s["state"] == "running" && s["restarts"] == 0),
        "{stages:?}"
    );

    // iceoryx2's folders and its machine-wide management segment are owner-only now.
    let root = Path::new("/tmp/iceoryx2");
    for dir in [root.to_owned(), root.join("nodes"), root.join("services")] {
        if std::fs::symlink_metadata(&dir).is_ok_and(|m| m.uid() == 0) {
            assert_eq!(mode(&dir) & 0o077, 0, "{} is open to others", dir.display());
        }
    }
    let global: Vec<PathBuf> = std::fs::read_dir("/dev/shm")
        .expect("/dev/shm")
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            let name = p.file_name().unwrap_or_default().to_string_lossy();
            name.starts_with("iox2_") && name.ends_with(".global_mgmt")
        })
        .collect();
    assert!(!global.is_empty(), "no iceoryx2 global management segment");
    for file in global {
        if std::fs::symlink_metadata(&file).is_ok_and(|m| m.uid() == 0) {
            assert_eq!(
                mode(&file) & 0o077,
                0,
                "{} is open to others",
                file.display()
            );
        }
    }
}

#[test]
fn a_folder_created_first_by_another_user_is_refused() {
    require_setpriv!();
    let domain = unique_domain("access-hijack");
    let scratch = Scratch::new(&domain);

    // The attacker creates the launcher's folder in a shared runtime folder first.
    let xdg = scratch.path("xdg");
    shared_folder(&xdg);
    let base = xdg.join("cgfm");
    let made = as_attacker("mkdir", &["-m", "0777", &base.display().to_string()]);
    assert!(made.status.success(), "{made:?}");
    let mut graph = Graph::start(&scratch, &domain, &xdg, &["--for", "5"]);
    let status = wait_until(Duration::from_secs(10), "the launcher's exit", || {
        graph.child.try_wait().expect("wait")
    });
    let log = graph.log_text();
    assert!(!status.success(), "{log}");
    assert!(
        log.contains(&format!("belongs to uid {ATTACKER_UID}")),
        "{log}"
    );
    assert!(!graph.dir().exists(), "nothing was created inside it");
    // `ctl` will not talk through that folder either.
    let output = graph.ctl(&["status"]);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(
        stderr.contains(&format!("belongs to uid {ATTACKER_UID}")),
        "{stderr}"
    );
    drop(graph);

    // A folder of our own but wider than 0700 is refused as well.
    let xdg = scratch.path("xdg-wide");
    shared_folder(&xdg);
    std::fs::create_dir(xdg.join("cgfm")).expect("mkdir");
    std::fs::set_permissions(xdg.join("cgfm"), PermissionsExt::from_mode(0o755)).expect("chmod");
    let mut graph = Graph::start(&scratch, &domain, &xdg, &["--for", "5"]);
    let status = wait_until(Duration::from_secs(10), "the launcher's exit", || {
        graph.child.try_wait().expect("wait")
    });
    let log = graph.log_text();
    assert!(!status.success(), "{log}");
    assert!(
        log.contains("has permissions 0755, wider than 0700"),
        "{log}"
    );
}
