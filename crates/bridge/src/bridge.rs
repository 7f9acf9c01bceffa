//! The bridge as a [`Stage`]: local channels listed under `out` are its inputs (put on
//! Zenoh as they arrive), channels under `in` its outputs (arrivals from Zenoh are
//! checked and published on every tick), and the snapshot service crosses as a Zenoh
//! query.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::Duration;

use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::Channel;
use cgfm_wire::task::{GOAL, Goal};
use zenoh::Wait;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::query::{Query, Queryable};
use zenoh::sample::Sample;

use crate::channels::{Carried, Payload};
use crate::config::{BridgeConfig, RosKeyFormat, RosRoute, Route, ServiceRoute};
use crate::inbound::{FromRos, RosInbound};
use crate::link::{
    Arrival, Attachment, Refusal, SeqTracker, check_envelope, decode_frame, decode_grid,
    encode_frame, encode_grid,
};
use crate::outbound::RosOutbound;
use crate::rmw::{self, EntityKind, RmwNode};
use crate::ros2;

/// Arrivals waiting for the next tick; a lossless route blocks Zenoh's delivery thread
/// when it is full (backpressure), a latest-only one drops and counts.
const QUEUE_LEN: usize = 1024;
/// How long the bridge waits for the local service when answering a Zenoh query.
const LOCAL_SERVICE_TIMEOUT: Duration = Duration::from_millis(2000);
/// How long a local request waits for an answer from across the link; below the
/// replicas' own 3 s so that their request does not time out first.
const REMOTE_QUERY_TIMEOUT: Duration = Duration::from_millis(2500);

/// What the bridge has done, for the heartbeat's gauges and for tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct BridgeCounters {
    /// Samples put on Zenoh.
    pub sent: u64,
    /// Arrivals published on the local bus.
    pub published: u64,
    /// Arrivals refused (bad attachment, wrong schema or version, truncated or lying
    /// bytes); never published.
    pub refused: u64,
    /// Lossless messages missing in a route's sequence (lost across the link).
    pub gaps: u64,
    /// Latest-only samples skipped: missing in the sequence, superseded by a newer one
    /// before the tick, or dropped because the queue was full.
    pub dropped: u64,
    /// Arrivals older than one already published (duplicates); dropped.
    pub stale: u64,
    /// Zenoh queries answered from the local service.
    pub queries_answered: u64,
    /// Local requests answered from across the link.
    pub requests_forwarded: u64,
    /// Queries or requests that got no (valid) answer.
    pub unanswered: u64,
    /// Colour or depth images from ROS 2 that became no frame: no partner within the
    /// pairing tolerance, or no CameraInfo / Odometry yet, or a CameraInfo of another size.
    pub unpaired: u64,
}

enum Arrived {
    Sample {
        route: usize,
        payload: Vec<u8>,
        attachment: Option<Vec<u8>>,
    },
    Query {
        service: usize,
        query: Query,
    },
    Ros {
        route: usize,
        payload: Vec<u8>,
    },
}

/// A ROS 2 publisher; under `rmw_zenoh` every sample carries its sequence number and GID.
struct RosPort {
    route: RosRoute,
    publisher: Publisher<'static>,
    rmw_gid: Option<[u8; 16]>,
    next_seq: i64,
}

struct OutPort {
    carried: Carried,
    key: String,
    publisher: Publisher<'static>,
    next_seq: u64,
}

/// The bridge stage. Dropping it closes the Zenoh session.
pub struct BridgeStage {
    session: zenoh::Session,
    epoch: u64,
    out: Vec<OutPort>,
    in_: Vec<Route>,
    trackers: Vec<SeqTracker>,
    service_out: Vec<ServiceRoute>,
    service_in: Vec<ServiceRoute>,
    arrivals: Receiver<Arrived>,
    _subscribers: Vec<Subscriber<()>>,
    _queryables: Vec<Queryable<()>>,
    ros_out: Vec<RosPort>,
    /// rmw_zenoh's liveliness tokens of the bridge's node and its topics (none under
    /// `ros2dds`); dropping them withdraws the node from the ROS graph.
    _ros_tokens: Vec<zenoh::liveliness::LivelinessToken>,
    ros_in: Vec<RosRoute>,
    ros_outbound: RosOutbound,
    ros_inbound: RosInbound,
    queue_drops: Arc<AtomicU64>,
    counters: BridgeCounters,
}

