//! Viewer channels: cgfm messages turned into Foxglove well-known schemas (protobuf, as
//! the `foxglove` crate encodes them) so that Foxglove, Lichtblick or any MCAP viewer shows
//! a recording without knowing cgfm. Pure: raw bytes in, encoded viewer messages out.
//!
//! | topic | schema | from |
//! |---|---|---|
//! | `viewer/map` | `foxglove.Grid` (fields `state` u8: 0 unknown, 1 free, 2 obstacle; `explored` u8) | `map/occupancy` |
//! | `viewer/field` | `foxglove.Grid` (field `S` f32) | `field/frontiers` |
//! | `viewer/scene` | `foxglove.SceneUpdate`: a labelled cube per node, a line per edge, a sphere at the destination, a sphere per frontier (entity `frontiers`: sized by the frontier's length, blue → red by its score U(f\|q)) | `graph/delta`, `nav/destination`, `field/frontiers` |
//! | `viewer/tf` | `foxglove.FrameTransform`: `world → base_link`, `world → camera` | `sensor/odometry`, `sensor/rgbd` |
//! | `viewer/log` | `foxglove.Log`: goals, decisions, verdicts, subtask results | `task/*`, `reason/*` |
//! | `viewer/camera/color`, `viewer/camera/depth` | `foxglove.RawImage` (`rgb8`, `32FC1`) | `sensor/rgbd` |

use std::collections::BTreeMap;

use cgfm_core::graph::{GraphDelta, NodeId, SceneGraph};
use cgfm_wire::field::FieldFrame;
use cgfm_wire::graph::GraphDeltaBatch;
use cgfm_wire::map::{CellState, OCCUPANCY, decode_cell};
use cgfm_wire::nav::{NavDestination, NavOrder};
use cgfm_wire::reason::{Decision, Verdict};
use cgfm_wire::sensor::{ODOMETRY, Odometry, RGBD};
use cgfm_wire::task::{Goal, GoalSpec, SubtaskResult};
use cgfm_wire::{Channel, Message, decode};
use foxglove::Encode;
use foxglove::schemas::{
    Color, CubePrimitive, FrameTransform, Grid, KeyValuePair, LinePrimitive, Log,
    PackedElementField, Point3, Pose, Quaternion, RawImage, SceneEntity, SceneEntityDeletion,
    SceneUpdate, SpherePrimitive, TextPrimitive, Timestamp, Vector2, Vector3,
};

use crate::raw::{unpack_frame_header, unpack_grid};

/// Frame ids of the transforms on `viewer/tf`.
pub const WORLD_FRAME: &str = "world";
pub const BASE_FRAME: &str = "base_link";
pub const CAMERA_FRAME: &str = "camera";

/// One viewer channel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum ViewerTopic {
    Map,
    Field,
    Scene,
    Tf,
    Log,
    Color,
    Depth,
}

impl ViewerTopic {
    pub const ALL: [ViewerTopic; 7] = [
        ViewerTopic::Map,
        ViewerTopic::Field,
        ViewerTopic::Scene,
        ViewerTopic::Tf,
        ViewerTopic::Log,
        ViewerTopic::Color,
        ViewerTopic::Depth,
    ];

    pub fn topic(self) -> &'static str {
        match self {
            ViewerTopic::Map => "viewer/map",
            ViewerTopic::Field => "viewer/field",
            ViewerTopic::Scene => "viewer/scene",
            ViewerTopic::Tf => "viewer/tf",
            ViewerTopic::Log => "viewer/log",
            ViewerTopic::Color => "viewer/camera/color",
            ViewerTopic::Depth => "viewer/camera/depth",
        }
    }

    /// The Foxglove schema (name, `protobuf`, file descriptor set).
    pub fn schema(self) -> Option<foxglove::Schema> {
        match self {
            ViewerTopic::Map | ViewerTopic::Field => Grid::get_schema(),
            ViewerTopic::Scene => SceneUpdate::get_schema(),
            ViewerTopic::Tf => FrameTransform::get_schema(),
            ViewerTopic::Log => Log::get_schema(),
            ViewerTopic::Color | ViewerTopic::Depth => RawImage::get_schema(),
        }
    }
}

