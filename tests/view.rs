//! The live viewer (docs/recording.md): `cgfm view` is a Foxglove WebSocket server on a
//! domain. A WebSocket client (tungstenite, speaking the Foxglove protocol
//! `foxglove.sdk.v1`) connects, sees every viewer channel advertised with its Foxglove
//! schema, subscribes to the map and the scene after both were published, and gets the
//! latest map and the whole scene at once (latched), then the next map live. A port in
//! use is refused with an error that names it.

// Helpers outside `#[test]` functions are test code too; clippy.toml's allow-*-in-tests
// covers only the test functions themselves.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use cgfm_bus::Bus;
use cgfm_core::graph::{GraphDelta, NodeId, SceneEdge, SceneNode, SpatialRelation};
use cgfm_core::grid::CellRect;
use cgfm_system_tests::{binary, unique_domain};
use cgfm_wire::graph::GraphDeltaBatch;
use cgfm_wire::map::OccupancyGrid;
use cgfm_wire::status::Heartbeat;
use foxglove::Decode;
use foxglove::schemas::{Grid, SceneUpdate};
use nalgebra::{Point3, Vector3};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

const VIEWER_TOPICS: [(&str, &str); 7] = [
    ("viewer/map", "foxglove.Grid"),
    ("viewer/field", "foxglove.Grid"),
    ("viewer/scene", "foxglove.SceneUpdate"),
    ("viewer/tf", "foxglove.FrameTransform"),
    ("viewer/log", "foxglove.Log"),
    ("viewer/camera/color", "foxglove.RawImage"),
    ("viewer/camera/depth", "foxglove.RawImage"),
];

/// `cgfm view` on a domain; killed when dropped. Its stderr lines arrive on `lines`.
struct View {
    child: Child,
    lines: Receiver<String>,
    seen: Vec<String>,
}

impl Drop for View {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl View {
    fn start(args: &[&str]) -> Self {
        let mut child = Command::new(binary("cgfm"))
            .arg("view")
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start cgfm view");
        let stderr = child.stderr.take().expect("piped stderr");
        let (send, lines) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if send.send(line).is_err() {
                    break;
                }
            }
        });
        Self {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    /// The first stderr line containing `needle`, within `timeout`.
    fn line_with(&mut self, needle: &str, timeout: Duration) -> Option<String> {
        let deadline = Instant::now() + timeout;
        while let Some(left) = deadline.checked_duration_since(Instant::now()) {
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if line.contains(needle) {
                        return Some(line);
                    }
                }
                Err(_) => return None,
            }
        }
        None
    }

    /// The port from the `view: … on ws://127.0.0.1:PORT (…` line.
    fn port(&mut self) -> u16 {
        let line = self
            .line_with("on ws://", Duration::from_secs(60))
            .unwrap_or_else(|| panic!("no address line; stderr:\n{}", self.seen.join("\n")));
        let address = line
            .split("ws://")
            .nth(1)
            .and_then(|rest| rest.split_whitespace().next())
            .expect("an address after ws://");
        address
            .rsplit(':')
            .next()
            .and_then(|port| port.parse().ok())
            .unwrap_or_else(|| panic!("no port in {line:?}"))
    }
}

fn node(id: u64, category: &str, x: f64) -> SceneNode {
    SceneNode {
        id: NodeId(id),
        category: category.into(),
        category_votes: BTreeMap::new(),
        attributes: Vec::new(),
        position_m: Point3::new(x, -1.0, 0.5),
        extent_m: Vector3::new(1.0, 0.8, 0.6),
        feature: Vec::new(),
        views: Vec::new(),
        observation_count: 1,
        first_seen_seq: 1,
        last_seen_seq: 1,
        verification: BTreeMap::new(),
    }
}

/// Batch 1 of a new graph: a bed and a nightstand next to it.
fn first_batch() -> GraphDeltaBatch {
    GraphDeltaBatch {
        seq: 1,
        frame_seq: 1,
        stamp_ns: 0,
        subtask_index: 0,
        reset: true,
        deltas: vec![
            GraphDelta::UpsertNode(node(7, "bed", 2.0)),
            GraphDelta::UpsertNode(node(8, "nightstand", 3.2)),
            GraphDelta::UpsertEdge(SceneEdge {
                source: NodeId(7),
                target: NodeId(8),
                relation: SpatialRelation::Near,
                distance_m: 1.2,
            }),
        ],
        assignments: Vec::new(),
        image_width_px: 0,
        image_height_px: 0,
        changed: CellRect::default(),
        grid_grew: false,
        node_count: 2,
    }
}

type Socket = WebSocket<MaybeTlsStream<TcpStream>>;

