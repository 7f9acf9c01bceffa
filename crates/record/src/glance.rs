//! [`read_glance`]: what a viewer shows at the end of a recording, read back from the
//! recording's own viewer channels (decoded as Foxglove's protobuf messages, the way any
//! viewer reads them): the last map and field grids, the scene as every `SceneUpdate`
//! left it, the robot's path from the `world → base_link` transforms, and the log lines.
//! `cgfm replay FILE --picture OUT.png` draws it; it is also a check that the viewer
//! channels carry what the raw ones do.

use std::collections::BTreeMap;
use std::path::Path;

use foxglove::Decode;
use foxglove::schemas::{FrameTransform, Grid, Log, SceneUpdate};

use crate::RecordError;
use crate::viewer::{BASE_FRAME, ViewerTopic};

/// A decoded `foxglove.Grid` with one numeric field.
#[derive(Clone, Debug, PartialEq)]
pub struct GlanceGrid {
    /// World position of cell (0, 0)'s corner.
    pub origin_m: [f64; 2],
    pub cell_m: f64,
    pub columns: u32,
    pub rows: u32,
    /// Row-major, row 0 at `origin_m`'s y.
    pub values: Vec<f32>,
}

/// One scene entity as a top view needs it.
#[derive(Clone, Debug, PartialEq)]
pub enum GlanceShape {
    /// A node's box: centre, size (x, y), label, whether it was ever rejected (grey).
    Node {
        centre_m: [f64; 2],
        size_m: [f64; 2],
        label: String,
        rejected: bool,
    },
    /// An edge between two node centres.
    Edge { a_m: [f64; 2], b_m: [f64; 2] },
    /// The route's destination.
    Destination { centre_m: [f64; 2] },
}

/// What a viewer shows after the last message of a recording.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Glance {
    pub map: Option<GlanceGrid>,
    pub field: Option<GlanceGrid>,
    /// Entity id → shape, after every recorded `SceneUpdate`.
    pub scene: BTreeMap<String, GlanceShape>,
    /// The robot's recorded positions, in order.
    pub path_m: Vec<[f64; 2]>,
    pub log: Vec<String>,
    /// Messages read per viewer topic.
    pub counts: BTreeMap<String, u64>,
}

fn bad(path: &Path, topic: &str, reason: impl std::fmt::Display) -> RecordError {
    RecordError::BadRecord {
        path: path.display().to_string(),
        topic: topic.to_owned(),
        reason: reason.to_string(),
    }
}

/// Reads the viewer channels of the recording at `path` (up to its last whole chunk, if
/// it was cut).
pub fn read_glance(path: &Path) -> Result<Glance, RecordError> {
    let bytes = crate::replay::read_mcap(path)?;
    let stream = crate::replay::message_stream(path, &bytes)?;
    let mut glance = Glance::default();
    for message in stream {
        // A cut file ends at its last whole chunk: show what is there.
        let Ok(message) = message else { break };
        let topic = message.channel.topic.as_str();
        let Some(viewer) = ViewerTopic::ALL.into_iter().find(|t| t.topic() == topic) else {
            continue;
        };
        *glance.counts.entry(topic.to_owned()).or_default() += 1;
        let data = message.data.as_ref();
        match viewer {
            ViewerTopic::Map | ViewerTopic::Field => {
                let grid = Grid::decode(data).map_err(|e| bad(path, topic, e))?;
                let grid = glance_grid(&grid).map_err(|e| bad(path, topic, e))?;
                if viewer == ViewerTopic::Map {
                    glance.map = Some(grid);
                } else {
                    glance.field = Some(grid);
                }
            }
            ViewerTopic::Scene => {
                let update = SceneUpdate::decode(data).map_err(|e| bad(path, topic, e))?;
                apply_scene(&mut glance.scene, &update);
            }
            ViewerTopic::Tf => {
                let tf = FrameTransform::decode(data).map_err(|e| bad(path, topic, e))?;
                if tf.child_frame_id == BASE_FRAME
                    && let Some(t) = tf.translation
                    && glance.path_m.last() != Some(&[t.x, t.y])
                {
                    glance.path_m.push([t.x, t.y]);
                }
            }
            ViewerTopic::Log => {
                let log = Log::decode(data).map_err(|e| bad(path, topic, e))?;
                glance.log.push(format!("{}: {}", log.name, log.message));
            }
            ViewerTopic::Color | ViewerTopic::Depth => {}
        }
    }
    Ok(glance)
}