/// An encoded viewer message.
pub struct ViewerMessage {
    pub topic: ViewerTopic,
    pub data: Vec<u8>,
}

fn encoded(topic: ViewerTopic, message: &impl Encode) -> Option<ViewerMessage> {
    let mut data = Vec::new();
    match message.encode(&mut data) {
        Ok(()) => Some(ViewerMessage { topic, data }),
        Err(error) => {
            tracing::warn!(
                topic = topic.topic(),
                "cannot encode a viewer message: {error}"
            );
            None
        }
    }
}

fn timestamp(ns: u64) -> Option<Timestamp> {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    Some(Timestamp::new(sec, (ns % 1_000_000_000) as u32))
}

fn vector3(x: f64, y: f64, z: f64) -> Option<Vector3> {
    Some(Vector3 { x, y, z })
}

fn yaw_quaternion(yaw_rad: f64) -> Option<Quaternion> {
    Some(Quaternion {
        x: 0.0,
        y: 0.0,
        z: (yaw_rad / 2.0).sin(),
        w: (yaw_rad / 2.0).cos(),
    })
}

fn color(r: f64, g: f64, b: f64, a: f64) -> Option<Color> {
    Some(Color { r, g, b, a })
}

fn log(ns: u64, name: &str, message: String) -> Log {
    Log {
        timestamp: timestamp(ns),
        level: foxglove::schemas::log::Level::Info as i32,
        message,
        name: name.to_owned(),
        ..Log::default()
    }
}

/// Turns raw channel messages into viewer messages; keeps what a message alone does not
/// say (node positions, for the edges drawn between them).
#[derive(Default)]
pub struct ViewerState {
    node_positions: BTreeMap<NodeId, [f64; 3]>,
    /// The scene as a viewer holds it after every update so far (entity id → entity), so
    /// that a viewer connecting late gets the whole scene ([`Self::scene_snapshot`]).
    entities: BTreeMap<String, SceneEntity>,
    /// Also write the camera's colour and depth images (most of a recording's bytes).
    pub images: bool,
}

impl ViewerState {
    pub fn new(images: bool) -> Self {
        Self {
            images,
            ..Self::default()
        }
    }

    /// The whole scene as one `SceneUpdate` (clear, then every entity), `None` before the
    /// first graph message.
    pub fn scene_snapshot(&self, ns: u64) -> Option<ViewerMessage> {
        let update = SceneUpdate {
            deletions: vec![delete_all(ns)],
            entities: self.entities.values().cloned().collect(),
        };
        encoded(ViewerTopic::Scene, &update)
    }

    /// Replaces the scene with `graph` (a snapshot from mapping, for a viewer that started
    /// late or lost a batch): the same update a reset batch holding every node and edge
    /// gives.
    pub fn scene_of_graph(&mut self, graph: &SceneGraph, ns: u64) -> Vec<ViewerMessage> {
        let deltas: Vec<GraphDelta> = graph
            .nodes()
            .cloned()
            .map(GraphDelta::UpsertNode)
            .chain(graph.edges().cloned().map(GraphDelta::UpsertEdge))
            .collect();
        self.scene(true, &deltas, ns)
    }