fn connect(port: u16) -> Socket {
    let mut request = format!("ws://127.0.0.1:{port}")
        .into_client_request()
        .unwrap();
    request
        .headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (socket, response) = tungstenite::connect(request).expect("connect to cgfm view");
    assert_eq!(
        response
            .headers()
            .get("sec-websocket-protocol")
            .and_then(|v| v.to_str().ok()),
        Some("foxglove.sdk.v1")
    );
    if let MaybeTlsStream::Plain(stream) = socket.get_ref() {
        stream
            .set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
    }
    socket
}

/// The next message, `None` on a read timeout.
fn next_message(socket: &mut Socket) -> Option<Message> {
    match socket.read() {
        Ok(message) => Some(message),
        Err(tungstenite::Error::Io(e))
            if matches!(
                e.kind(),
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
            ) =>
        {
            None
        }
        Err(e) => panic!("reading from cgfm view: {e}"),
    }
}

/// topic → (channel id, schema name), from `advertise` messages until every viewer
/// topic is there.
fn advertised(socket: &mut Socket) -> BTreeMap<String, (u64, String)> {
    let mut channels = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    while VIEWER_TOPICS
        .iter()
        .any(|(topic, _)| !channels.contains_key(*topic))
    {
        assert!(
            Instant::now() < deadline,
            "not every viewer channel advertised: {channels:?}"
        );
        let Some(Message::Text(text)) = next_message(socket) else {
            continue;
        };
        let json: serde_json::Value = serde_json::from_str(&text).unwrap();
        if json["op"] != "advertise" {
            continue;
        }
        for channel in json["channels"].as_array().unwrap() {
            channels.insert(
                channel["topic"].as_str().unwrap().to_owned(),
                (
                    channel["id"].as_u64().unwrap(),
                    channel["schemaName"].as_str().unwrap().to_owned(),
                ),
            );
        }
    }
    channels
}

/// Binary `MessageData` (opcode 1): subscription id and payload.
fn message_data(message: &Message) -> Option<(u32, &[u8])> {
    let Message::Binary(bytes) = message else {
        return None;
    };
    if bytes.len() < 13 || bytes[0] != 1 {
        return None;
    }
    let subscription = u32::from_le_bytes(bytes[1..5].try_into().unwrap());
    Some((subscription, &bytes[13..]))
}

fn publish_grid(grids: &cgfm_bus::FramePublisher<OccupancyGrid>, seq: u64, cells: &[u8]) {
    grids
        .publish_with(|grid| {
            grid.header.seq = seq;
            grid.header.origin_x_m = -1.5;
            grid.header.origin_y_m = 2.0;
            grid.header.resolution_m = 0.05;
            grid.header.width = cells.len() as u32 / 2;
            grid.header.height = 2;
            grid.cells[..cells.len()].copy_from_slice(cells);
        })
        .unwrap();
}

/// A grid with `columns` columns on subscription `id` within `within`.
fn receive_grid(socket: &mut Socket, id: u32, columns: u32, within: Duration) -> Option<Grid> {
    let deadline = Instant::now() + within;
    while Instant::now() < deadline {
        let Some(message) = next_message(socket) else {
            continue;
        };
        if let Some((subscription, payload)) = message_data(&message)
            && subscription == id
        {
            let grid = Grid::decode(payload).expect("a foxglove.Grid");
            if grid.column_count == columns {
                return Some(grid);
            }
        }
    }
    None
}

