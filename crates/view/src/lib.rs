//! [`ViewStage`]: a live Foxglove WebSocket server on a running graph.
//!
//! It subscribes to the channels the viewer channels are made from (the same conversion
//! a recording's viewer channels get: `cgfm_record::viewer`) and logs each converted
//! message on a Foxglove channel of its own server, which delivers it to every client
//! subscribed to that channel. Nothing is converted for a channel no client watches, so
//! an idle viewer costs the graph one subscriber per channel and nothing else.
//!
//! A client that connects mid-run would otherwise see nothing until the next map,
//! field or graph change (the scene is sent as changes): when a client subscribes to
//! `viewer/map`, `viewer/field` or `viewer/scene`, the stage sends the latest map, the
//! latest field and the whole scene again at its next tick. A stage that starts late,
//! or finds a gap in the graph deltas' sequence, asks mapping for a graph snapshot
//! (the `graph/snapshot` service every replica uses) and redraws the scene from it.
//!
//! The server binds 127.0.0.1 unless told otherwise; it has no authentication, so an
//! address other than loopback exposes the run to the network it is on.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use cgfm_record::raw;
use cgfm_record::viewer::{ViewerMessage, ViewerState, ViewerTopic};
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::field::FieldFrame;
use cgfm_wire::graph::{GraphDeltaBatch, SNAPSHOT_SERVICE};
use cgfm_wire::map::OCCUPANCY;
use cgfm_wire::nav::NavDestination;
use cgfm_wire::reason::{Decision, Verdict};
use cgfm_wire::sensor::{ODOMETRY, RGBD};
use cgfm_wire::task::{Goal, SubtaskResult};
use cgfm_wire::{Channel, Message, decode};
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{Context, RawChannel, WebSocketServer, WebSocketServerHandle};

/// The channels the viewer channels are made from.
pub const VIEWED: &[Channel] = &[
    OCCUPANCY,
    RGBD,
    ODOMETRY,
    FieldFrame::CHANNEL,
    GraphDeltaBatch::CHANNEL,
    NavDestination::CHANNEL,
    Goal::CHANNEL,
    SubtaskResult::CHANNEL,
    Decision::CHANNEL,
    Verdict::CHANNEL,
];

/// Where the server listens and what it shows.
#[derive(Clone, Debug)]
pub struct ViewConfig {
    /// The address to bind (127.0.0.1 by default: the server has no authentication).
    pub host: String,
    /// The TCP port; 0 picks a free one ([`ViewStage::port`] tells which).
    pub port: u16,
    /// Offer the colour and depth images (`viewer/camera/*`).
    pub images: bool,
    /// Stop after this long (`None`: until told to stop).
    pub duration: Option<Duration>,
}

impl ViewConfig {
    pub const DEFAULT_PORT: u16 = 8765;
}

impl Default for ViewConfig {
    fn default() -> Self {
        Self {
            host: "127.0.0.1".to_owned(),
            port: Self::DEFAULT_PORT,
            images: true,
            duration: None,
        }
    }
}

/// Why the viewer could not start.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error("starting the Foxglove WebSocket server on {host}:{port}: {source}")]
    Server {
        host: String,
        port: u16,
        source: foxglove::FoxgloveError,
    },
    #[error("creating the viewer channel `{topic}`: {source}")]
    Channel {
        topic: &'static str,
        source: foxglove::FoxgloveError,
    },
}

impl From<ViewError> for StageError {
    fn from(error: ViewError) -> Self {
        StageError::Failed {
            stage: String::new(),
            reason: error.to_string(),
        }
    }
}

/// Remembers which latched topics a client subscribed to since the last tick (the
/// server calls it from its own threads).
#[derive(Default)]
struct Subscriptions {
    pending: Mutex<BTreeSet<ViewerTopic>>,
    total: std::sync::atomic::AtomicU64,
}

impl ServerListener for Subscriptions {
    fn on_subscribe(&self, _client: Client, channel: ChannelView) {
        self.total
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let latched = [ViewerTopic::Map, ViewerTopic::Field, ViewerTopic::Scene];
        if let Some(topic) = latched.into_iter().find(|t| t.topic() == channel.topic())
            && let Ok(mut pending) = self.pending.lock()
        {
            pending.insert(topic);
        }
    }
}