    /// The viewer messages for one raw message of `channel` received at `ns` (wall clock);
    /// undecodable input gives none (the raw channel still has it).
    pub fn convert(&mut self, channel: Channel, bytes: &[u8], ns: u64) -> Vec<ViewerMessage> {
        let converted = if channel == OCCUPANCY {
            grid(bytes, ns)
        } else if channel == RGBD {
            self.camera(bytes, ns)
        } else if channel == ODOMETRY {
            decode::<Odometry>(bytes)
                .map_err(|e| e.to_string())
                .map(|odometry| base_transform(&odometry, ns))
        } else if channel == FieldFrame::CHANNEL {
            decode::<FieldFrame>(bytes)
                .map_err(|e| e.to_string())
                .map(|field| field_grid(&field, ns))
        } else if channel == GraphDeltaBatch::CHANNEL {
            decode::<GraphDeltaBatch>(bytes)
                .map_err(|e| e.to_string())
                .map(|batch| self.scene(batch.reset, &batch.deltas, ns))
        } else if channel == NavDestination::CHANNEL {
            decode::<NavDestination>(bytes)
                .map_err(|e| e.to_string())
                .map(|destination| destination_marker(&destination, ns))
        } else {
            log_line(channel, bytes, ns).map(|line| {
                line.and_then(|line| encoded(ViewerTopic::Log, &line))
                    .into_iter()
                    .collect()
            })
        };
        converted.unwrap_or_else(|reason| {
            tracing::warn!(
                channel = channel.name,
                "no viewer message for an undecodable input: {reason}"
            );
            Vec::new()
        })
    }

    fn camera(&self, bytes: &[u8], ns: u64) -> Result<Vec<ViewerMessage>, String> {
        let (header, pixels) = unpack_frame_header(bytes)?;
        let [x, y, z] = header.t_world_camera_xyz_m;
        let [qx, qy, qz, qw] = header.t_world_camera_quat_xyzw;
        let transform = FrameTransform {
            timestamp: timestamp(ns),
            parent_frame_id: WORLD_FRAME.to_owned(),
            child_frame_id: CAMERA_FRAME.to_owned(),
            translation: vector3(x, y, z),
            rotation: Some(Quaternion {
                x: qx,
                y: qy,
                z: qz,
                w: qw,
            }),
        };
        let mut out: Vec<ViewerMessage> =
            encoded(ViewerTopic::Tf, &transform).into_iter().collect();
        if self.images {
            let (width, height) = (header.width, header.height);
            let (rgb, depth) = pixels.split_at(3 * (width * height) as usize);
            let image = |encoding: &str, step: u32, data: &[u8]| RawImage {
                timestamp: timestamp(ns),
                frame_id: CAMERA_FRAME.to_owned(),
                width,
                height,
                encoding: encoding.to_owned(),
                step,
                data: foxglove::bytes::Bytes::copy_from_slice(data),
            };
            out.extend(encoded(ViewerTopic::Color, &image("rgb8", 3 * width, rgb)));
            out.extend(encoded(
                ViewerTopic::Depth,
                &image("32FC1", 4 * width, depth),
            ));
        }
        Ok(out)
    }