#[test]
fn a_client_sees_the_viewer_channels_and_gets_the_latest_map_and_scene() {
    let domain = unique_domain("view");
    let bus = Bus::open(&domain, "view-test").unwrap();
    let heartbeats = bus.subscriber::<Heartbeat>().unwrap();
    let grids = bus.frame_publisher::<OccupancyGrid>().unwrap();
    let deltas = bus.publisher::<GraphDeltaBatch>().unwrap();
    let mut view = View::start(&["--domain", &domain, "--port", "0", "--for", "120"]);
    let port = view.port();

    // Once the stage is up (its heartbeat), publish a map and the graph's first batch
    // for a second, then stop: what the client gets after that is the latched copy.
    let started = Instant::now();
    loop {
        let mut up = false;
        heartbeats
            .receive_all(|beat| up |= beat.is_ok_and(|b| b.stage == "view"))
            .unwrap();
        if up {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "cgfm view sent no heartbeat"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // Two rows of three cells; a cell's state is in bits 0-1 (0 unknown, 1 free,
    // 2 obstacle), bit 7 marks it explored.
    let cells = [0u8, 1, 2, 0x81, 0x82, 1];
    for _ in 0..10 {
        publish_grid(&grids, 1, &cells);
        deltas.publish(&first_batch()).unwrap();
        std::thread::sleep(Duration::from_millis(100));
    }

    let mut socket = connect(port);
    let channels = advertised(&mut socket);
    for (topic, schema) in VIEWER_TOPICS {
        assert_eq!(channels[topic].1, schema, "{topic}'s schema");
    }
    let subscribe = serde_json::json!({
        "op": "subscribe",
        "subscriptions": [
            {"id": 1, "channelId": channels["viewer/map"].0},
            {"id": 2, "channelId": channels["viewer/scene"].0},
        ],
    });
    socket
        .send(Message::Text(subscribe.to_string().into()))
        .unwrap();

    // The latched map and the whole scene, with nothing published since.
    let mut map = None;
    let mut entities = BTreeSet::new();
    let deadline = Instant::now() + Duration::from_secs(20);
    while map.is_none() || entities.len() < 3 {
        assert!(
            Instant::now() < deadline,
            "latched map {} / scene entities {entities:?}",
            map.is_some()
        );
        let Some(message) = next_message(&mut socket) else {
            continue;
        };
        match message_data(&message) {
            Some((1, payload)) => map = Some(Grid::decode(payload).expect("a foxglove.Grid")),
            Some((2, payload)) => {
                let update = SceneUpdate::decode(payload).expect("a foxglove.SceneUpdate");
                entities.extend(update.entities.into_iter().map(|e| e.id));
            }
            _ => {}
        }
    }
    let map = map.unwrap();
    assert_eq!(map.column_count, 3);
    assert_eq!(map.cell_stride, 2);
    let states: Vec<u8> = map.data.iter().step_by(2).copied().collect();
    let explored: Vec<u8> = map.data.iter().skip(1).step_by(2).copied().collect();
    assert_eq!(states, cells.map(|c| c & 3), "cell states");
    assert_eq!(explored, cells.map(|c| c >> 7), "explored flags");
    assert_eq!(
        entities,
        BTreeSet::from(["node-7".into(), "node-8".into(), "edge-7-8".into()])
    );

    // And the next map live.
    let wider = [1u8, 1, 1, 1, 2, 2, 2, 2];
    let started = Instant::now();
    let grid = loop {
        publish_grid(&grids, 2, &wider);
        if let Some(grid) = receive_grid(&mut socket, 1, 4, Duration::from_secs(1)) {
            break grid;
        }
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "no live map arrived"
        );
    };
    let states: Vec<u8> = grid.data.iter().step_by(2).copied().collect();
    assert_eq!(states, wider.map(|c| c & 3));
}

#[test]
fn a_port_in_use_is_refused_with_its_address() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let output = Command::new(binary("cgfm"))
        .args([
            "view",
            "--domain",
            &unique_domain("view-port"),
            "--port",
            &port.to_string(),
            "--for",
            "5",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success(),
        "cgfm view started on a taken port"
    );
    assert!(
        stderr.contains(&format!("127.0.0.1:{port}")),
        "the error does not name the address: {stderr}"
    );
}

#[test]
fn the_shipped_layout_shows_only_channels_the_viewer_offers() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/foxglove-layout.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let layout: serde_json::Value = serde_json::from_str(&text).expect("the layout is JSON");
    let mut named = BTreeSet::new();
    fn topics(value: &serde_json::Value, named: &mut BTreeSet<String>) {
        match value {
            serde_json::Value::String(s) if s.starts_with("viewer/") => {
                named.insert(s.clone());
            }
            serde_json::Value::Object(map) => {
                for (key, value) in map {
                    if key.starts_with("viewer/") {
                        named.insert(key.clone());
                    }
                    topics(value, named);
                }
            }
            serde_json::Value::Array(values) => values.iter().for_each(|v| topics(v, named)),
            _ => {}
        }
    }
    topics(&layout, &mut named);
    let offered: BTreeSet<String> = VIEWER_TOPICS.iter().map(|(t, _)| t.to_string()).collect();
    assert!(
        named.len() >= 5,
        "the layout shows few viewer channels: {named:?}"
    );
    assert!(
        named.is_subset(&offered),
        "the layout names channels the viewer does not offer: {:?}",
        named.difference(&offered).collect::<Vec<_>>()
    );
    // Every panel the layout places has a configuration.
    let configured: BTreeSet<&str> = layout["configById"]
        .as_object()
        .unwrap()
        .keys()
        .map(String::as_str)
        .collect();
    let mut placed = Vec::new();
    fn panels<'a>(value: &'a serde_json::Value, placed: &mut Vec<&'a str>) {
        match value {
            serde_json::Value::String(id) => placed.push(id),
            serde_json::Value::Object(split) => {
                for side in ["first", "second"] {
                    panels(&split[side], placed);
                }
            }
            _ => {}
        }
    }
    panels(&layout["layout"], &mut placed);
    assert_eq!(placed.len(), configured.len());
    assert!(
        placed.iter().all(|id| configured.contains(id)),
        "{placed:?}"
    );
}