pub struct ViewStage {
    /// Holds the channels open: dropping the context closes them.
    _context: Arc<Context>,
    server: Option<WebSocketServerHandle>,
    port: u16,
    channels: BTreeMap<ViewerTopic, Arc<RawChannel>>,
    state: ViewerState,
    subscriptions: Arc<Subscriptions>,
    /// The latest raw map and field, for a client that subscribes later.
    latest_grid: Option<Vec<u8>>,
    latest_field: Option<Vec<u8>>,
    /// The sequence number of the last graph batch drawn; `None` before the first.
    graph_seq: Option<u64>,
    /// Messages logged per viewer topic (delivered to every subscribed client).
    sent: BTreeMap<ViewerTopic, u64>,
    snapshots: u64,
    duration: Option<Duration>,
    now: Duration,
}

fn wall_clock_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

impl ViewStage {
    /// Starts the server and advertises the viewer channels.
    pub fn new(config: &ViewConfig) -> Result<Self, ViewError> {
        let context = Context::new();
        let mut channels = BTreeMap::new();
        for topic in ViewerTopic::ALL {
            let is_image = matches!(topic, ViewerTopic::Color | ViewerTopic::Depth);
            if is_image && !config.images {
                continue;
            }
            let channel = context
                .channel_builder(topic.topic())
                .message_encoding("protobuf")
                .schema(topic.schema())
                .build_raw()
                .map_err(|source| ViewError::Channel {
                    topic: topic.topic(),
                    source,
                })?;
            channels.insert(topic, channel);
        }
        let subscriptions = Arc::new(Subscriptions::default());
        let server = WebSocketServer::new()
            .name("cgfm")
            .bind(config.host.clone(), config.port)
            .context(&context)
            .listener(subscriptions.clone())
            .start_blocking()
            .map_err(|source| ViewError::Server {
                host: config.host.clone(),
                port: config.port,
                source,
            })?;
        Ok(Self {
            _context: context,
            port: server.port(),
            server: Some(server),
            channels,
            state: ViewerState::new(config.images),
            subscriptions,
            latest_grid: None,
            latest_field: None,
            graph_seq: None,
            sent: BTreeMap::new(),
            snapshots: 0,
            duration: config.duration,
            now: Duration::ZERO,
        })
    }

    /// The port the server listens on.
    pub fn port(&self) -> u16 {
        self.port
    }

    fn watched(&self, topic: ViewerTopic) -> bool {
        self.channels.get(&topic).is_some_and(|c| c.has_sinks())
    }

    fn publish(&mut self, messages: Vec<ViewerMessage>) {
        for message in messages {
            if let Some(channel) = self.channels.get(&message.topic) {
                channel.log(&message.data);
                *self.sent.entry(message.topic).or_default() += 1;
            }
        }
    }

    fn convert(&mut self, channel: Channel, bytes: &[u8]) {
        let messages = self.state.convert(channel, bytes, wall_clock_ns());
        self.publish(messages);
    }

    /// Redraws the scene from mapping's snapshot; false when mapping did not answer.
    fn scene_from_snapshot(&mut self, out: &mut dyn Outbox) -> Result<bool, StageError> {
        let Some(snapshot) = cgfm_stage::request_graph_snapshot(out, "view")? else {
            return Ok(false);
        };
        self.graph_seq = Some(snapshot.seq);
        self.snapshots += 1;
        let messages = self.state.scene_of_graph(&snapshot.graph, wall_clock_ns());
        self.publish(messages);
        Ok(true)
    }

    fn graph_batch(&mut self, bytes: &[u8], out: &mut dyn Outbox) -> Result<(), StageError> {
        let batch = decode::<GraphDeltaBatch>(bytes)
            .map_err(|e| StageError::bad_input(GraphDeltaBatch::CHANNEL.name, e))?;
        let expected = self.graph_seq.map_or(1, |seq| seq + 1);
        if batch.seq < expected {
            return Ok(()); // drawn already (a batch sent again for a repeated frame)
        }
        // Started late, mapping restarted or a batch was lost: draw the whole graph from
        // mapping's snapshot, then go on from it. Without an answer, the batch's changes
        // are drawn over what there is.
        if batch.seq != expected
            && self.scene_from_snapshot(out)?
            && self.graph_seq.is_some_and(|seq| batch.seq <= seq)
        {
            return Ok(());
        }
        self.graph_seq = Some(batch.seq);
        self.convert(GraphDeltaBatch::CHANNEL, bytes);
        Ok(())
    }

