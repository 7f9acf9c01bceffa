//! The bridge over a real Zenoh TCP link on 127.0.0.1 (multicast scouting off), driven
//! in-process through an in-memory outbox: what crosses arrives byte for byte, bad
//! input is refused and counted and never published, gaps are reported, and the
//! snapshot service crosses as a Zenoh query.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use cgfm_bridge::link::Attachment;
use cgfm_bridge::{BridgeConfig, BridgeCounters, BridgeStage};
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::graph::{GraphSnapshot, SNAPSHOT_SERVICE, SnapshotRequest};
use cgfm_wire::map::OccupancyGrid;
use cgfm_wire::nav::{Action, NavAction};
use cgfm_wire::sensor::RgbdFrame;
use cgfm_wire::{Channel, Message, encode};
use zenoh::Wait;

/// A port nobody listens on right now (bound and released).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Records what the bridge publishes; answers snapshot requests with `snapshot`.
#[derive(Default)]
struct Recorder {
    messages: Vec<(&'static str, Vec<u8>)>,
    grids: usize,
    snapshot: Option<Vec<u8>>,
}

impl Outbox for Recorder {
    fn frame(&mut self, _write: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), StageError> {
        Ok(())
    }
    fn grid(&mut self, _write: &mut dyn FnMut(&mut OccupancyGrid)) -> Result<(), StageError> {
        self.grids += 1;
        Ok(())
    }
    fn bytes(&mut self, channel: Channel, bytes: &[u8]) -> Result<(), StageError> {
        self.messages.push((channel.name, bytes.to_vec()));
        Ok(())
    }
    fn request(
        &mut self,
        service: &str,
        request: &[u8],
        _timeout: Duration,
    ) -> Result<Option<Vec<u8>>, StageError> {
        assert_eq!(service, SNAPSHOT_SERVICE);
        cgfm_wire::decode::<SnapshotRequest>(request).unwrap();
        Ok(self.snapshot.clone())
    }
}

fn action(seq: u64) -> Vec<u8> {
    encode(&NavAction {
        seq,
        frame_seq: seq,
        action: Action::TurnLeft,
    })
    .unwrap()
}

fn test_peer(port: u16) -> zenoh::Session {
    let config = zenoh::Config::from_json5(&format!(
        r#"{{ mode: "peer", connect: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},
             scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }} }}"#
    ))
    .unwrap();
    zenoh::open(config).wait().unwrap()
}

