//! ROS 2 messages out: what each local input becomes for a ROS 2 robot or viewer. Pure:
//! a local input in, CDR bytes (or nothing, or a refusal) out.
//!
//! - `nav/action` → `geometry_msgs/Twist` (`cmd_vel`; a discrete action as a velocity
//!   held for the action period), or `control/cmd_vel` → `geometry_msgs/Twist` (the
//!   controller's velocity as it is); `map/occupancy` →
//!   `nav_msgs/OccupancyGrid`, or a `MarkerArray` of its frontier cells.
//! - `nav/path` → `nav_msgs/Path` (the planner's route).
//! - `graph/delta` → a `MarkerArray` of the scene graph: one labelled cube per node (the
//!   bridge keeps the nodes' boxes from the deltas; a reset batch clears them).
//! - `field/frontiers` → a `MarkerArray` of the field S (cells above zero, shaded) and
//!   its peak.
//! - `nav/status` → `std_msgs/String`, one line per planner answer.
//!
//! Every MarkerArray starts with a DELETEALL marker, so it replaces what the display
//! showed (one topic per array).

use std::collections::BTreeMap;

use cgfm_core::frontier::is_frontier_cell;
use cgfm_core::graph::GraphDelta;
use cgfm_core::grid::CellIndex;
use cgfm_stage::Input;
use cgfm_wire::control::VelocityCommand;
use cgfm_wire::field::FieldFrame;
use cgfm_wire::graph::GraphDeltaBatch;
use cgfm_wire::map::OccupancyGrid;
use cgfm_wire::nav::{NavAction, NavProgress, NavStatus, RoutePath};

use crate::config::RosMessage;
use crate::ros2::{self, Marker, MarkerAction, MarkerKind, RosRefusal, Stamp, encode_marker_array};

/// The fixed frame of everything cgfm publishes (REP 105: `map`, z up).
pub const MAP_FRAME: &str = "map";

/// Namespaces of the markers, for viewers that filter by them.
pub const NODES_NS: &str = "cgfm/nodes";
pub const LABELS_NS: &str = "cgfm/labels";
pub const FRONTIERS_NS: &str = "cgfm/frontiers";
pub const FIELD_NS: &str = "cgfm/field";
pub const PEAK_NS: &str = "cgfm/field_peak";

/// Smallest side of a node's cube, metres (a flat detection still shows).
const MIN_NODE_SIDE_M: f64 = 0.05;
/// Letter height of node labels, metres.
const LABEL_HEIGHT_M: f64 = 0.2;

/// What the bridge keeps of one scene-graph node to draw it.
#[derive(Clone, Debug, PartialEq)]
struct NodeBox {
    category: String,
    position_m: [f64; 3],
    extent_m: [f64; 3],
}

/// The ROS 2 outbound state: the scene graph's boxes, the action period.
#[derive(Debug, Default)]
pub struct RosOutbound {
    action_period_s: f64,
    nodes: BTreeMap<u64, NodeBox>,
}

fn decode<M: cgfm_wire::Message>(bytes: &[u8]) -> Result<M, RosRefusal> {
    cgfm_wire::decode::<M>(bytes).map_err(|e| RosRefusal::Unusable(e.to_string()))
}

/// A marker id from a node id (ROS ids are i32; cgfm's are u64 and small in practice).
fn marker_id(node: u64) -> i32 {
    (node % i32::MAX as u64) as i32
}

/// A stable colour per category, so a class keeps its colour across updates.
fn category_rgba(category: &str) -> [f32; 4] {
    let hash = category.bytes().fold(0x811c_9dc5u32, |h, b| {
        (h ^ u32::from(b)).wrapping_mul(0x0100_0193)
    });
    let channel = |shift: u32| 0.25 + 0.75 * f32::from(((hash >> shift) & 0xff) as u8) / 255.0;
    [channel(0), channel(8), channel(16), 0.6]
}

