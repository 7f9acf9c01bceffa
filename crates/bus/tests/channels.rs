//! Round trips over real iceoryx2 shared memory inside one process (two nodes).

use std::ops::ControlFlow;
use std::time::{Duration, Instant};

use cgfm_bus::{Bus, BusError, LoopExit, Wake, event_loop, list_nodes};
use cgfm_wire::launcher::{EVENTS, LauncherEvent};
use cgfm_wire::sensor::RgbdFrame;
use cgfm_wire::status::Heartbeat;

fn domain(test: &str) -> String {
    format!("bus-{test}-{}", std::process::id())
}

fn write_pattern(frame: &mut RgbdFrame, seq: u64) {
    frame.header.seq = seq;
    frame.header.width = 64;
    frame.header.height = 48;
    frame.header.t_world_camera_quat_xyzw = [0.0, 0.0, 0.0, 1.0];
    for (i, byte) in frame.rgb_used_mut().iter_mut().enumerate() {
        *byte = (i as u64).wrapping_mul(seq + 7) as u8;
    }
    for (i, depth_m) in frame.depth_used_m_mut().iter_mut().enumerate() {
        *depth_m = 0.5 + (i % 97) as f32 * 0.01 + seq as f32;
    }
    frame.seal();
}

#[test]
fn frame_round_trip_is_intact_and_wakes_the_reader() {
    let domain = domain("frame");
    let source = Bus::open(&domain, "source").expect("source node");
    let sink = Bus::open(&domain, "sink").expect("sink node");
    let publisher = source.frame_publisher::<RgbdFrame>().expect("publisher");
    let subscriber = sink.frame_subscriber::<RgbdFrame>().expect("subscriber");

    let checksum = publisher
        .publish_with(|frame| {
            write_pattern(frame, 41);
            frame.header.pixel_checksum
        })
        .expect("publish");

    let mut received = None;
    let exit = event_loop(
        &[&subscriber],
        &[Duration::from_secs(2)],
        |wake| match wake {
            Wake::Input(0) => match subscriber.latest().expect("receive") {
                Some(frame) => {
                    received = Some((
                        frame.header.seq,
                        frame.header.pixel_checksum,
                        frame.validate(),
                    ));
                    ControlFlow::Break(())
                }
                None => ControlFlow::Continue(()),
            },
            _ => ControlFlow::Break(()),
        },
    )
    .expect("loop");
    assert_eq!(exit, LoopExit::Stopped);
    assert_eq!(received, Some((41, checksum, Ok(()))));

    let names: Vec<String> = list_nodes(&domain)
        .expect("list")
        .into_iter()
        .map(|n| n.name)
        .collect();
    assert!(names.contains(&format!("{domain}/sink")), "{names:?}");
}

#[test]
fn latest_only_skips_stale_frames() {
    let domain = domain("latest");
    let source = Bus::open(&domain, "source").expect("source node");
    let sink = Bus::open(&domain, "sink").expect("sink node");
    let publisher = source.frame_publisher::<RgbdFrame>().expect("publisher");
    let subscriber = sink.frame_subscriber::<RgbdFrame>().expect("subscriber");
    for seq in 1..=5 {
        publisher
            .publish_with(|frame| write_pattern(frame, seq))
            .expect("publish");
    }
    let newest = subscriber.latest().expect("receive").map(|f| f.header.seq);
    assert_eq!(newest, Some(5));
    assert!(subscriber.latest().expect("receive").is_none());
}

#[test]
fn lossless_keeps_order_and_a_stalled_reader_blocks_the_writer_only_boundedly_and_once() {
    let domain = domain("lossless");
    let launcher = Bus::open(&domain, "launcher").expect("node");
    let stage = Bus::open(&domain, "stage").expect("node");
    let publisher = launcher.publisher::<LauncherEvent>().expect("publisher");
    let subscriber = stage.subscriber::<LauncherEvent>().expect("subscriber");
    let cgfm_wire::Delivery::Lossless {
        queue_len,
        max_block_ms,
    } = EVENTS.delivery
    else {
        panic!("launcher/events must be lossless");
    };
    for restarts in 0..queue_len as u32 {
        let event = LauncherEvent::PeerRestarted {
            stage: "sink".into(),
            pid: 1,
            restarts,
        };
        publisher.publish(&event).expect("fits in the queue");
    }
    let started = Instant::now();
    let overflow = publisher.publish(&LauncherEvent::Shutdown);
    let blocked = started.elapsed();
    assert!(
        matches!(overflow, Err(BusError::Undelivered { .. })),
        "{overflow:?}"
    );
    assert!(
        blocked >= Duration::from_millis(max_block_ms),
        "{blocked:?}"
    );
    assert!(
        blocked < Duration::from_millis(max_block_ms + 500),
        "{blocked:?}"
    );
    // Given up on, the stalled reader is not waited for again during STALL_HOLD: the
    // next messages that find its queue full are dropped for it at once.
    let again_at = Instant::now();
    for _ in 0..5 {
        let overflow = publisher.publish(&LauncherEvent::Shutdown);
        assert!(
            matches!(overflow, Err(BusError::Undelivered { .. })),
            "{overflow:?}"
        );
    }
    let again = again_at.elapsed();
    assert!(
        again < Duration::from_millis(max_block_ms) && again < cgfm_bus::STALL_HOLD,
        "five sends to a stalled reader took {again:?}"
    );
    // After the hold the writer waits for it again (it may have started reading).
    std::thread::sleep(cgfm_bus::STALL_HOLD.saturating_sub(again) + Duration::from_millis(50));
    let retry_at = Instant::now();
    let overflow = publisher.publish(&LauncherEvent::Shutdown);
    assert!(
        matches!(overflow, Err(BusError::Undelivered { .. })),
        "{overflow:?}"
    );
    assert!(
        retry_at.elapsed() >= Duration::from_millis(max_block_ms),
        "{:?}",
        retry_at.elapsed()
    );

    let mut seen = Vec::new();
    subscriber
        .receive_all(|event| match event.expect("decodes") {
            LauncherEvent::PeerRestarted { restarts, .. } => seen.push(restarts),
            LauncherEvent::Shutdown => panic!("the overflowing message must not arrive"),
        })
        .expect("receive");
    assert_eq!(seen, (0..queue_len as u32).collect::<Vec<_>>());
}

#[test]
fn garbage_on_a_channel_is_a_typed_error_for_the_reader() {
    let domain = domain("garbage");
    let writer = Bus::open(&domain, "writer").expect("node");
    let reader = Bus::open(&domain, "reader").expect("node");
    let raw = writer
        .bytes_publisher(cgfm_wire::status::HEARTBEAT)
        .expect("publisher");
    let subscriber = reader.subscriber::<Heartbeat>().expect("subscriber");
    raw.publish(b"not an envelope").expect("publish");
    let mut results = Vec::new();
    subscriber
        .receive_all(|r| results.push(r))
        .expect("receive");
    assert_eq!(results.len(), 1);
    assert!(results[0].is_err(), "{results:?}");
}
