//! The lossless policy against a SIGKILLed reader process (iceoryx2's RetryUntilDelivered
//! trap, docs/bus.md): the writer blocks at most `max_block_ms` per message for the dead
//! reader, never indefinitely, and is back to full speed once the dead node's resources are
//! removed.
//!
//! The reader is this test binary itself, re-run with an environment variable that makes
//! the ignored `reader_process` test open a subscriber and wait to be killed.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use cgfm_bus::{Bus, BusError, NodeLiveness, list_nodes, remove_stale_resources};
use cgfm_wire::Delivery;
use cgfm_wire::launcher::{EVENTS, LauncherEvent};

const READER_DOMAIN_VAR: &str = "CGFM_BUS_TEST_READER_DOMAIN";

#[test]
#[ignore = "the reader half of lossless_writer_survives_a_killed_reader; run by it"]
fn reader_process() {
    let Ok(domain) = std::env::var(READER_DOMAIN_VAR) else {
        return;
    };
    let bus = Bus::open(&domain, "reader").expect("reader node");
    let _subscriber = bus.subscriber::<LauncherEvent>().expect("subscriber");
    println!("ready");
    // Never reads: the writer fills this reader's queue; then the parent kills us.
    std::thread::sleep(Duration::from_secs(60));
}

fn event(restarts: u32) -> LauncherEvent {
    LauncherEvent::PeerRestarted {
        stage: "x".into(),
        pid: 1,
        restarts,
    }
}

#[test]
fn lossless_writer_survives_a_killed_reader() {
    let domain = format!("bus-dead-reader-{}", std::process::id());
    let writer_bus = Bus::open(&domain, "writer").expect("writer node");
    let publisher = writer_bus.publisher::<LauncherEvent>().expect("publisher");
    let Delivery::Lossless {
        queue_len,
        max_block_ms,
    } = EVENTS.delivery
    else {
        panic!("launcher/events must be lossless");
    };

    let mut reader = Command::new(std::env::current_exe().expect("test binary"))
        .args([
            "--exact",
            "reader_process",
            "--include-ignored",
            "--nocapture",
        ])
        .env(READER_DOMAIN_VAR, &domain)
        .stdout(Stdio::null())
        .spawn()
        .expect("start reader process");
    let started = Instant::now();
    while !list_nodes(&domain)
        .expect("list")
        .iter()
        .any(|n| n.name.ends_with("/reader"))
    {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "reader never came up"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(100)); // let it finish creating its subscriber
    reader.kill().expect("kill -9 the reader");
    reader.wait().expect("reap reader");

    // The dead reader's queue fills, then each send gives up after max_block_ms.
    for restarts in 0..queue_len as u32 {
        publisher.publish(&event(restarts)).expect("queue has room");
    }
    let blocked_at = Instant::now();
    let overflow = publisher.publish(&event(999));
    let blocked = blocked_at.elapsed();
    assert!(
        matches!(overflow, Err(BusError::Undelivered { .. })),
        "{overflow:?}"
    );
    assert!(
        blocked < Duration::from_millis(max_block_ms + 500),
        "blocked {blocked:?}"
    );

    let dead: Vec<_> = list_nodes(&domain)
        .expect("list")
        .into_iter()
        .filter(|n| n.liveness == NodeLiveness::Dead)
        .collect();
    assert_eq!(dead.len(), 1, "the killed reader shows as dead: {dead:?}");
    assert_eq!(remove_stale_resources(&domain).expect("cleanup"), 1);

    let fast_at = Instant::now();
    publisher
        .publish(&event(1000))
        .expect("no reader left to block on");
    assert!(
        fast_at.elapsed() < Duration::from_millis(max_block_ms),
        "{:?}",
        fast_at.elapsed()
    );
}