impl RosOutbound {
    pub fn new(action_period_s: f64) -> Self {
        Self {
            action_period_s,
            nodes: BTreeMap::new(),
        }
    }

    /// The CDR bytes of the `message` route for one local input, `None` when this input
    /// is not for the route (another channel). `stamp` is the ROS time of the message.
    pub fn translate(
        &mut self,
        message: RosMessage,
        input: &Input<'_>,
        stamp: Stamp,
    ) -> Result<Option<Vec<u8>>, RosRefusal> {
        let bytes = match (message, input) {
            (RosMessage::OccupancyGrid, Input::Grid(grid)) => {
                ros2::encode_occupancy_grid(grid, MAP_FRAME)
            }
            (RosMessage::FrontierMarkers, Input::Grid(grid)) => {
                encode_marker_array(stamp, MAP_FRAME, &frontier_markers(grid)?)
            }
            (_, Input::Grid(_) | Input::Frame(_)) => return Ok(None),
            (_, Input::Message { channel, .. }) if channel.name != message.channel_name() => {
                return Ok(None);
            }
            (RosMessage::Twist, Input::Message { bytes, .. }) => {
                let action = decode::<NavAction>(bytes)?;
                ros2::Twist::from_action(&action, self.action_period_s).encode()
            }
            (RosMessage::CmdVel, Input::Message { bytes, .. }) => {
                let command = decode::<VelocityCommand>(bytes)?;
                if !(command.linear_m_s.is_finite() && command.angular_rad_s.is_finite()) {
                    return Err(RosRefusal::Unusable(format!(
                        "velocity command {} is not finite ({} m/s, {} rad/s)",
                        command.seq, command.linear_m_s, command.angular_rad_s
                    )));
                }
                ros2::Twist {
                    linear: [command.linear_m_s, 0.0, 0.0],
                    angular: [0.0, 0.0, command.angular_rad_s],
                }
                .encode()
            }
            (RosMessage::Path, Input::Message { bytes, .. }) => {
                let path = decode::<RoutePath>(bytes)?;
                if let Some(bad) = path
                    .waypoints_m
                    .iter()
                    .find(|p| !p.iter().all(|v| v.is_finite()))
                {
                    return Err(RosRefusal::Unusable(format!(
                        "route waypoint {bad:?} is not finite"
                    )));
                }
                ros2::encode_path(stamp, MAP_FRAME, &path.waypoints_m)
            }
            (RosMessage::SceneMarkers, Input::Message { bytes, .. }) => {
                self.apply(&decode::<GraphDeltaBatch>(bytes)?);
                encode_marker_array(stamp, MAP_FRAME, &self.node_markers())
            }
            (RosMessage::FieldMarkers, Input::Message { bytes, .. }) => {
                let field = decode::<FieldFrame>(bytes)?;
                encode_marker_array(stamp, MAP_FRAME, &field_markers(&field)?)
            }
            (RosMessage::Status, Input::Message { bytes, .. }) => {
                ros2::encode_string(&status_line(&decode::<NavStatus>(bytes)?))
            }
            (_, Input::Message { .. }) => return Ok(None),
        };
        Ok(Some(bytes))
    }

    /// Keeps the boxes of the graph up to date with one delta batch.
    fn apply(&mut self, batch: &GraphDeltaBatch) {
        if batch.reset {
            self.nodes.clear();
        }
        for delta in &batch.deltas {
            match delta {
                GraphDelta::UpsertNode(node) => {
                    let p = node.position_m;
                    let e = node.extent_m;
                    self.nodes.insert(
                        node.id.0,
                        NodeBox {
                            category: node.category.clone(),
                            position_m: [p.x, p.y, p.z],
                            extent_m: [e.x, e.y, e.z],
                        },
                    );
                }
                GraphDelta::RemoveNode(id) => {
                    self.nodes.remove(&id.0);
                }
                GraphDelta::UpsertEdge(_) | GraphDelta::VerificationUpdate { .. } => {}
            }
        }
    }

