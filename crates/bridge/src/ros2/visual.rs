//! What the bridge shows a ROS 2 viewer: `nav_msgs/msg/Path` (the route) and
//! `visualization_msgs/msg/MarkerArray` (scene-graph nodes, frontiers, the field), in
//! their ROS 2 Jazzy layouts. Decoders exist for tests and viewers written in Rust.

use super::{CdrError, CdrReader, CdrWriter, Stamp};

/// `nav_msgs/msg/Path`: planar waypoints in `frame_id`, identity orientations.
pub fn encode_path(stamp: Stamp, frame_id: &str, waypoints_m: &[[f64; 2]]) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.header(stamp, frame_id);
    w.u32(waypoints_m.len() as u32);
    for [x, y] in waypoints_m {
        w.header(stamp, frame_id);
        w.f64_array(&[*x, *y, 0.0, 0.0, 0.0, 0.0, 1.0]);
    }
    w.finish()
}

/// The frame and the planar waypoints of a `nav_msgs/msg/Path`.
pub fn decode_path(bytes: &[u8]) -> Result<(String, Vec<[f64; 2]>), CdrError> {
    let mut r = CdrReader::new(bytes)?;
    let (_, frame_id) = r.header()?;
    let count = r.u32("poses")? as usize;
    // A PoseStamped is at least 68 bytes: no count can promise more than the bytes hold.
    if count.saturating_mul(68) > r.remaining() {
        return Err(CdrError::Invalid {
            what: "poses",
            reason: format!("{count} poses in {} bytes", r.remaining()),
        });
    }
    let mut waypoints = Vec::with_capacity(count);
    for _ in 0..count {
        r.header()?;
        let pose = r.f64_array::<7>("poses.pose")?;
        waypoints.push([pose[0], pose[1]]);
    }
    r.finish()?;
    Ok((frame_id, waypoints))
}

/// `visualization_msgs/msg/Marker.type` values the bridge uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MarkerKind {
    Cube = 1,
    Sphere = 2,
    CubeList = 6,
    TextViewFacing = 9,
}

/// `visualization_msgs/msg/Marker.action` values the bridge uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MarkerAction {
    Add = 0,
    /// Clears every marker the display shows; sent first, so the array replaces them.
    DeleteAll = 3,
}

/// One marker (the fields the bridge sets; the rest are zero or empty). Positions in
/// the `map` frame, metres; scale in metres (text: `scale[2]` is the letter height).
#[derive(Clone, Debug, PartialEq)]
pub struct Marker {
    pub ns: String,
    pub id: i32,
    pub kind: MarkerKind,
    pub action: MarkerAction,
    pub position_m: [f64; 3],
    pub scale_m: [f64; 3],
    pub rgba: [f32; 4],
    /// Cells of a `CubeList`, with one colour each in `colours` (or none: all `rgba`).
    pub points_m: Vec<[f64; 3]>,
    pub colours: Vec<[f32; 4]>,
    pub text: String,
}

impl Marker {
    /// The marker that clears what a display shows.
    pub fn delete_all() -> Self {
        Self {
            ns: String::new(),
            id: 0,
            kind: MarkerKind::Cube,
            action: MarkerAction::DeleteAll,
            position_m: [0.0; 3],
            scale_m: [0.0; 3],
            rgba: [0.0; 4],
            points_m: Vec::new(),
            colours: Vec::new(),
            text: String::new(),
        }
    }
}

/// `visualization_msgs/msg/MarkerArray`, every marker stamped `stamp` in `frame_id`.
pub fn encode_marker_array(stamp: Stamp, frame_id: &str, markers: &[Marker]) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.u32(markers.len() as u32);
    for m in markers {
        w.header(stamp, frame_id);
        w.string(&m.ns);
        w.i32(m.id);
        w.i32(m.kind as i32);
        w.i32(m.action as i32);
        w.f64_array(&m.position_m);
        w.f64_array(&[0.0, 0.0, 0.0, 1.0]);
        w.f64_array(&m.scale_m);
        for c in m.rgba {
            w.f32(c);
        }
        // lifetime 0 = forever, frame_locked false
        w.i32(0);
        w.u32(0);
        w.bool(false);
        w.u32(m.points_m.len() as u32);
        for p in &m.points_m {
            w.f64_array(p);
        }
        w.u32(m.colours.len() as u32);
        for c in m.colours.iter().flatten() {
            w.f32(*c);
        }
        w.string(""); // texture_resource
        w.header(Stamp::default(), ""); // texture: sensor_msgs/CompressedImage
        w.string("");
        w.byte_sequence(&[]);
        w.u32(0); // uv_coordinates
        w.string(&m.text);
        w.string(""); // mesh_resource
        w.string(""); // mesh_file: filename, data
        w.byte_sequence(&[]);
        w.bool(false); // mesh_use_embedded_materials
    }
    w.finish()
}

fn kind(code: i32) -> Result<MarkerKind, CdrError> {
    [
        MarkerKind::Cube,
        MarkerKind::Sphere,
        MarkerKind::CubeList,
        MarkerKind::TextViewFacing,
    ]
    .into_iter()
    .find(|k| *k as i32 == code)
    .ok_or_else(|| CdrError::Invalid {
        what: "Marker.type",
        reason: format!("{code} is not a type this bridge writes"),
    })
}