    fn scene(&mut self, reset: bool, deltas: &[GraphDelta], ns: u64) -> Vec<ViewerMessage> {
        let mut update = SceneUpdate::default();
        if reset {
            self.node_positions.clear();
            self.entities.clear();
            update.deletions.push(delete_all(ns));
        }
        for delta in deltas {
            match delta {
                GraphDelta::UpsertNode(node) => {
                    let p = node.position_m;
                    let e = node.extent_m;
                    self.node_positions.insert(node.id, [p.x, p.y, p.z]);
                    let pose = Some(Pose {
                        position: vector3(p.x, p.y, p.z),
                        orientation: yaw_quaternion(0.0),
                    });
                    update.entities.push(SceneEntity {
                        timestamp: timestamp(ns),
                        frame_id: WORLD_FRAME.to_owned(),
                        id: format!("node-{}", node.id.0),
                        metadata: vec![KeyValuePair {
                            key: "observations".to_owned(),
                            value: node.observation_count.to_string(),
                        }],
                        cubes: vec![CubePrimitive {
                            pose,
                            size: vector3(e.x.max(0.05), e.y.max(0.05), e.z.max(0.05)),
                            color: if node.was_ever_rejected() {
                                color(0.2, 0.2, 0.2, 0.6)
                            } else {
                                color(0.1, 0.7, 0.3, 0.6)
                            },
                        }],
                        texts: vec![TextPrimitive {
                            pose: Some(Pose {
                                position: vector3(p.x, p.y, p.z + e.z / 2.0 + 0.1),
                                orientation: yaw_quaternion(0.0),
                            }),
                            billboard: true,
                            font_size: 14.0,
                            scale_invariant: true,
                            color: color(1.0, 1.0, 1.0, 1.0),
                            text: format!("{} #{}", node.category, node.id.0),
                        }],
                        ..SceneEntity::default()
                    });
                }
                GraphDelta::RemoveNode(id) => {
                    self.node_positions.remove(id);
                    // The node's edges go with it (as in the graph).
                    let gone: Vec<String> = self
                        .entities
                        .keys()
                        .filter(|entity| edge_touches(entity, *id))
                        .cloned()
                        .chain([format!("node-{}", id.0)])
                        .collect();
                    for entity in gone {
                        self.entities.remove(&entity);
                        update.deletions.push(SceneEntityDeletion {
                            timestamp: timestamp(ns),
                            r#type: foxglove::schemas::scene_entity_deletion::Type::MatchingId
                                as i32,
                            id: entity,
                        });
                    }
                }
                GraphDelta::UpsertEdge(edge) => {
                    let (Some(a), Some(b)) = (
                        self.node_positions.get(&edge.source),
                        self.node_positions.get(&edge.target),
                    ) else {
                        continue;
                    };
                    update.entities.push(SceneEntity {
                        timestamp: timestamp(ns),
                        frame_id: WORLD_FRAME.to_owned(),
                        id: format!("edge-{}-{}", edge.source.0, edge.target.0),
                        metadata: vec![KeyValuePair {
                            key: "relation".to_owned(),
                            value: format!("{:?}", edge.relation),
                        }],
                        lines: vec![LinePrimitive {
                            r#type: foxglove::schemas::line_primitive::Type::LineStrip as i32,
                            thickness: 2.0,
                            scale_invariant: true,
                            points: [a, b]
                                .iter()
                                .map(|[x, y, z]| Point3 {
                                    x: *x,
                                    y: *y,
                                    z: *z,
                                })
                                .collect(),
                            color: color(0.9, 0.9, 0.2, 0.8),
                            ..LinePrimitive::default()
                        }],
                        ..SceneEntity::default()
                    });
                }
                GraphDelta::VerificationUpdate { .. } => {}
            }
        }
        if update.entities.is_empty() && update.deletions.is_empty() {
            return Vec::new();
        }
        for entity in &update.entities {
            self.entities.insert(entity.id.clone(), entity.clone());
        }
        encoded(ViewerTopic::Scene, &update).into_iter().collect()
    }
}

/// Whether `entity` is an edge (`edge-A-B`) with `node` at one end.
fn edge_touches(entity: &str, node: NodeId) -> bool {
    entity
        .strip_prefix("edge-")
        .and_then(|ends| ends.split_once('-'))
        .is_some_and(|(a, b)| [a, b].contains(&node.0.to_string().as_str()))
}

fn delete_all(ns: u64) -> SceneEntityDeletion {
    SceneEntityDeletion {
        timestamp: timestamp(ns),
        r#type: foxglove::schemas::scene_entity_deletion::Type::All as i32,
        id: String::new(),
    }
}

fn grid(bytes: &[u8], ns: u64) -> Result<Vec<ViewerMessage>, String> {
    let (header, cells) = unpack_grid(bytes)?;
    let mut data = Vec::with_capacity(2 * cells.len());
    for (index, byte) in cells.iter().enumerate() {
        let (state, explored) = decode_cell(*byte).map_err(|e| format!("cell {index}: {e}"))?;
        let state = match state {
            CellState::Unknown => 0,
            CellState::Free => 1,
            CellState::Obstacle => 2,
        };
        data.extend_from_slice(&[state, u8::from(explored)]);
    }
    let field = |name: &str, offset: u32| PackedElementField {
        name: name.to_owned(),
        offset,
        r#type: foxglove::schemas::packed_element_field::NumericType::Uint8 as i32,
    };
    let message = Grid {
        timestamp: timestamp(ns),
        frame_id: WORLD_FRAME.to_owned(),
        pose: Some(Pose {
            position: vector3(header.origin_x_m, header.origin_y_m, 0.0),
            orientation: yaw_quaternion(0.0),
        }),
        column_count: header.width,
        cell_size: Some(Vector2 {
            x: header.resolution_m,
            y: header.resolution_m,
        }),
        row_stride: 2 * header.width,
        cell_stride: 2,
        fields: vec![field("state", 0), field("explored", 1)],
        data: foxglove::bytes::Bytes::from(data),
    };
    Ok(encoded(ViewerTopic::Map, &message).into_iter().collect())
}