    /// A cube and a label per node whose box is finite.
    fn node_markers(&self) -> Vec<Marker> {
        let mut markers = vec![Marker::delete_all()];
        for (id, node) in &self.nodes {
            if !node
                .position_m
                .iter()
                .chain(&node.extent_m)
                .all(|v| v.is_finite())
            {
                continue;
            }
            let scale_m = node.extent_m.map(|e| e.max(MIN_NODE_SIDE_M));
            let cube = Marker {
                ns: NODES_NS.into(),
                id: marker_id(*id),
                kind: MarkerKind::Cube,
                action: MarkerAction::Add,
                position_m: node.position_m,
                scale_m,
                rgba: category_rgba(&node.category),
                points_m: Vec::new(),
                colours: Vec::new(),
                text: String::new(),
            };
            let [x, y, z] = node.position_m;
            let label = Marker {
                ns: LABELS_NS.into(),
                kind: MarkerKind::TextViewFacing,
                position_m: [x, y, z + scale_m[2] / 2.0 + LABEL_HEIGHT_M],
                scale_m: [0.0, 0.0, LABEL_HEIGHT_M],
                rgba: [1.0, 1.0, 1.0, 1.0],
                text: format!("{} #{id}", node.category),
                ..cube.clone()
            };
            markers.push(cube);
            markers.push(label);
        }
        markers
    }
}

/// The frontier cells of the map (explored free cells next to unknown space, paper
/// §II-B2) as one cube list on the floor.
fn frontier_markers(grid: &OccupancyGrid) -> Result<Vec<Marker>, RosRefusal> {
    let core = grid
        .to_core()
        .map_err(|e| RosRefusal::Unusable(format!("map/occupancy: {e}")))?;
    let mut points_m = Vec::new();
    for row in 0..core.height() {
        for col in 0..core.width() {
            let cell = CellIndex::new(col, row);
            if is_frontier_cell(&core, cell) {
                let (x, y) = core.cell_center_m(cell);
                points_m.push([x, y, 0.0]);
            }
        }
    }
    let side_m = core.resolution_m();
    Ok(vec![
        Marker::delete_all(),
        Marker {
            ns: FRONTIERS_NS.into(),
            id: 0,
            kind: MarkerKind::CubeList,
            action: MarkerAction::Add,
            position_m: [0.0; 3],
            scale_m: [side_m, side_m, side_m / 2.0],
            rgba: [0.1, 0.9, 0.9, 0.9],
            points_m,
            colours: Vec::new(),
            text: String::new(),
        },
    ])
}

/// The field's cells above zero, shaded blue (low) to red (the peak's value), and a
/// sphere on the peak.
fn field_markers(field: &FieldFrame) -> Result<Vec<Marker>, RosRefusal> {
    let cells = field.width as usize * field.height as usize;
    let geometry_ok = field.resolution_m.is_finite()
        && field.resolution_m > 0.0
        && field.origin_x_m.is_finite()
        && field.origin_y_m.is_finite();
    if field.values.len() != cells || !geometry_ok {
        return Err(RosRefusal::Unusable(format!(
            "field/frontiers: {} values for {}x{} cells at {} m",
            field.values.len(),
            field.width,
            field.height,
            field.resolution_m
        )));
    }
    let r = field.resolution_m;
    let centre = |col: u32, row: u32| {
        [
            field.origin_x_m + (f64::from(col) + 0.5) * r,
            field.origin_y_m + (f64::from(row) + 0.5) * r,
        ]
    };
    let top = field
        .values
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(0.0f32, f32::max);
    let mut points_m = Vec::new();
    let mut colours = Vec::new();
    for (index, value) in field.values.iter().enumerate() {
        if !(value.is_finite() && *value > 0.0) {
            continue;
        }
        let [x, y] = centre(
            (index % field.width as usize) as u32,
            (index / field.width as usize) as u32,
        );
        let level = value / top;
        points_m.push([x, y, 0.0]);
        colours.push([level, 0.2, 1.0 - level, 0.7]);
    }
    let mut markers = vec![
        Marker::delete_all(),
        Marker {
            ns: FIELD_NS.into(),
            id: 0,
            kind: MarkerKind::CubeList,
            action: MarkerAction::Add,
            position_m: [0.0; 3],
            scale_m: [r, r, r / 4.0],
            rgba: [1.0; 4],
            points_m,
            colours,
            text: String::new(),
        },
    ];
    if let Some((col, row, _)) = field.peak {
        let [x, y] = centre(col, row);
        markers.push(Marker {
            ns: PEAK_NS.into(),
            id: 0,
            kind: MarkerKind::Sphere,
            action: MarkerAction::Add,
            position_m: [x, y, 0.25],
            scale_m: [0.3; 3],
            rgba: [1.0, 0.1, 0.1, 1.0],
            points_m: Vec::new(),
            colours: Vec::new(),
            text: String::new(),
        });
    }
    Ok(markers)
}