/// A MarkerArray as [`encode_marker_array`] writes it (tests and Rust viewers).
pub fn decode_marker_array(bytes: &[u8]) -> Result<Vec<Marker>, CdrError> {
    let mut r = CdrReader::new(bytes)?;
    let count = r.u32("markers")? as usize;
    let bounded = |r: &CdrReader<'_>, what: &'static str, count: usize, size: usize| {
        if count.saturating_mul(size) > r.remaining() {
            Err(CdrError::Invalid {
                what,
                reason: format!("{count} elements in {} bytes", r.remaining()),
            })
        } else {
            Ok(())
        }
    };
    bounded(&r, "markers", count, 100)?;
    let mut markers = Vec::with_capacity(count);
    for _ in 0..count {
        r.header()?;
        let ns = r.string("ns")?;
        let id = r.i32("id")?;
        let kind = kind(r.i32("type")?)?;
        let action = match r.i32("action")? {
            0 => MarkerAction::Add,
            3 => MarkerAction::DeleteAll,
            other => {
                return Err(CdrError::Invalid {
                    what: "Marker.action",
                    reason: format!("{other} is not an action this bridge writes"),
                });
            }
        };
        let position_m = r.f64_array::<3>("pose.position")?;
        r.f64_array::<4>("pose.orientation")?;
        let scale_m = r.f64_array::<3>("scale")?;
        let mut rgba = [0.0; 4];
        for c in &mut rgba {
            *c = r.f32("color")?;
        }
        r.i32("lifetime.sec")?;
        r.u32("lifetime.nanosec")?;
        r.bool("frame_locked")?;
        let n = r.u32("points")? as usize;
        bounded(&r, "points", n, 24)?;
        let points_m = (0..n)
            .map(|_| r.f64_array::<3>("points"))
            .collect::<Result<Vec<_>, _>>()?;
        let n = r.u32("colors")? as usize;
        bounded(&r, "colors", n, 16)?;
        let mut colours = Vec::with_capacity(n);
        for _ in 0..n {
            let mut c = [0.0; 4];
            for v in &mut c {
                *v = r.f32("colors")?;
            }
            colours.push(c);
        }
        r.string("texture_resource")?;
        r.header()?;
        r.string("texture.format")?;
        r.byte_sequence("texture.data")?;
        let n = r.u32("uv_coordinates")? as usize;
        bounded(&r, "uv_coordinates", n, 8)?;
        for _ in 0..2 * n {
            r.f32("uv_coordinates")?;
        }
        let text = r.string("text")?;
        r.string("mesh_resource")?;
        r.string("mesh_file.filename")?;
        r.byte_sequence("mesh_file.data")?;
        r.bool("mesh_use_embedded_materials")?;
        markers.push(Marker {
            ns,
            id,
            kind,
            action,
            position_m,
            scale_m,
            rgba,
            points_m,
            colours,
            text,
        });
    }
    r.finish()?;
    Ok(markers)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_round_trip_and_a_lying_count_is_refused() {
        let stamp = Stamp::from_ns(3_000_000_001);
        let waypoints = [[0.5, -1.0], [1.0, -1.25], [2.0, 0.0]];
        let bytes = encode_path(stamp, "map", &waypoints);
        let (frame, back) = decode_path(&bytes).unwrap();
        assert_eq!(frame, "map");
        assert_eq!(back, waypoints);
        let mut lying = bytes.clone();
        lying[4 + 4 + 4 + 4 + 4..][..4].copy_from_slice(&1_000_000u32.to_le_bytes());
        assert!(decode_path(&lying).is_err());
        assert!(decode_path(&bytes[..bytes.len() - 1]).is_err());
        assert!(
            decode_path(&encode_path(stamp, "map", &[]))
                .unwrap()
                .1
                .is_empty()
        );
    }

    #[test]
    fn marker_arrays_round_trip() {
        let cube = Marker {
            ns: "nodes".into(),
            id: 7,
            kind: MarkerKind::Cube,
            action: MarkerAction::Add,
            position_m: [1.0, 2.0, 0.5],
            scale_m: [0.4, 0.3, 1.0],
            rgba: [0.1, 0.2, 0.3, 0.8],
            points_m: Vec::new(),
            colours: Vec::new(),
            text: String::new(),
        };
        let cells = Marker {
            ns: "frontiers".into(),
            id: 0,
            kind: MarkerKind::CubeList,
            points_m: vec![[0.0, 0.0, 0.0], [0.05, 0.0, 0.0]],
            colours: vec![[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 1.0]],
            ..cube.clone()
        };
        let label = Marker {
            kind: MarkerKind::TextViewFacing,
            text: "bed 7".into(),
            ..cube.clone()
        };
        let markers = vec![Marker::delete_all(), cube, cells, label];
        let bytes = encode_marker_array(Stamp::from_ns(5), "map", &markers);
        assert_eq!(decode_marker_array(&bytes).unwrap(), markers);
        assert!(decode_marker_array(&bytes[..bytes.len() - 2]).is_err());
    }
}