fn glance_grid(grid: &Grid) -> Result<GlanceGrid, String> {
    let field = grid.fields.first().ok_or("a grid with no field")?;
    let (stride, row_stride) = (grid.cell_stride as usize, grid.row_stride as usize);
    let columns = grid.column_count as usize;
    if stride == 0 || row_stride < stride * columns {
        return Err(format!(
            "cell stride {stride}, row stride {row_stride} for {columns} columns"
        ));
    }
    let rows = grid.data.len() / row_stride;
    let offset = field.offset as usize;
    let float = foxglove::schemas::packed_element_field::NumericType::Float32 as i32;
    let width = if field.r#type == float { 4 } else { 1 };
    if offset + width > stride {
        return Err(format!(
            "field `{}` at {offset} does not fit a {stride}-byte cell",
            field.name
        ));
    }
    let mut values = Vec::with_capacity(rows * columns);
    for row in 0..rows {
        for column in 0..columns {
            let at = row * row_stride + column * stride + offset;
            let cell = &grid.data[at..at + width];
            values.push(match cell {
                [a, b, c, d] => f32::from_le_bytes([*a, *b, *c, *d]),
                [v] => f32::from(*v),
                _ => return Err("a cell shorter than its field".to_owned()),
            });
        }
    }
    let position = grid.pose.as_ref().and_then(|p| p.position.as_ref());
    let cell = grid.cell_size.as_ref();
    Ok(GlanceGrid {
        origin_m: position.map_or([0.0, 0.0], |p| [p.x, p.y]),
        cell_m: cell.map_or(1.0, |c| c.x),
        columns: grid.column_count,
        rows: rows as u32,
        values,
    })
}

fn apply_scene(scene: &mut BTreeMap<String, GlanceShape>, update: &SceneUpdate) {
    let all = foxglove::schemas::scene_entity_deletion::Type::All as i32;
    for deletion in &update.deletions {
        if deletion.r#type == all {
            scene.clear();
        } else {
            scene.remove(&deletion.id);
        }
    }
    for entity in &update.entities {
        let xy = |p: Option<&foxglove::schemas::Pose>| {
            p.and_then(|p| p.position.as_ref())
                .map_or([0.0, 0.0], |v| [v.x, v.y])
        };
        let shape = if let Some(cube) = entity.cubes.first() {
            let size = cube.size.as_ref().map_or([0.1, 0.1], |s| [s.x, s.y]);
            let grey = cube
                .color
                .as_ref()
                .is_some_and(|c| c.r == c.g && c.g == c.b);
            GlanceShape::Node {
                centre_m: xy(cube.pose.as_ref()),
                size_m: size,
                label: entity
                    .texts
                    .first()
                    .map_or_else(|| entity.id.clone(), |t| t.text.clone()),
                rejected: grey,
            }
        } else if let Some(line) = entity.lines.first()
            && let [a, b, ..] = line.points.as_slice()
        {
            GlanceShape::Edge {
                a_m: [a.x, a.y],
                b_m: [b.x, b.y],
            }
        } else if let Some(sphere) = entity.spheres.first() {
            GlanceShape::Destination {
                centre_m: xy(sphere.pose.as_ref()),
            }
        } else {
            continue;
        };
        scene.insert(entity.id.clone(), shape);
    }
}
