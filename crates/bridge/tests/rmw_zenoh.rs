//! The bridge in the `rmw_zenoh` key format over a real Zenoh TCP link on 127.0.0.1
//! (multicast scouting off): a peer sees the node's and topics' liveliness tokens as
//! `ros2 topic list` would, receives `cmd_vel` on `<domain>/<topic>/<type>/<hash>` with
//! rmw_zenoh's attachment, and sends a goal the bridge publishes.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use cgfm_bridge::ros2::{self, Twist};
use cgfm_bridge::{BridgeConfig, BridgeStage};
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::map::OccupancyGrid;
use cgfm_wire::nav::{ACTION, Action, NavAction};
use cgfm_wire::sensor::RgbdFrame;
use cgfm_wire::task::{Goal, GoalSpec};
use cgfm_wire::{Channel, encode};
use zenoh::Wait;

const TWIST_KEY: &str = "3/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/\
                         RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a";
const GOAL_KEY: &str = "3/robot1/goal/std_msgs::msg::dds_::String_/\
                        RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18";

/// A sample's payload and attachment.
type Received = (Vec<u8>, Option<Vec<u8>>);

#[derive(Default)]
struct Recorder {
    goals: Vec<Goal>,
}

impl Outbox for Recorder {
    fn frame(&mut self, _write: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), StageError> {
        Ok(())
    }
    fn grid(&mut self, _write: &mut dyn FnMut(&mut OccupancyGrid)) -> Result<(), StageError> {
        Ok(())
    }
    fn bytes(&mut self, _channel: Channel, bytes: &[u8]) -> Result<(), StageError> {
        self.goals.push(cgfm_wire::decode::<Goal>(bytes).unwrap());
        Ok(())
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn rmw_zenoh_keys_liveliness_tokens_and_attachments() {
    let port = free_port();
    let config = BridgeConfig::parse(&format!(
        r#"robot = "r1"
listen = ["tcp/127.0.0.1:{port}"]
ros2_key_format = "rmw_zenoh"
ros2_domain_id = 3
ros2_namespace = "robot1"
[[ros2_out]]
channel = "nav/action"
topic = "cmd_vel"
[[ros2_in]]
channel = "task/goal"
topic = "goal"
"#
    ))
    .unwrap();
    assert_eq!(config.ros2_out[0].key, TWIST_KEY);
    let mut bridge = BridgeStage::open(config).unwrap();

    let peer = zenoh::open(
        zenoh::Config::from_json5(&format!(
            r#"{{ mode: "peer", connect: {{ endpoints: ["tcp/127.0.0.1:{port}"] }},
                 scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }} }}"#
        ))
        .unwrap(),
    )
    .wait()
    .unwrap();

    // The ROS graph as rmw_zenoh's graph cache builds it: a liveliness query.
    let started = Instant::now();
    let tokens = loop {
        let replies = peer.liveliness().get("@ros2_lv/3/**").wait().unwrap();
        let mut tokens = Vec::new();
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                tokens.push(sample.key_expr().as_str().to_owned());
            }
        }
        if tokens.len() >= 3 || started.elapsed() > Duration::from_secs(10) {
            break tokens;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let find = |kind: &str| {
        tokens
            .iter()
            .find(|t| t.split('/').nth(5) == Some(kind))
            .unwrap_or_else(|| panic!("no {kind} token in {tokens:?}"))
            .clone()
    };
    let node = find("NN");
    assert!(node.ends_with("/NN/%/%robot1/cgfm_bridge"), "{node}");
    let publisher = find("MP");
    assert!(
        publisher.ends_with(
            "/MP/%/%robot1/cgfm_bridge/%robot1%cmd_vel/geometry_msgs::msg::dds_::Twist_/\
             RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a/1:2:1,10:,:,:,,"
        ),
        "{publisher}"
    );
    let subscription = find("MS");
    assert!(
        subscription.contains("/%robot1%goal/std_msgs::msg::dds_::String_/RIHS01_df668c74"),
        "{subscription}"
    );
    assert_eq!(
        node.split('/').nth(2),
        publisher.split('/').nth(2),
        "one session id"
    );

    // cmd_vel on the rmw_zenoh data key, with the 33-byte attachment.
    let received: Arc<Mutex<Vec<Received>>> = Arc::default();
    let sink = Arc::clone(&received);
    let _subscriber = peer
        .declare_subscriber(TWIST_KEY)
        .callback(move |sample| {
            sink.lock().unwrap().push((
                sample.payload().to_bytes().into_owned(),
                sample.attachment().map(|a| a.to_bytes().into_owned()),
            ));
        })
        .wait()
        .unwrap();
    let goal_publisher = peer.declare_publisher(GOAL_KEY).wait().unwrap();
    let action = encode(&NavAction {
        seq: 1,
        frame_seq: 1,
        action: Action::MoveForward,
    })
    .unwrap();
    let mut out = Recorder::default();
    let started = Instant::now();
    while (received.lock().unwrap().is_empty() || out.goals.is_empty())
        && started.elapsed() < Duration::from_secs(10)
    {
        bridge
            .handle(
                Input::Message {
                    channel: ACTION,
                    bytes: &action,
                },
                &mut out,
            )
            .unwrap();
        goal_publisher
            .put(ros2::encode_string("find the sofa"))
            .wait()
            .unwrap();
        bridge.tick(Duration::ZERO, &mut out).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    let received = received.lock().unwrap();
    let (payload, attachment) = received.first().expect("no cmd_vel on the rmw_zenoh key");
    assert_eq!(Twist::decode(payload).unwrap().linear[0], 0.25);
    let attachment = attachment
        .as_ref()
        .expect("rmw_zenoh samples carry an attachment");
    assert_eq!(attachment.len(), 33);
    // Samples put before the subscription reached the bridge are not seen: the first
    // one seen may have any sequence number, the next ones count up by one.
    let sequence = |a: &[u8]| i64::from_le_bytes(a[..8].try_into().unwrap());
    assert!(sequence(attachment) >= 1);
    for pair in received.windows(2) {
        let (a, b) = (pair[0].1.as_ref().unwrap(), pair[1].1.as_ref().unwrap());
        assert_eq!(sequence(b), sequence(a) + 1);
        assert_eq!(a[16..], b[16..], "one GID per publisher");
    }
    assert_eq!(attachment[16], 16, "GID length");
    assert_eq!(
        out.goals.first().map(|g| &g.spec),
        Some(&GoalSpec::Language("find the sofa".into()))
    );
}