fn failed(what: impl std::fmt::Display, error: impl std::fmt::Display) -> StageError {
    StageError::Failed {
        stage: "bridge".into(),
        reason: format!("{what}: {error}"),
    }
}

/// An express publisher on `key`: blocking for a lossless channel (backpressure, never a
/// silent loss), dropping for a latest-only one.
fn declare_publisher(
    session: &zenoh::Session,
    key: &str,
    carried: Carried,
    what: &str,
) -> Result<Publisher<'static>, StageError> {
    let congestion = if carried.lossless() {
        CongestionControl::Block
    } else {
        CongestionControl::Drop
    };
    session
        .declare_publisher(key.to_owned())
        .congestion_control(congestion)
        .express(true)
        .wait()
        .map_err(|e| failed(format!("declaring {what} `{key}`"), e))
}

/// ROS time: the wall clock, as ROS 2 stamps messages outside simulation.
fn wall_clock_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// A number that differs between two runs of a bridge (pid and wall clock): a receiver
/// that sees a new epoch knows the sender restarted and its sequence started over.
fn new_epoch() -> u64 {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    nanos ^ (u64::from(std::process::id()) << 40)
}

impl BridgeStage {
    /// Opens the Zenoh session (peer mode, the configured endpoints, no multicast
    /// scouting) and declares every publisher, subscriber and queryable.
    pub fn open(config: BridgeConfig) -> Result<Self, StageError> {
        let zenoh_config = zenoh::Config::from_json5(&config.zenoh_json5())
            .map_err(|e| failed("zenoh configuration", e))?;
        let session = zenoh::open(zenoh_config).wait().map_err(|e| {
            failed(
                format!(
                    "opening the Zenoh session (listen {:?}, connect {:?})",
                    config.listen, config.connect
                ),
                e,
            )
        })?;
        let (sender, arrivals) = sync_channel(QUEUE_LEN);
        let queue_drops = Arc::new(AtomicU64::new(0));

        let mut out = Vec::new();
        for route in &config.out {
            let publisher = declare_publisher(&session, &route.key, route.carried, "publisher")?;
            out.push(OutPort {
                carried: route.carried,
                key: route.key.clone(),
                publisher,
                next_seq: 0,
            });
        }

        let mut subscribers = Vec::new();
        for (index, route) in config.in_.iter().enumerate() {
            let sender: SyncSender<Arrived> = sender.clone();
            let lossless = route.carried.lossless();
            let drops = Arc::clone(&queue_drops);
            let subscriber = session
                .declare_subscriber(route.key.clone())
                .callback(move |sample: Sample| {
                    let arrived = Arrived::Sample {
                        route: index,
                        payload: sample.payload().to_bytes().into_owned(),
                        attachment: sample.attachment().map(|a| a.to_bytes().into_owned()),
                    };
                    if lossless {
                        // Blocks Zenoh's delivery until the tick drains: backpressure.
                        let _ = sender.send(arrived);
                    } else if let Err(TrySendError::Full(_)) = sender.try_send(arrived) {
                        drops.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .wait()
                .map_err(|e| failed(format!("declaring subscriber `{}`", route.key), e))?;
            subscribers.push(subscriber);
        }

        let mut queryables = Vec::new();
        for (index, service) in config.service_out.iter().enumerate() {
            let sender = sender.clone();
            let queryable = session
                .declare_queryable(service.key.clone())
                .callback(move |query: Query| {
                    let _ = sender.send(Arrived::Query {
                        service: index,
                        query,
                    });
                })
                .wait()
                .map_err(|e| failed(format!("declaring queryable `{}`", service.key), e))?;
            queryables.push(queryable);
        }

        let rmw_node = match &config.ros2_key_format {
            RosKeyFormat::Ros2Dds => None,
            RosKeyFormat::RmwZenoh { domain_id, node } => Some(RmwNode {
                domain_id: *domain_id,
                zid: session.zid().to_string(),
                node_id: 0,
                namespace: config.ros2_namespace.clone(),
                name: node.clone(),
            }),
        };
        let mut token_keys: Vec<String> = rmw_node.iter().map(RmwNode::node_token).collect();
        let mut ros_out = Vec::new();
        for route in &config.ros2_out {
            let publisher =
                declare_publisher(&session, &route.key, route.carried, "ROS 2 publisher")?;
            let token = rmw_node.as_ref().and_then(|node| {
                let id = token_keys.len() as u32;
                node.entity_token(
                    id,
                    EntityKind::Publisher,
                    &route.topic,
                    route.message.type_name(),
                )
            });
            let rmw_gid = token.as_deref().map(rmw::gid);
            token_keys.extend(token);
            ros_out.push(RosPort {
                route: route.clone(),
                publisher,
                rmw_gid,
                next_seq: 1,
            });
        }
        if let Some(node) = &rmw_node {
            for route in &config.ros2_in {
                let id = token_keys.len() as u32;
                token_keys.extend(node.entity_token(
                    id,
                    EntityKind::Subscription,
                    &route.topic,
                    route.message.type_name(),
                ));
            }
        }
        let mut ros_tokens = Vec::new();
        for key in token_keys {
            let token = session
                .liveliness()
                .declare_token(key.clone())
                .wait()
                .map_err(|e| failed(format!("declaring liveliness token `{key}`"), e))?;
            ros_tokens.push(token);
        }
        for (index, route) in config.ros2_in.iter().enumerate() {
            let sender = sender.clone();
            let subscriber = session
                .declare_subscriber(route.key.clone())
                .callback(move |sample: Sample| {
                    let _ = sender.send(Arrived::Ros {
                        route: index,
                        payload: sample.payload().to_bytes().into_owned(),
                    });
                })
                .wait()
                .map_err(|e| failed(format!("declaring ROS 2 subscriber `{}`", route.key), e))?;
            subscribers.push(subscriber);
        }

        tracing::info!(
            robot = %config.robot,
            listen = ?config.listen,
            connect = ?config.connect,
            outbound = config.out.len(),
            inbound = config.in_.len(),
            "bridge session open (multicast scouting off)"
        );
        Ok(Self {
            session,
            epoch: new_epoch(),
            trackers: vec![SeqTracker::default(); config.in_.len()],
            out,
            in_: config.in_,
            service_out: config.service_out,
            service_in: config.service_in,
            arrivals,
            _subscribers: subscribers,
            _queryables: queryables,
            ros_out,
            _ros_tokens: ros_tokens,
            ros_in: config.ros2_in,
            ros_outbound: RosOutbound::new(config.ros2_action_period_s),
            ros_inbound: RosInbound::new(config.ros2_pair_tolerance_s, config.ros2_camera_mount),
            queue_drops,
            counters: BridgeCounters::default(),
        })
    }

    pub fn counters(&self) -> BridgeCounters {
        let mut counters = self.counters;
        counters.dropped += self.queue_drops.load(Ordering::Relaxed);
        counters.unpaired = self.ros_inbound.unpaired();
        counters
    }

    /// Puts one local input on Zenoh as ROS 2 messages, for every `ros2_out` route it
    /// feeds. Bytes that do not translate are refused (counted), as bad input.
    fn send_ros(&mut self, input: &Input<'_>) -> Result<(), StageError> {
        let stamp = ros2::Stamp::from_ns(wall_clock_ns());
        for port in &mut self.ros_out {
            let route = &port.route;
            let cdr = match self.ros_outbound.translate(route.message, input, stamp) {
                Ok(Some(cdr)) => cdr,
                Ok(None) => continue,
                Err(refusal) => {
                    self.counters.refused += 1;
                    tracing::warn!(key = %route.key, "not sent to ROS 2: {refusal}");
                    continue;
                }
            };
            let mut put = port.publisher.put(cdr);
            if let Some(gid) = &port.rmw_gid {
                let attachment = rmw::attachment(port.next_seq, stamp.ns_saturating() as i64, gid);
                port.next_seq += 1;
                put = put.attachment(attachment.to_vec());
            }
            put.wait()
                .map_err(|e| failed(format!("putting on `{}`", route.key), e))?;
            self.counters.sent += 1;
        }
        Ok(())
    }

    /// One ROS 2 message from Zenoh, translated and published here; bad input is
    /// refused and counted.
    fn deliver_ros(
        &mut self,
        route: usize,
        payload: &[u8],
        out: &mut dyn Outbox,
    ) -> Result<(), StageError> {
        let Some(route) = self.ros_in.get(route).cloned() else {
            return Ok(());
        };
        let now_ns = cgfm_stage::monotonic_now_ns();
        match self.ros_inbound.translate(route.message, payload, now_ns) {
            Ok(FromRos::Goal(goal)) => {
                let bytes = cgfm_wire::encode(&goal).map_err(|e| failed("encoding a goal", e))?;
                out.bytes(route.carried.channel, &bytes)?;
                self.counters.published += 1;
            }
            Ok(FromRos::Frame(frame)) => {
                out.message(&frame.odometry)?;
                let n = frame.depth_m.len();
                out.frame(&mut |f| {
                    f.header = frame.header;
                    f.rgb[..3 * n].copy_from_slice(&frame.rgb);
                    f.depth_m[..n].copy_from_slice(&frame.depth_m);
                    f.seal();
                })?;
                self.counters.published += 1;
            }
            Ok(FromRos::Nothing) => {}
            Err(refusal) => {
                self.counters.refused += 1;
                tracing::warn!(
                    key = %route.key,
                    ros_type = route.message.type_name(),
                    "refused from ROS 2: {refusal}"
                );
            }
        }
        Ok(())
    }

    /// Puts one payload of an `out` route on Zenoh.
    fn send(&mut self, channel: Channel, payload: Vec<u8>) -> Result<(), StageError> {
        let Some(port) = self.out.iter_mut().find(|p| p.carried.channel == channel) else {
            return Ok(());
        };
        let attachment = Attachment::new(port.carried.payload, self.epoch, port.next_seq);
        port.next_seq += 1;
        port.publisher
            .put(payload)
            .attachment(attachment.encode().to_vec())
            .wait()
            .map_err(|e| failed(format!("putting on `{}`", port.key), e))?;
        self.counters.sent += 1;
        Ok(())
    }

    fn refuse(&mut self, key: &str, refusal: &Refusal) {
        self.counters.refused += 1;
        tracing::warn!(key, "refused from the Zenoh link: {refusal}");
    }

    /// Checks one arrival and publishes it on the local bus.
    fn deliver(
        &mut self,
        route: usize,
        payload: &[u8],
        attachment: Option<&[u8]>,
        out: &mut dyn Outbox,
    ) -> Result<(), StageError> {
        let Some(Route { carried, key }) = self.in_.get(route).cloned() else {
            return Ok(());
        };
        let attachment = match attachment
            .ok_or(Refusal::NoAttachment)
            .and_then(Attachment::decode)
            .and_then(|a| a.expect_kind(carried.payload).map(|()| a))
        {
            Ok(attachment) => attachment,
            Err(refusal) => {
                self.refuse(&key, &refusal);
                return Ok(());
            }
        };
        // The sequence is the sender's: a refused payload below still used its number.
        match self.trackers[route].observe(&attachment) {
            Arrival::InOrder => {}
            Arrival::NewEpoch => tracing::info!(key, "the remote bridge restarted"),
            Arrival::Stale => {
                self.counters.stale += 1;
                return Ok(());
            }
            Arrival::Gap { missing } if carried.lossless() => {
                self.counters.gaps += missing;
                tracing::warn!(key, missing, "lossless messages lost across the link");
            }
            Arrival::Gap { missing } => self.counters.dropped += missing,
        }
        let published = match carried.payload {
            Payload::Envelope { schema_id, version } => check_envelope(payload, schema_id, version)
                .map(|()| out.bytes(carried.channel, payload)),
            Payload::Grid => decode_grid(payload).map(|grid| out.grid(&mut |g| grid.write_into(g))),
            Payload::Frame => {
                decode_frame(payload).map(|frame| out.frame(&mut |f| frame.write_into(f)))
            }
        };
        match published {
            Ok(result) => {
                result?;
                self.counters.published += 1;
            }
            Err(refusal) => self.refuse(&key, &refusal),
        }
        Ok(())
    }

    /// Answers one Zenoh query from the local service.
    fn answer(
        &mut self,
        service: usize,
        query: Query,
        out: &mut dyn Outbox,
    ) -> Result<(), StageError> {
        let Some(route) = self.service_out.get(service).cloned() else {
            return Ok(());
        };
        let request = query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let (request_schema, request_version) = route.shape.request;
        if let Err(refusal) = check_envelope(&request, request_schema, request_version) {
            self.refuse(&route.key, &refusal);
            return Ok(()); // dropping the query ends it without an answer
        }
        let answer = out.request(route.service, &request, LOCAL_SERVICE_TIMEOUT)?;
        let Some(answer) = answer else {
            self.counters.unanswered += 1;
            tracing::warn!(
                service = route.service,
                "no local answer to a query from the link"
            );
            return Ok(());
        };
        let (reply_schema, reply_version) = route.shape.reply;
        if let Err(refusal) = check_envelope(&answer, reply_schema, reply_version) {
            self.refuse(route.service, &refusal);
            return Ok(());
        }
        query
            .reply(route.key.clone(), answer)
            .wait()
            .map_err(|e| failed(format!("replying on `{}`", route.key), e))?;
        self.counters.queries_answered += 1;
        Ok(())
    }

    /// Everything that arrived since the last call: samples in order, queries answered.
    /// Of several samples of one latest-only route only the newest is published.
    pub fn drain(&mut self, out: &mut dyn Outbox) -> Result<(), StageError> {
        let batch: Vec<Arrived> = self.arrivals.try_iter().collect();
        let mut newest: Vec<Option<usize>> = vec![None; self.in_.len()];
        for (position, arrived) in batch.iter().enumerate() {
            if let Arrived::Sample { route, .. } = arrived
                && let Some(slot) = newest.get_mut(*route)
            {
                *slot = Some(position);
            }
        }
        for (position, arrived) in batch.into_iter().enumerate() {
            match arrived {
                Arrived::Sample {
                    route,
                    payload,
                    attachment,
                } => {
                    let superseded = self.in_.get(route).is_some_and(|r| !r.carried.lossless())
                        && newest.get(route).copied().flatten() != Some(position);
                    if superseded {
                        // Still advance the sequence so the newer one is not a gap.
                        if let Some(a) = attachment
                            .as_deref()
                            .and_then(|a| Attachment::decode(a).ok())
                        {
                            self.trackers[route].observe(&a);
                        }
                        self.counters.dropped += 1;
                        continue;
                    }
                    self.deliver(route, &payload, attachment.as_deref(), out)?;
                }
                Arrived::Query { service, query } => self.answer(service, query, out)?,
                Arrived::Ros { route, payload } => self.deliver_ros(route, &payload, out)?,
            }
        }
        Ok(())
    }

    /// Asks across the link for the answer to a local request of `service`.
    fn ask_remote(&mut self, service: &str, request: &[u8]) -> Result<Vec<u8>, StageError> {
        let Some(route) = self
            .service_in
            .iter()
            .find(|s| s.service == service)
            .cloned()
        else {
            return Err(StageError::bad_input(
                service,
                "not a service this bridge carries",
            ));
        };
        let (request_schema, request_version) = route.shape.request;
        check_envelope(request, request_schema, request_version)
            .map_err(|e| StageError::bad_input(service, e))?;
        let replies = self
            .session
            .get(route.key.as_str())
            .payload(request.to_vec())
            .timeout(REMOTE_QUERY_TIMEOUT)
            .wait()
            .map_err(|e| failed(format!("querying `{}`", route.key), e))?;
        while let Ok(reply) = replies.recv() {
            let Ok(sample) = reply.result() else {
                continue;
            };
            let answer = sample.payload().to_bytes().into_owned();
            let (reply_schema, reply_version) = route.shape.reply;
            match check_envelope(&answer, reply_schema, reply_version) {
                Ok(()) => {
                    self.counters.requests_forwarded += 1;
                    return Ok(answer);
                }
                Err(refusal) => self.refuse(&route.key, &refusal),
            }
        }
        self.counters.unanswered += 1;
        Err(StageError::bad_input(
            service,
            format!(
                "no answer on Zenoh key `{}` within {REMOTE_QUERY_TIMEOUT:?}",
                route.key
            ),
        ))
    }
}

impl Stage for BridgeStage {
    fn inputs(&self) -> Vec<Channel> {
        let cgfm = self.out.iter().map(|p| p.carried.channel);
        let mut channels: Vec<Channel> = cgfm
            .chain(self.ros_out.iter().map(|p| p.route.carried.channel))
            .collect();
        if self.camera_in() {
            // Frames from ROS 2 carry the subtask of the newest local goal.
            channels.push(GOAL);
        }
        unique(channels.into_iter())
    }

    fn outputs(&self) -> Vec<Channel> {
        let cgfm = self.in_.iter().map(|r| r.carried.channel);
        unique(cgfm.chain(self.ros_in.iter().map(|r| r.carried.channel)))
    }

    fn services(&self) -> Vec<&'static str> {
        self.service_in.iter().map(|s| s.service).collect()
    }

    fn clients(&self) -> Vec<&'static str> {
        self.service_out.iter().map(|s| s.service).collect()
    }

    fn serve(&mut self, service: &str, request: &[u8]) -> Result<Vec<u8>, StageError> {
        self.ask_remote(service, request)
    }

    fn handle(&mut self, input: Input<'_>, _out: &mut dyn Outbox) -> Result<(), StageError> {
        if let Input::Message { channel, bytes } = &input
            && *channel == GOAL
            && self.camera_in()
        {
            match cgfm_wire::decode::<Goal>(bytes) {
                Ok(goal) => self.ros_inbound.local_goal(goal.subtask_index),
                Err(error) => tracing::warn!("undecodable local goal: {error}"),
            }
        }
        self.send_ros(&input)?;
        match input {
            Input::Message { channel, bytes } => self.send(channel, bytes.to_vec()),
            Input::Grid(grid) => self.send(grid_channel(), encode_grid(grid)),
            Input::Frame(frame) => self.send(frame_channel(), encode_frame(frame)),
        }
    }

    fn tick(&mut self, _now: Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        self.drain(out)
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        let c = self.counters();
        vec![
            ("bridge_sent", c.sent as f64),
            ("bridge_published", c.published as f64),
            ("bridge_refused", c.refused as f64),
            ("bridge_gaps", c.gaps as f64),
            ("bridge_dropped", c.dropped as f64),
            ("bridge_stale", c.stale as f64),
            ("bridge_queries_answered", c.queries_answered as f64),
            ("bridge_requests_forwarded", c.requests_forwarded as f64),
            ("bridge_unanswered", c.unanswered as f64),
            ("bridge_unpaired", c.unpaired as f64),
        ]
    }
}

impl BridgeStage {
    /// Whether camera frames come in from ROS 2.
    fn camera_in(&self) -> bool {
        self.ros_in
            .iter()
            .any(|r| r.message == crate::config::RosMessage::CameraImage)
    }
}

fn unique(channels: impl Iterator<Item = Channel>) -> Vec<Channel> {
    let mut list: Vec<Channel> = Vec::new();
    for channel in channels {
        if !list.contains(&channel) {
            list.push(channel);
        }
    }
    list
}

fn grid_channel() -> Channel {
    cgfm_wire::map::OCCUPANCY
}

fn frame_channel() -> Channel {
    cgfm_wire::sensor::RGBD
}