fn field_grid(field: &FieldFrame, ns: u64) -> Vec<ViewerMessage> {
    let mut data = Vec::with_capacity(4 * field.values.len());
    for v in &field.values {
        data.extend_from_slice(&v.to_le_bytes());
    }
    let message = Grid {
        timestamp: timestamp(ns),
        frame_id: WORLD_FRAME.to_owned(),
        pose: Some(Pose {
            // Just above the occupancy grid, so both show.
            position: vector3(field.origin_x_m, field.origin_y_m, 0.01),
            orientation: yaw_quaternion(0.0),
        }),
        column_count: field.width,
        cell_size: Some(Vector2 {
            x: field.resolution_m,
            y: field.resolution_m,
        }),
        row_stride: 4 * field.width,
        cell_stride: 4,
        fields: vec![PackedElementField {
            name: "S".to_owned(),
            offset: 0,
            r#type: foxglove::schemas::packed_element_field::NumericType::Float32 as i32,
        }],
        data: foxglove::bytes::Bytes::from(data),
    };
    let mut out: Vec<ViewerMessage> = encoded(ViewerTopic::Field, &message).into_iter().collect();
    out.extend(frontier_markers(field, ns));
    out
}

/// The field's frontiers C_t as spheres on their waypoints (one entity, replaced with
/// every field): larger for longer frontiers, from blue (U = 0) to red (the frame's best
/// U). A field without frontiers empties the entity.
fn frontier_markers(field: &FieldFrame, ns: u64) -> Option<ViewerMessage> {
    let scored = field.frontiers.as_ref();
    let best = scored
        .map(|s| s.scores.iter().map(|u| u.score).fold(0.0f32, f32::max))
        .unwrap_or(0.0);
    let spheres = scored
        .map(|s| {
            s.frontiers
                .iter()
                .zip(&s.scores)
                .map(|(f, u)| {
                    let t = if best > 0.0 {
                        f64::from((u.score / best).clamp(0.0, 1.0))
                    } else {
                        0.0
                    };
                    let size = 0.15 + 0.05 * f.size_m.clamp(0.0, 4.0);
                    SpherePrimitive {
                        pose: Some(Pose {
                            position: vector3(f.waypoint_m.0, f.waypoint_m.1, 0.05),
                            orientation: yaw_quaternion(0.0),
                        }),
                        size: vector3(size, size, size),
                        color: color(t, 0.3, 1.0 - t, 0.8),
                    }
                })
                .collect()
        })
        .unwrap_or_default();
    let update = SceneUpdate {
        entities: vec![SceneEntity {
            timestamp: timestamp(ns),
            frame_id: WORLD_FRAME.to_owned(),
            id: "frontiers".to_owned(),
            metadata: vec![KeyValuePair {
                key: "best_score".to_owned(),
                value: format!("{best:.4}"),
            }],
            spheres,
            ..SceneEntity::default()
        }],
        ..SceneUpdate::default()
    };
    encoded(ViewerTopic::Scene, &update)
}

fn base_transform(odometry: &Odometry, ns: u64) -> Vec<ViewerMessage> {
    let transform = FrameTransform {
        timestamp: timestamp(ns),
        parent_frame_id: WORLD_FRAME.to_owned(),
        child_frame_id: BASE_FRAME.to_owned(),
        translation: vector3(odometry.x_m, odometry.y_m, 0.0),
        rotation: yaw_quaternion(odometry.yaw_rad),
    };
    encoded(ViewerTopic::Tf, &transform).into_iter().collect()
}

