//! Request-response across two real processes: round trips of small and multi-MiB
//! responses, a client with no server, a server that declines, and a server SIGKILLed
//! while the client waits for its answer.
//!
//! The server is this test binary itself, re-run with environment variables that make the
//! ignored `server_process` test serve (or hold requests unanswered) until it is killed.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::io::{BufRead, BufReader};
use std::ops::ControlFlow;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

use cgfm_bus::{Bus, BusError, MAX_REQUEST_RESPONSE_BYTES, Wake, event_loop};

const DOMAIN_VAR: &str = "CGFM_BUS_TEST_SERVER_DOMAIN";
const MODE_VAR: &str = "CGFM_BUS_TEST_SERVER_MODE";
const SERVICE: &str = "test/pattern";

/// A request asks for `len` bytes of the pattern seeded by `seed`.
fn request_bytes(len: u64, seed: u8) -> Vec<u8> {
    let mut bytes = len.to_le_bytes().to_vec();
    bytes.push(seed);
    bytes
}

fn pattern(len: usize, seed: u8) -> Vec<u8> {
    (0..len)
        .map(|i| {
            (i as u64)
                .wrapping_mul(31)
                .wrapping_add(seed as u64 + (i >> 12) as u64) as u8
        })
        .collect()
}

/// The server's answer: the pattern asked for, or `None` (declined) for a malformed request.
fn answer(request: &[u8]) -> Option<Vec<u8>> {
    let (len, rest) = request.split_first_chunk::<8>()?;
    let [seed] = rest else { return None };
    Some(pattern(u64::from_le_bytes(*len) as usize, *seed))
}

#[test]
#[ignore = "the server half of the request-response tests; run by them"]
fn server_process() {
    let (Ok(domain), Ok(mode)) = (std::env::var(DOMAIN_VAR), std::env::var(MODE_VAR)) else {
        return;
    };
    let bus = Bus::open(&domain, "server").expect("server node");
    let server = bus.request_server(SERVICE).expect("server");
    println!("ready");
    event_loop(&[&server], &[Duration::from_secs(30)], |wake| match wake {
        Wake::Input(_) if mode == "answer" => {
            server.serve_pending(answer).expect("serve");
            ControlFlow::Continue(())
        }
        Wake::Input(_) => {
            // "hold": take the request, say so, never answer; the parent kills us.
            let mut held = 0;
            server
                .serve_pending(|_| {
                    held += 1;
                    std::thread::sleep(Duration::from_secs(30));
                    None
                })
                .expect("receive");
            ControlFlow::Continue(())
        }
        Wake::Timer(_) => ControlFlow::Break(()),
    })
    .expect("server loop");
}

/// The server process, killed on drop.
struct ServerProcess {
    child: Child,
    stdout: BufReader<ChildStdout>,
}

impl ServerProcess {
    fn start(domain: &str, mode: &str) -> Self {
        let mut child = Command::new(std::env::current_exe().expect("test binary"))
            .args([
                "--exact",
                "server_process",
                "--include-ignored",
                "--nocapture",
            ])
            .env(DOMAIN_VAR, domain)
            .env(MODE_VAR, mode)
            .stdout(Stdio::piped())
            .spawn()
            .expect("start server process");
        let mut stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
        let mut line = String::new();
        while line.trim() != "ready" {
            line.clear();
            let read = stdout.read_line(&mut line).expect("server stdout");
            assert!(read > 0, "server exited before it was ready");
        }
        ServerProcess { child, stdout }
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        self.kill();
        // Keep the pipe alive until the child is gone (it may still print).
        let _ = &self.stdout;
    }
}

fn domain(test: &str) -> String {
    format!("rr-{test}-{}", std::process::id())
}

#[test]
fn small_and_multi_mib_responses_cross_processes_intact() {
    let domain = domain("round-trip");
    let _server = ServerProcess::start(&domain, "answer");
    let bus = Bus::open(&domain, "client").expect("client node");
    let client = bus.request_client(SERVICE).expect("client");
    // Sizes grow past the first allocation and shrink again on the same ports.
    for (len, seed) in [(16, 1u8), (3 << 20, 2), (5000, 3), ((2 << 20) + 17, 4)] {
        let started = Instant::now();
        let response = client
            .request(&request_bytes(len as u64, seed), Duration::from_secs(5))
            .expect("request")
            .unwrap_or_else(|| panic!("no answer for {len} bytes"));
        println!("{len} bytes answered in {:?}", started.elapsed());
        assert_eq!(response.len(), len);
        assert!(response == pattern(len, seed), "{len} bytes corrupted");
    }
    // A malformed request is declined: the client learns at once, without its timeout.
    let started = Instant::now();
    let declined = client
        .request(b"bad", Duration::from_secs(5))
        .expect("request");
    assert_eq!(declined, None);
    println!("declined request noticed in {:?}", started.elapsed());
    assert!(
        started.elapsed() < Duration::from_secs(2),
        "{:?}",
        started.elapsed()
    );
}

#[test]
fn no_server_means_no_answer_without_waiting_past_the_timeout() {
    let domain = domain("no-server");
    let bus = Bus::open(&domain, "client").expect("client node");
    let client = bus.request_client(SERVICE).expect("client");
    let started = Instant::now();
    let answer = client
        .request(&request_bytes(8, 0), Duration::from_millis(300))
        .expect("request");
    assert_eq!(answer, None);
    assert!(
        started.elapsed() < Duration::from_millis(800),
        "{:?}",
        started.elapsed()
    );
}

#[test]
fn oversized_requests_are_refused_before_sending() {
    let domain = domain("oversized");
    let bus = Bus::open(&domain, "client").expect("client node");
    let client = bus.request_client(SERVICE).expect("client");
    let too_big = vec![0u8; MAX_REQUEST_RESPONSE_BYTES + 1];
    let refused = client.request(&too_big, Duration::from_millis(100));
    assert!(
        matches!(refused, Err(BusError::Oversized { .. })),
        "{refused:?}"
    );
}

#[test]
fn a_server_killed_mid_request_does_not_hang_the_client() {
    let domain = domain("killed");
    let mut server = ServerProcess::start(&domain, "hold");
    let bus = Bus::open(&domain, "client").expect("client node");
    let client = bus.request_client(SERVICE).expect("client");
    let timeout = Duration::from_millis(1500);
    let started = Instant::now();
    // The server holds the request, then dies with it (iceoryx2 ports are not Send: the
    // killer is the other thread).
    let killer = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(300));
        server.kill();
    });
    let answer = client.request(&request_bytes(1 << 20, 9), timeout);
    killer.join().expect("killer thread");
    let waited = started.elapsed();
    println!("client gave up {waited:?} after sending (server killed at 300 ms)");
    assert_eq!(answer.expect("request"), None);
    assert!(waited >= Duration::from_millis(300), "{waited:?}");
    assert!(waited < timeout + Duration::from_millis(500), "{waited:?}");

    // A new server in the same domain (the dead one's resources removed on open) answers.
    let _respawned = ServerProcess::start(&domain, "answer");
    let response = client
        .request(&request_bytes(64, 5), Duration::from_secs(5))
        .expect("request")
        .expect("answer from the respawned server");
    assert_eq!(response, pattern(64, 5));
}