    /// Sends the latest map, field and whole scene again (a client subscribed).
    fn resend(&mut self, topics: &BTreeSet<ViewerTopic>) {
        let ns = wall_clock_ns();
        if topics.contains(&ViewerTopic::Map)
            && let Some(grid) = self.latest_grid.take()
        {
            self.convert(OCCUPANCY, &grid);
            self.latest_grid = Some(grid);
        }
        if topics.contains(&ViewerTopic::Field)
            && let Some(field) = self.latest_field.take()
        {
            self.convert(FieldFrame::CHANNEL, &field);
            self.latest_field = Some(field);
        }
        if topics.contains(&ViewerTopic::Scene)
            && let Some(scene) = self.state.scene_snapshot(ns)
        {
            self.publish(vec![scene]);
        }
    }
}

impl Stage for ViewStage {
    fn inputs(&self) -> Vec<Channel> {
        VIEWED.to_vec()
    }

    fn clients(&self) -> Vec<&'static str> {
        vec![SNAPSHOT_SERVICE]
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        match input {
            Input::Frame(frame) => {
                let images = self.watched(ViewerTopic::Color) || self.watched(ViewerTopic::Depth);
                if images || self.watched(ViewerTopic::Tf) {
                    self.state.images = images;
                    self.convert(RGBD, &raw::pack_frame(frame));
                }
            }
            Input::Grid(grid) => {
                let packed = raw::pack_grid(grid);
                if self.watched(ViewerTopic::Map) {
                    self.convert(OCCUPANCY, &packed);
                }
                self.latest_grid = Some(packed);
            }
            Input::Message { channel, bytes } => {
                if channel == GraphDeltaBatch::CHANNEL {
                    // Always drawn: the scene is kept as changes.
                    self.graph_batch(bytes, out)?;
                } else if channel == FieldFrame::CHANNEL {
                    if self.watched(ViewerTopic::Field) {
                        self.convert(channel, bytes);
                    }
                    self.latest_field = Some(bytes.to_vec());
                } else {
                    self.convert(channel, bytes);
                }
            }
        }
        Ok(())
    }

    fn tick(&mut self, now: Duration, _out: &mut dyn Outbox) -> Result<(), StageError> {
        self.now = now;
        let pending = match self.subscriptions.pending.lock() {
            Ok(mut pending) => std::mem::take(&mut *pending),
            Err(_) => BTreeSet::new(),
        };
        if !pending.is_empty() {
            self.resend(&pending);
        }
        Ok(())
    }

    fn peer_restarted(&mut self, peer: &str, _out: &mut dyn Outbox) -> Result<(), StageError> {
        if peer == "mapping" {
            // Its sequence goes on from its checkpoint; the next batch asks for a snapshot.
            self.graph_seq = None;
        }
        Ok(())
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        let sent = |topic| self.sent.get(&topic).copied().unwrap_or(0) as f64;
        vec![
            (
                "clients",
                self.server.as_ref().map_or(0, |s| s.client_count()) as f64,
            ),
            (
                "subscriptions",
                self.subscriptions
                    .total
                    .load(std::sync::atomic::Ordering::Relaxed) as f64,
            ),
            ("sent_map", sent(ViewerTopic::Map)),
            ("sent_field", sent(ViewerTopic::Field)),
            ("sent_scene", sent(ViewerTopic::Scene)),
            ("sent_tf", sent(ViewerTopic::Tf)),
            (
                "sent_images",
                sent(ViewerTopic::Color) + sent(ViewerTopic::Depth),
            ),
            ("sent_log", sent(ViewerTopic::Log)),
            ("snapshots", self.snapshots as f64),
        ]
    }

    fn done(&self) -> bool {
        self.duration.is_some_and(|d| self.now >= d)
    }

    fn finish(&mut self) -> Result<(), StageError> {
        if let Some(server) = self.server.take() {
            server.stop().wait_blocking();
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use cgfm_wire::graph::GraphSnapshot;

    use cgfm_core::graph::{GraphDelta, NodeId, SceneGraph, SceneNode};
    use cgfm_core::grid::CellRect;
    use cgfm_wire::map::OccupancyGrid;
    use cgfm_wire::sensor::RgbdFrame;
    use foxglove::Decode;
    use foxglove::schemas::SceneUpdate;
    use nalgebra::{Point3, Vector3};

    /// Answers snapshot requests with `snapshot` and counts them.
    struct Mapping {
        snapshot: Option<GraphSnapshot>,
        requests: u32,
    }

    impl Outbox for Mapping {
        fn frame(&mut self, _: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), StageError> {
            Ok(())
        }
        fn grid(&mut self, _: &mut dyn FnMut(&mut OccupancyGrid)) -> Result<(), StageError> {
            Ok(())
        }
        fn bytes(&mut self, _: Channel, _: &[u8]) -> Result<(), StageError> {
            Ok(())
        }
        fn request(
            &mut self,
            service: &str,
            _: &[u8],
            _: Duration,
        ) -> Result<Option<Vec<u8>>, StageError> {
            assert_eq!(service, SNAPSHOT_SERVICE);
            self.requests += 1;
            Ok(self
                .snapshot
                .as_ref()
                .map(|s| cgfm_wire::encode(s).expect("encode snapshot")))
        }
    }

    fn node(id: u64) -> SceneNode {
        SceneNode {
            id: NodeId(id),
            category: "chair".into(),
            category_votes: BTreeMap::new(),
            attributes: Vec::new(),
            position_m: Point3::new(id as f64, 0.0, 0.5),
            extent_m: Vector3::new(0.5, 0.5, 0.9),
            feature: Vec::new(),
            views: Vec::new(),
            observation_count: 1,
            first_seen_seq: 1,
            last_seen_seq: 1,
            verification: BTreeMap::new(),
        }
    }

    fn batch(seq: u64, reset: bool, ids: &[u64], node_count: u64) -> Vec<u8> {
        cgfm_wire::encode(&GraphDeltaBatch {
            seq,
            frame_seq: seq,
            stamp_ns: 0,
            subtask_index: 0,
            reset,
            deltas: ids
                .iter()
                .map(|&id| GraphDelta::UpsertNode(node(id)))
                .collect(),
            assignments: Vec::new(),
            image_width_px: 0,
            image_height_px: 0,
            changed: CellRect::default(),
            grid_grew: false,
            node_count,
        })
        .expect("encode batch")
    }

    fn scene_ids(stage: &ViewStage) -> BTreeSet<String> {
        let message = stage.state.scene_snapshot(0).expect("a scene");
        let update = SceneUpdate::decode(message.data.as_slice()).expect("a SceneUpdate");
        update.entities.into_iter().map(|e| e.id).collect()
    }

    fn view() -> ViewStage {
        ViewStage::new(&ViewConfig {
            port: 0,
            ..ViewConfig::default()
        })
        .expect("a viewer on a free port")
    }

    fn receive(stage: &mut ViewStage, bytes: &[u8], mapping: &mut Mapping) {
        let input = Input::Message {
            channel: GraphDeltaBatch::CHANNEL,
            bytes,
        };
        stage.handle(input, mapping).expect("handled");
    }

    #[test]
    fn a_viewer_started_late_draws_mappings_snapshot_then_goes_on_from_it() {
        let mut graph = SceneGraph::new();
        for id in [1, 2] {
            graph
                .apply(&GraphDelta::UpsertNode(node(id)))
                .expect("apply");
        }
        let mut mapping = Mapping {
            snapshot: Some(GraphSnapshot {
                seq: 4,
                frame_seq: Some(4),
                episode_id: None,
                graph,
            }),
            requests: 0,
        };
        let mut stage = view();
        // Batch 4 is in the snapshot already; batch 5 is drawn over it.
        receive(&mut stage, &batch(4, false, &[2], 2), &mut mapping);
        assert_eq!(mapping.requests, 1);
        assert_eq!(
            scene_ids(&stage),
            ["node-1", "node-2"].map(String::from).into()
        );
        receive(&mut stage, &batch(5, false, &[3], 3), &mut mapping);
        assert_eq!(mapping.requests, 1, "in sequence: no second snapshot");
        assert_eq!(
            scene_ids(&stage),
            ["node-1", "node-2", "node-3"].map(String::from).into()
        );
        // A lost batch (7 after 5): redrawn from a snapshot again.
        receive(&mut stage, &batch(7, false, &[4], 4), &mut mapping);
        assert_eq!(mapping.requests, 2);
    }

    #[test]
    fn a_viewer_started_with_the_graph_needs_no_snapshot() {
        let mut mapping = Mapping {
            snapshot: None,
            requests: 0,
        };
        let mut stage = view();
        receive(&mut stage, &batch(1, true, &[1], 1), &mut mapping);
        receive(&mut stage, &batch(1, true, &[1], 1), &mut mapping); // sent again
        receive(&mut stage, &batch(2, false, &[2], 2), &mut mapping);
        assert_eq!(mapping.requests, 0);
        assert_eq!(
            scene_ids(&stage),
            ["node-1", "node-2"].map(String::from).into()
        );
        // A new episode clears the scene.
        receive(&mut stage, &batch(3, true, &[9], 1), &mut mapping);
        assert_eq!(scene_ids(&stage), ["node-9"].map(String::from).into());
    }
}