/// Drains `bridge` until `done` holds for its counters (or 10 s pass).
fn drain_until(
    bridge: &mut BridgeStage,
    out: &mut Recorder,
    what: &str,
    done: impl Fn(&BridgeCounters, &Recorder) -> bool,
) {
    let started = Instant::now();
    loop {
        bridge.tick(Duration::ZERO, out).unwrap();
        if done(&bridge.counters(), out) {
            return;
        }
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "timed out waiting for {what}: {:?}",
            bridge.counters()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn bad_input_from_the_link_is_refused_counted_and_never_published() {
    let port = free_port();
    let config = BridgeConfig::parse(&format!(
        r#"robot = "r1"
listen = ["tcp/127.0.0.1:{port}"]
[[in]]
channel = "nav/action"
[[in]]
channel = "map/occupancy"
"#
    ))
    .unwrap();
    let mut bridge = BridgeStage::open(config).unwrap();
    assert_eq!(
        bridge.outputs().iter().map(|c| c.name).collect::<Vec<_>>(),
        ["nav/action", "map/occupancy"]
    );
    let mut out = Recorder::default();

    let peer = test_peer(port);
    let publisher = peer.declare_publisher("cgfm/r1/nav/action").wait().unwrap();
    let grids = peer
        .declare_publisher("cgfm/r1/map/occupancy")
        .wait()
        .unwrap();
    let started = Instant::now();
    while !publisher.matching_status().wait().unwrap().matching() {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "bridge never matched"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    while !grids.matching_status().wait().unwrap().matching() {
        std::thread::sleep(Duration::from_millis(10));
    }

    let epoch = 77;
    let envelope = cgfm_bridge::channels::Payload::Envelope {
        schema_id: NavAction::SCHEMA_ID,
        version: NavAction::VERSION,
    };
    let put = |payload: Vec<u8>, attachment: Option<Vec<u8>>| {
        let builder = publisher.put(payload);
        match attachment {
            Some(a) => builder.attachment(a).wait().unwrap(),
            None => builder.wait().unwrap(),
        }
    };
    let att = |seq| Some(Attachment::new(envelope, epoch, seq).encode().to_vec());

    let good_0 = action(0);
    put(good_0.clone(), att(0));
    // An envelope of another version of the same schema.
    let mut wrong_version = action(1);
    wrong_version[6..8].copy_from_slice(&(NavAction::VERSION + 1).to_le_bytes());
    put(wrong_version, att(1));
    // Truncated bytes.
    put(action(2)[..9].to_vec(), att(2));
    // Another message type on this key.
    put(
        encode(&SnapshotRequest { requester_pid: 1 }).unwrap(),
        att(3),
    );
    // No bridge attachment, a garbage one, one claiming a grid payload.
    put(action(9), None);
    put(action(9), Some(vec![1, 2, 3]));
    put(
        action(9),
        Some(
            Attachment::new(cgfm_bridge::channels::Payload::Grid, epoch, 9)
                .encode()
                .to_vec(),
        ),
    );
    // A grid whose size lies about its cells.
    let mut lying_grid = b"CGFG".to_vec();
    lying_grid.extend_from_slice(&[0u8; 16]);
    for v in [0.0f64, 0.0, 0.05] {
        lying_grid.extend_from_slice(&v.to_le_bytes());
    }
    lying_grid.extend_from_slice(&10u32.to_le_bytes());
    lying_grid.extend_from_slice(&10u32.to_le_bytes());
    lying_grid.extend_from_slice(&[1u8; 20]);
    grids
        .put(lying_grid)
        .attachment(
            Attachment::new(cgfm_bridge::channels::Payload::Grid, epoch, 0)
                .encode()
                .to_vec(),
        )
        .wait()
        .unwrap();

    // The bridge keeps going: good messages after the bad ones still cross, a gap of
    // two (5 and 6 never sent) is reported, a duplicate is dropped as stale.
    let good_4 = action(4);
    put(good_4.clone(), att(4));
    let good_7 = action(7);
    put(good_7.clone(), att(7));
    put(good_7.clone(), att(7));

    drain_until(&mut bridge, &mut out, "every sample handled", |c, _| {
        c.published + c.refused + c.stale >= 11
    });
    let c = bridge.counters();
    assert_eq!(
        out.messages,
        vec![
            ("nav/action", good_0),
            ("nav/action", good_4),
            ("nav/action", good_7)
        ],
        "only the good envelopes, byte for byte, in order"
    );
    assert_eq!(out.grids, 0, "the lying grid was not published");
    assert_eq!(c.published, 3);
    assert_eq!(c.refused, 7, "{c:?}");
    assert_eq!(c.gaps, 2, "{c:?}");
    assert_eq!(c.stale, 1, "{c:?}");
    assert_eq!(c.dropped, 0, "{c:?}");
}

fn snapshot_bytes() -> Vec<u8> {
    encode(&GraphSnapshot {
        seq: 41,
        frame_seq: Some(40),
        episode_id: Some("e".into()),
        graph: Default::default(),
    })
    .unwrap()
}

#[test]
fn two_bridges_carry_a_channel_and_the_snapshot_service() {
    let port = free_port();
    // Host A has the planner's output and mapping's snapshot service ...
    let a = BridgeConfig::parse(&format!(
        r#"robot = "r2"
listen = ["tcp/127.0.0.1:{port}"]
[[out]]
channel = "nav/action"
[[service_out]]
service = "graph/snapshot"
"#
    ))
    .unwrap();
    // ... host B reads the channel and asks for snapshots.
    let b = BridgeConfig::parse(&format!(
        r#"robot = "r2"
connect = ["tcp/127.0.0.1:{port}"]
[[in]]
channel = "nav/action"
[[service_in]]
service = "graph/snapshot"
"#
    ))
    .unwrap();
    let mut bridge_a = BridgeStage::open(a).unwrap();
    let mut bridge_b = BridgeStage::open(b).unwrap();
    assert_eq!(bridge_a.clients(), [SNAPSHOT_SERVICE]);
    assert_eq!(bridge_b.services(), [SNAPSHOT_SERVICE]);

    // A drains (answers queries) on its own thread, as its stage loop would.
    let stop = Arc::new(AtomicBool::new(false));
    let a_out = Arc::new(Mutex::new(Recorder {
        snapshot: Some(snapshot_bytes()),
        ..Recorder::default()
    }));
    let (sent_tx, sent_rx) = std::sync::mpsc::channel::<Vec<u8>>();
    let a_thread = {
        let stop = Arc::clone(&stop);
        let a_out = Arc::clone(&a_out);
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                let mut out = a_out.lock().unwrap();
                while let Ok(bytes) = sent_rx.try_recv() {
                    bridge_a
                        .handle(
                            Input::Message {
                                channel: cgfm_wire::nav::ACTION,
                                bytes: &bytes,
                            },
                            &mut *out,
                        )
                        .unwrap();
                }
                bridge_a.tick(Duration::ZERO, &mut *out).unwrap();
                drop(out);
                std::thread::sleep(Duration::from_millis(2));
            }
            bridge_a.counters()
        })
    };

    // Until the link is up the answer is "none"; then the snapshot crosses unchanged.
    let request = encode(&SnapshotRequest { requester_pid: 7 }).unwrap();
    let started = Instant::now();
    let answer = loop {
        match bridge_b.serve(SNAPSHOT_SERVICE, &request) {
            Ok(answer) => break answer,
            Err(StageError::BadInput { .. }) => {
                assert!(
                    started.elapsed() < Duration::from_secs(15),
                    "no snapshot answer"
                );
            }
            Err(other) => panic!("{other}"),
        }
    };
    let first_answer = started.elapsed();
    assert_eq!(answer, snapshot_bytes());
    // A request that is not a SnapshotRequest is declined without asking anyone.
    assert!(matches!(
        bridge_b.serve(SNAPSHOT_SERVICE, &action(0)),
        Err(StageError::BadInput { .. })
    ));

    let mut out_b = Recorder::default();
    let sent: Vec<Vec<u8>> = (0..50).map(action).collect();
    let sending = Instant::now();
    for bytes in &sent {
        sent_tx.send(bytes.clone()).unwrap();
    }
    drain_until(&mut bridge_b, &mut out_b, "50 actions", |c, _| {
        c.published >= 50
    });
    // For the record only (debug build, loaded machine); nothing is asserted on time.
    eprintln!(
        "50 actions across the link in {:?}; first snapshot answer {first_answer:?} after opening",
        sending.elapsed()
    );
    stop.store(true, Ordering::Relaxed);
    let counters_a = a_thread.join().unwrap();
    let received: Vec<Vec<u8>> = out_b.messages.iter().map(|(_, b)| b.clone()).collect();
    assert_eq!(received, sent, "every action, unchanged, in order");
    let c = bridge_b.counters();
    assert_eq!((c.gaps, c.refused, c.stale), (0, 0, 0), "{c:?}");
    assert_eq!(c.requests_forwarded, 1);
    assert_eq!(counters_a.sent, 50);
    assert!(counters_a.queries_answered >= 1, "{counters_a:?}");
}