fn destination_marker(destination: &NavDestination, ns: u64) -> Vec<ViewerMessage> {
    let NavOrder::Follow { x_m, y_m, route_id } = destination.order else {
        return Vec::new();
    };
    let update = SceneUpdate {
        entities: vec![SceneEntity {
            timestamp: timestamp(ns),
            frame_id: WORLD_FRAME.to_owned(),
            id: "destination".to_owned(),
            metadata: vec![KeyValuePair {
                key: "route_id".to_owned(),
                value: route_id.to_string(),
            }],
            spheres: vec![SpherePrimitive {
                pose: Some(Pose {
                    position: vector3(x_m, y_m, 0.1),
                    orientation: yaw_quaternion(0.0),
                }),
                size: vector3(0.25, 0.25, 0.25),
                color: color(0.2, 0.4, 1.0, 0.9),
            }],
            ..SceneEntity::default()
        }],
        ..SceneUpdate::default()
    };
    encoded(ViewerTopic::Scene, &update).into_iter().collect()
}

/// The `viewer/log` line of a goal, decision, verdict or subtask result; `None` for
/// channels that have no line.
fn log_line(channel: Channel, bytes: &[u8], ns: u64) -> Result<Option<Log>, String> {
    let text = |e: cgfm_wire::DecodeError| e.to_string();
    Ok(Some(if channel == Goal::CHANNEL {
        let goal = decode::<Goal>(bytes).map_err(text)?;
        let what = match &goal.spec {
            GoalSpec::Category(category) => format!("find a {category}"),
            GoalSpec::Language(description) => format!("find {description}"),
            GoalSpec::Image(_) => "find the object in the picture".to_owned(),
            GoalSpec::ImageDetections { detections, .. } => format!(
                "find the object in the picture ({})",
                detections
                    .iter()
                    .map(|d| d.category.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        log(
            ns,
            "task/goal",
            format!("subtask {}: {what}", goal.subtask_index),
        )
    } else if channel == Decision::CHANNEL {
        let d = decode::<Decision>(bytes).map_err(text)?;
        log(
            ns,
            "reason/decision",
            format!(
                "cycle {}: {} {} — {}",
                d.cycle,
                d.destination_type,
                d.candidate_category.as_deref().unwrap_or("-"),
                d.reasoning_excerpt
            ),
        )
    } else if channel == Verdict::CHANNEL {
        let v = decode::<Verdict>(bytes).map_err(text)?;
        if v.records.is_empty() {
            return Ok(None);
        }
        log(
            ns,
            "reason/verdict",
            format!("frame {}: {:?}", v.frame_seq, v.records),
        )
    } else if channel == SubtaskResult::CHANNEL {
        let r = decode::<SubtaskResult>(bytes).map_err(text)?;
        log(
            ns,
            "task/result",
            format!(
                "subtask {} ({}, {}): {} SPL {:.3}, {} actions ({})",
                r.subtask_index,
                r.modality,
                r.goal,
                if r.success { "success" } else { "failure" },
                r.spl,
                r.actions,
                r.end_reason
            ),
        )
    } else {
        return Ok(None);
    }))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use cgfm_core::graph::{SceneEdge, SceneNode, SpatialRelation};
    use foxglove::Decode;

    fn node(id: u64) -> GraphDelta {
        let mut node = SceneNode {
            id: NodeId(id),
            category: "chair".into(),
            category_votes: BTreeMap::new(),
            attributes: Vec::new(),
            position_m: Default::default(),
            extent_m: Default::default(),
            feature: Vec::new(),
            views: Vec::new(),
            observation_count: 1,
            first_seen_seq: 1,
            last_seen_seq: 1,
            verification: BTreeMap::new(),
        };
        node.position_m.x = id as f64;
        GraphDelta::UpsertNode(node)
    }

    fn edge(a: u64, b: u64) -> GraphDelta {
        GraphDelta::UpsertEdge(SceneEdge {
            source: NodeId(a),
            target: NodeId(b),
            relation: SpatialRelation::Near,
            distance_m: 1.0,
        })
    }

    fn ids(state: &ViewerState) -> Vec<String> {
        let message = state.scene_snapshot(0).expect("a scene");
        let update = SceneUpdate::decode(message.data.as_slice()).expect("a SceneUpdate");
        assert_eq!(update.deletions.len(), 1, "a snapshot clears first");
        update.entities.into_iter().map(|e| e.id).collect()
    }

    #[test]
    fn a_removed_node_takes_its_edges_out_of_the_scene() {
        let mut state = ViewerState::new(false);
        let deltas = [
            node(1),
            node(2),
            node(13),
            edge(1, 2),
            edge(2, 13),
            edge(1, 13),
        ];
        assert_eq!(state.scene(true, &deltas, 0).len(), 1);
        assert_eq!(
            ids(&state),
            [
                "edge-1-13",
                "edge-1-2",
                "edge-2-13",
                "node-1",
                "node-13",
                "node-2"
            ]
        );
        let update = state.scene(false, &[GraphDelta::RemoveNode(NodeId(1))], 0);
        let update = SceneUpdate::decode(update[0].data.as_slice()).unwrap();
        let deleted: Vec<&str> = update.deletions.iter().map(|d| d.id.as_str()).collect();
        assert_eq!(deleted, ["edge-1-13", "edge-1-2", "node-1"]);
        // Node 13's id holds a 1 but is not node 1: its edge with 2 stays.
        assert_eq!(ids(&state), ["edge-2-13", "node-13", "node-2"]);
    }

    #[test]
    fn the_scene_of_a_graph_is_the_graph_and_nothing_before_it() {
        let mut state = ViewerState::new(false);
        state.scene(true, &[node(5)], 0);
        let mut graph = SceneGraph::new();
        for delta in [node(1), node(2), edge(1, 2)] {
            graph.apply(&delta).unwrap();
        }
        state.scene_of_graph(&graph, 0);
        assert_eq!(ids(&state), ["edge-1-2", "node-1", "node-2"]);
    }

    #[test]
    fn a_field_shows_its_frontiers_coloured_by_score() {
        use cgfm_core::frontier::Frontier;
        use cgfm_core::grid::CellIndex;
        use cgfm_core::scoring::{FrontierScore, ScoredFrontiers};
        let frontier = |x: f64, size_m: f64| Frontier {
            cells: vec![CellIndex::new(0, 0)],
            size_m,
            centroid_m: (x, 0.0),
            waypoint: CellIndex::new(0, 0),
            waypoint_m: (x, 1.0),
            travel_distance_m: 2.0,
        };
        let score = |index: usize, score: f32| FrontierScore {
            index,
            semantic_mean: score,
            travel_distance_m: 2.0,
            score,
        };
        let mut field = FieldFrame {
            frame_seq: 1,
            stamp_ns: 0,
            subtask_index: 0,
            delta_seq: 0,
            has_goal: true,
            origin_x_m: 0.0,
            origin_y_m: 0.0,
            resolution_m: 0.5,
            width: 1,
            height: 1,
            values: vec![0.5],
            peak: None,
            frontiers: Some(ScoredFrontiers {
                frontiers: vec![frontier(1.0, 0.5), frontier(3.0, 2.0)],
                scores: vec![score(0, 0.1), score(1, 0.4)],
            }),
        };
        let messages = field_grid(&field, 0);
        assert_eq!(messages.len(), 2, "the grid and the frontiers");
        let update = SceneUpdate::decode(messages[1].data.as_slice()).unwrap();
        let spheres = &update.entities[0].spheres;
        assert_eq!(update.entities[0].id, "frontiers");
        assert_eq!(spheres.len(), 2);
        let red = |i: usize| spheres[i].color.as_ref().unwrap().r;
        assert!(
            red(1) > 0.99 && red(0) < 0.3,
            "the best is red, the other bluish"
        );
        let size = |i: usize| spheres[i].size.as_ref().unwrap().x;
        assert!(size(1) > size(0), "the longer frontier is larger");
        // No frontiers (no pose yet): the entity is emptied.
        field.frontiers = None;
        let messages = field_grid(&field, 0);
        let update = SceneUpdate::decode(messages[1].data.as_slice()).unwrap();
        assert!(update.entities[0].spheres.is_empty());
    }
}