/// One line for an operator: which route, which frame, what the planner did.
fn status_line(status: &NavStatus) -> String {
    let progress = match &status.progress {
        NavProgress::Moved(action) => format!("moved {action:?}"),
        NavProgress::Arrived => "arrived".to_owned(),
        NavProgress::Unreachable(reason) => format!("unreachable: {reason}"),
    };
    format!(
        "route {} attempt {} frame {}: {progress}",
        status.route_id, status.attempt, status.frame_seq
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    use cgfm_core::graph::{NodeId, SceneNode};
    use cgfm_core::grid::CellRect;
    use cgfm_wire::map::{CellState, MAX_CELLS, OccupancyHeader, encode_cell};
    use cgfm_wire::nav::Action;
    use cgfm_wire::{Message, encode};
    use nalgebra::{Point3, Vector3};

    const STAMP: Stamp = Stamp { sec: 1, nanosec: 2 };

    fn translate<M: Message>(out: &mut RosOutbound, route: RosMessage, m: &M) -> Option<Vec<u8>> {
        let bytes = encode(m).unwrap();
        let input = Input::Message {
            channel: M::CHANNEL,
            bytes: &bytes,
        };
        out.translate(route, &input, STAMP).unwrap()
    }

    fn node(id: u64, category: &str, x_m: f64) -> SceneNode {
        SceneNode {
            id: NodeId(id),
            category: category.into(),
            category_votes: BTreeMap::new(),
            attributes: Vec::new(),
            position_m: Point3::new(x_m, 1.0, 0.5),
            extent_m: Vector3::new(0.4, 0.0, 1.0),
            feature: Vec::new(),
            views: Vec::new(),
            observation_count: 1,
            first_seen_seq: 1,
            last_seen_seq: 1,
            verification: BTreeMap::new(),
        }
    }

    fn batch(reset: bool, deltas: Vec<GraphDelta>) -> GraphDeltaBatch {
        GraphDeltaBatch {
            seq: 1,
            frame_seq: 1,
            stamp_ns: 0,
            subtask_index: 0,
            reset,
            deltas,
            assignments: Vec::new(),
            image_width_px: 0,
            image_height_px: 0,
            changed: CellRect::default(),
            grid_grew: false,
            node_count: 0,
        }
    }

    #[test]
    fn the_controllers_velocity_becomes_a_twist_as_it_is() {
        let mut out = RosOutbound::new(1.0);
        let command = VelocityCommand {
            seq: 7,
            stamp_ns: 0,
            linear_m_s: 0.35,
            angular_rad_s: -0.4,
            mode: cgfm_wire::control::ControlMode::Tracking,
        };
        let bytes = translate(&mut out, RosMessage::CmdVel, &command).unwrap();
        let twist = ros2::Twist::decode(&bytes).unwrap();
        assert_eq!(
            (twist.linear, twist.angular),
            ([0.35, 0.0, 0.0], [0.0, 0.0, -0.4])
        );
        // Another channel's message on this route is not translated.
        let action = NavAction {
            seq: 1,
            frame_seq: 1,
            action: cgfm_wire::nav::Action::MoveForward,
        };
        assert_eq!(translate(&mut out, RosMessage::CmdVel, &action), None);
        // A NaN velocity is refused, never sent to a base.
        let bad = encode(&VelocityCommand {
            linear_m_s: f64::NAN,
            ..command
        })
        .unwrap();
        let input = Input::Message {
            channel: VelocityCommand::CHANNEL,
            bytes: &bad,
        };
        let refusal = out
            .translate(RosMessage::CmdVel, &input, STAMP)
            .unwrap_err();
        assert!(format!("{refusal:?}").contains("not finite"), "{refusal:?}");
    }

    #[test]
    fn the_scene_graph_becomes_labelled_cubes_that_follow_the_deltas() {
        let mut out = RosOutbound::new(1.0);
        let first = batch(
            false,
            vec![
                GraphDelta::UpsertNode(node(3, "bed", 2.0)),
                GraphDelta::UpsertNode(node(5, "chair", -1.0)),
            ],
        );
        let bytes = translate(&mut out, RosMessage::SceneMarkers, &first).unwrap();
        let markers = ros2::decode_marker_array(&bytes).unwrap();
        assert_eq!(markers.len(), 5);
        assert_eq!(markers[0].action, MarkerAction::DeleteAll);
        let cube = &markers[1];
        assert_eq!(
            (cube.ns.as_str(), cube.id, cube.kind),
            (NODES_NS, 3, MarkerKind::Cube)
        );
        assert_eq!(cube.position_m, [2.0, 1.0, 0.5]);
        assert_eq!(
            cube.scale_m,
            [0.4, MIN_NODE_SIDE_M, 1.0],
            "a flat side still shows"
        );
        let label = &markers[2];
        assert_eq!(label.kind, MarkerKind::TextViewFacing);
        assert_eq!(label.text, "bed #3");
        assert_eq!(label.position_m[2], 0.5 + 0.5 + LABEL_HEIGHT_M);
        assert_eq!(markers[3].rgba, category_rgba("chair"));

        let second = batch(false, vec![GraphDelta::RemoveNode(NodeId(3))]);
        let markers = ros2::decode_marker_array(
            &translate(&mut out, RosMessage::SceneMarkers, &second).unwrap(),
        )
        .unwrap();
        assert_eq!(markers.len(), 3);
        assert_eq!(markers[2].text, "chair #5");
        let reset = batch(true, vec![GraphDelta::UpsertNode(node(9, "sink", 0.0))]);
        let markers = ros2::decode_marker_array(
            &translate(&mut out, RosMessage::SceneMarkers, &reset).unwrap(),
        )
        .unwrap();
        assert_eq!(
            markers
                .iter()
                .filter(|m| m.kind == MarkerKind::Cube && m.action == MarkerAction::Add)
                .count(),
            1
        );
    }

    #[test]
    fn the_route_becomes_a_path_and_the_status_a_line() {
        let mut out = RosOutbound::new(1.0);
        let route = RoutePath {
            waypoints_m: vec![[0.0, 0.0], [0.5, 0.25]],
            route_id: 4,
            frame_seq: 9,
            turn: 0,
        };
        let bytes = translate(&mut out, RosMessage::Path, &route).unwrap();
        let (frame, waypoints) = ros2::decode_path(&bytes).unwrap();
        assert_eq!(
            (frame.as_str(), waypoints),
            (MAP_FRAME, route.waypoints_m.clone())
        );
        let bad = RoutePath {
            waypoints_m: vec![[f64::NAN, 0.0]],
            ..route
        };
        let encoded = encode(&bad).unwrap();
        let input = Input::Message {
            channel: RoutePath::CHANNEL,
            bytes: &encoded,
        };
        assert!(out.translate(RosMessage::Path, &input, STAMP).is_err());

        let status = NavStatus {
            frame_seq: 9,
            attempt: 1,
            route_id: 4,
            progress: NavProgress::Moved(Action::TurnLeft),
        };
        let bytes = translate(&mut out, RosMessage::Status, &status).unwrap();
        assert_eq!(
            ros2::decode_string(&bytes).unwrap(),
            "route 4 attempt 1 frame 9: moved TurnLeft"
        );
        // An input of another channel is not for this route.
        assert_eq!(translate(&mut out, RosMessage::Path, &status), None);
        let garbage = Input::Message {
            channel: RoutePath::CHANNEL,
            bytes: &[1, 2, 3],
        };
        assert!(out.translate(RosMessage::Path, &garbage, STAMP).is_err());
    }

    #[test]
    fn the_field_becomes_shaded_cells_and_a_peak() {
        let mut out = RosOutbound::new(1.0);
        let field = FieldFrame {
            frame_seq: 1,
            stamp_ns: 0,
            subtask_index: 0,
            delta_seq: 0,
            has_goal: true,
            origin_x_m: -1.0,
            origin_y_m: 0.0,
            resolution_m: 0.5,
            width: 2,
            height: 2,
            values: vec![0.0, 0.5, 1.0, 0.0],
            peak: Some((0, 1, 1.0)),
            frontiers: None,
        };
        let bytes = translate(&mut out, RosMessage::FieldMarkers, &field).unwrap();
        let markers = ros2::decode_marker_array(&bytes).unwrap();
        assert_eq!(markers.len(), 3);
        assert_eq!(
            markers[1].points_m,
            [[-0.25, 0.25, 0.0], [-0.75, 0.75, 0.0]]
        );
        assert_eq!(markers[1].colours[1], [1.0, 0.2, 0.0, 0.7]);
        assert_eq!(markers[2].ns, PEAK_NS);
        assert_eq!(markers[2].position_m, [-0.75, 0.75, 0.25]);
        let lying = FieldFrame { width: 3, ..field };
        let encoded = encode(&lying).unwrap();
        let input = Input::Message {
            channel: FieldFrame::CHANNEL,
            bytes: &encoded,
        };
        assert!(
            out.translate(RosMessage::FieldMarkers, &input, STAMP)
                .is_err()
        );
    }

    #[test]
    fn the_map_gives_its_frontier_cells() {
        std::thread::Builder::new()
            .stack_size(64 << 20)
            .spawn(|| {
                let mut grid = Box::new(OccupancyGrid {
                    header: OccupancyHeader {
                        seq: 1,
                        stamp_ns: 0,
                        origin_x_m: 0.0,
                        origin_y_m: 0.0,
                        resolution_m: 1.0,
                        width: 3,
                        height: 1,
                    },
                    cells: [0; MAX_CELLS],
                });
                // explored free, explored free, unknown: the middle cell is a frontier.
                let free = encode_cell(CellState::Free, true);
                grid.cells[..3].copy_from_slice(&[
                    free,
                    free,
                    encode_cell(CellState::Unknown, false),
                ]);
                let mut out = RosOutbound::new(1.0);
                let bytes = out
                    .translate(RosMessage::FrontierMarkers, &Input::Grid(&grid), STAMP)
                    .unwrap()
                    .unwrap();
                let markers = ros2::decode_marker_array(&bytes).unwrap();
                assert_eq!(markers[1].ns, FRONTIERS_NS);
                assert_eq!(markers[1].points_m, [[1.5, 0.5, 0.0]]);
                assert_eq!(
                    out.translate(RosMessage::Path, &Input::Grid(&grid), STAMP)
                        .unwrap(),
                    None
                );
            })
            .unwrap()
            .join()
            .unwrap();
    }
}
