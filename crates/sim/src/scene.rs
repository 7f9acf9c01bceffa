//! The scene format: a building as axis-aligned rooms, walls and objects, every solid an
//! oriented box (yaw about the world z axis) or, optionally, a triangle mesh (`MeshShape`:
//! inline vertices and triangles, or a file reference that the loader inlines) placed by a
//! pose and a scale. A mesh object keeps its `shape` box as its bounding box (what the
//! detector and the episode generator reason about); the renderer, the body and the
//! navigable grid use the mesh. Serialised as JSON (`docs/simulator.md`
//! documents every field); `Scene::from_json` refuses malformed or inconsistent files with
//! a message that names the offending element.
//!
//! World frame: z up, floor at z = 0, metres; yaw counter-clockwise from +x.

use std::collections::BTreeSet;

use serde::{Deserialize, Serialize};

use crate::colour::colour_rgb;
use crate::error::SceneError;

/// Version written into every scene file; readers refuse other versions.
pub const SCENE_FORMAT_VERSION: u32 = 1;
/// Largest floor plan side: bounds the renderer's and the navigable grid's memory.
pub const MAX_EXTENT_M: f64 = 400.0;
/// How far walls and objects may reach beyond the rooms' bounds.
pub const SOLID_MARGIN_M: f64 = 10.0;

/// A box of half extents `half_extents_m` (local x, y, z) centred at `centre_m` and turned
/// by `yaw_rad` about the world z axis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OrientedBox {
    pub centre_m: [f64; 3],
    pub half_extents_m: [f64; 3],
    #[serde(default)]
    pub yaw_rad: f64,
}

impl OrientedBox {
    /// A box resting on height `z_bottom_m` with full size `size_m` (x, y, z).
    pub fn resting(x_m: f64, y_m: f64, z_bottom_m: f64, size_m: [f64; 3], yaw_rad: f64) -> Self {
        Self {
            centre_m: [x_m, y_m, z_bottom_m + size_m[2] / 2.0],
            half_extents_m: [size_m[0] / 2.0, size_m[1] / 2.0, size_m[2] / 2.0],
            yaw_rad,
        }
    }

    pub fn z_min_m(&self) -> f64 {
        self.centre_m[2] - self.half_extents_m[2]
    }

    pub fn z_max_m(&self) -> f64 {
        self.centre_m[2] + self.half_extents_m[2]
    }

    /// The four footprint corners on the floor plane, counter-clockwise.
    pub fn footprint_corners(&self) -> [[f64; 2]; 4] {
        let (s, c) = self.yaw_rad.sin_cos();
        let [hx, hy, _] = self.half_extents_m;
        let local = [[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]];
        local.map(|[lx, ly]| {
            [
                self.centre_m[0] + c * lx - s * ly,
                self.centre_m[1] + s * lx + c * ly,
            ]
        })
    }

    /// Axis-aligned footprint bounds `([x_min, y_min], [x_max, y_max])`.
    pub fn footprint_aabb(&self) -> ([f64; 2], [f64; 2]) {
        let corners = self.footprint_corners();
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in corners {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (lo, hi)
    }

    /// Distance on the floor plane from `p` to the footprint (0 inside).
    pub fn footprint_distance_m(&self, p: [f64; 2]) -> f64 {
        let (s, c) = self.yaw_rad.sin_cos();
        let dx = p[0] - self.centre_m[0];
        let dy = p[1] - self.centre_m[1];
        let lx = c * dx + s * dy;
        let ly = -s * dx + c * dy;
        let ex = (lx.abs() - self.half_extents_m[0]).max(0.0);
        let ey = (ly.abs() - self.half_extents_m[1]).max(0.0);
        ex.hypot(ey)
    }

    /// Whether the world point lies inside the box (inclusive).
    pub fn contains(&self, p: [f64; 3]) -> bool {
        let (s, c) = self.yaw_rad.sin_cos();
        let dx = p[0] - self.centre_m[0];
        let dy = p[1] - self.centre_m[1];
        let lx = c * dx + s * dy;
        let ly = -s * dx + c * dy;
        lx.abs() <= self.half_extents_m[0]
            && ly.abs() <= self.half_extents_m[1]
            && (p[2] - self.centre_m[2]).abs() <= self.half_extents_m[2]
    }

    /// Points on the box (centre and shrunk corners), world frame: targets for
    /// visibility rays.
    pub fn sample_points(&self, shrink: f64) -> Vec<[f64; 3]> {
        let (s, c) = self.yaw_rad.sin_cos();
        let [hx, hy, hz] = self.half_extents_m.map(|h| h * shrink);
        let mut points = vec![self.centre_m];
        for sx in [-1.0, 1.0] {
            for sy in [-1.0, 1.0] {
                for sz in [-1.0, 1.0] {
                    let (lx, ly, lz) = (sx * hx, sy * hy, sz * hz);
                    points.push([
                        self.centre_m[0] + c * lx - s * ly,
                        self.centre_m[1] + s * lx + c * ly,
                        self.centre_m[2] + lz,
                    ]);
                }
            }
        }
        points
    }
}

/// An axis-aligned room footprint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Room {
    /// Unique within the scene, e.g. "kitchen" or "bedroom_2".
    pub name: String,
    /// Room type, e.g. "kitchen", "living room", "bedroom", "bathroom", "office", "hallway".
    pub kind: String,
    pub min_m: [f64; 2],
    pub max_m: [f64; 2],
    /// Palette colour of the floor (see `colour::PALETTE`).
    pub floor_colour: String,
}

impl Room {
    pub fn contains(&self, p: [f64; 2]) -> bool {
        p[0] >= self.min_m[0]
            && p[0] <= self.max_m[0]
            && p[1] >= self.min_m[1]
            && p[1] <= self.max_m[1]
    }
}

/// A solid part of the building (wall segment, door lintel), never a goal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Wall {
    pub shape: OrientedBox,
    pub colour: String,
}

/// A doorway: an opening in a wall the agent can pass (informational; the walls already
/// leave the gap).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Door {
    pub centre_m: [f64; 2],
    pub width_m: f64,
    /// The rooms the door joins.
    pub rooms: [String; 2],
}

/// Words a detector could see on an object.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Attributes {
    /// Palette colour name; also what the renderer paints.
    pub colour: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub material: Option<String>,
    /// "small" or "large" relative to the category's usual size, if notably so.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub size: Option<String>,
}

impl Attributes {
    /// Size, colour and material words in reading order ("large red wooden").
    pub fn words(&self) -> Vec<String> {
        let mut words = Vec::new();
        if let Some(size) = &self.size {
            words.push(size.clone());
        }
        words.push(self.colour.clone());
        if let Some(material) = &self.material {
            words.push(material.clone());
        }
        words
    }
}

/// A piece of furniture or a small object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneObject {
    /// Unique within the scene, e.g. "mug_3".
    pub id: String,
    /// Open-vocabulary category, lower case, e.g. "mug", "coffee table".
    pub category: String,
    pub attributes: Attributes,
    /// Name of the room the object stands in.
    pub room: String,
    /// Id of the object it rests on (a mug on a counter), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parent: Option<String>,
    pub shape: OrientedBox,
    /// The object's real shape; `shape` is then its bounding box (the mesh must lie inside
    /// it). Absent in box scenes, which therefore read and write exactly as before.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mesh: Option<MeshShape>,
}

/// Largest triangle count of one scene (all meshes together): bounds memory (≈ 60 bytes
/// a triangle once prepared) and the BVH build.
pub const MAX_SCENE_TRIANGLES: usize = 20_000_000;

/// Triangles in the mesh's own frame (z up, metres before `MeshPose::scale`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshData {
    pub vertices: Vec<[f32; 3]>,
    /// Vertex indices, counter-clockwise seen from outside (both sides render).
    pub triangles: Vec<[u32; 3]>,
    /// sRGB albedo per triangle (from OBJ/glTF materials); empty: the owner's palette
    /// colour everywhere.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub triangle_rgb: Vec<[u8; 3]>,
}

/// Where a mesh's triangles come from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum MeshSource {
    Inline(MeshData),
    /// An OBJ, glTF or GLB file, relative to the scene file. This crate does no I/O: the
    /// loader (`cgfm_scene_import::resolve_mesh_files`, which `cgfm` calls for every scene
    /// it reads) replaces it by `Inline`; an unresolved reference renders and blocks
    /// nothing, and `Scene::unresolved_mesh_files` lists them.
    File(MeshFile),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshFile {
    pub path: String,
    /// The file's up axis: "y" (glTF's convention and most OBJ exporters') or "z".
    #[serde(default = "default_up_axis")]
    pub up_axis: String,
}

fn default_up_axis() -> String {
    "y".into()
}

/// Mesh frame to world: `p_world = R_z(yaw) · (scale ⊙ p_mesh) + translation`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshPose {
    #[serde(default)]
    pub translation_m: [f64; 3],
    #[serde(default)]
    pub yaw_rad: f64,
    #[serde(default = "unit_scale")]
    pub scale: [f64; 3],
}

impl Default for MeshPose {
    fn default() -> Self {
        Self {
            translation_m: [0.0; 3],
            yaw_rad: 0.0,
            scale: unit_scale(),
        }
    }
}

fn unit_scale() -> [f64; 3] {
    [1.0; 3]
}

impl MeshPose {
    pub fn apply(&self, p: [f32; 3]) -> [f64; 3] {
        let (s, c) = self.yaw_rad.sin_cos();
        let q = [0, 1, 2].map(|k| f64::from(p[k]) * self.scale[k]);
        [
            c * q[0] - s * q[1] + self.translation_m[0],
            s * q[0] + c * q[1] + self.translation_m[1],
            q[2] + self.translation_m[2],
        ]
    }
}

/// A placed mesh.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshShape {
    pub source: MeshSource,
    #[serde(default)]
    pub pose: MeshPose,
}

impl MeshShape {
    /// World-frame vertices and the triangles (empty for an unresolved file).
    pub fn world_triangles(&self) -> (Vec<[f64; 3]>, &[[u32; 3]]) {
        match &self.source {
            MeshSource::Inline(data) => (
                data.vertices.iter().map(|&v| self.pose.apply(v)).collect(),
                &data.triangles,
            ),
            MeshSource::File(_) => (Vec::new(), &[]),
        }
    }

    pub fn triangle_count(&self) -> usize {
        match &self.source {
            MeshSource::Inline(data) => data.triangles.len(),
            MeshSource::File(_) => 0,
        }
    }
}

/// Mesh walls, floors and ceilings (an HM3D building's shell): structure, never a goal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StructureMesh {
    pub mesh: MeshShape,
    /// Palette colour where the mesh has no per-triangle colours.
    pub colour: String,
}

/// A whole building.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    pub format_version: u32,
    pub scene_id: String,
    /// Where the scene came from ("procedural seed 7", "ai2thor FloorPlan1").
    pub source: String,
    /// Ceiling height; walls are this tall.
    pub wall_height_m: f64,
    pub rooms: Vec<Room>,
    pub walls: Vec<Wall>,
    #[serde(default)]
    pub doors: Vec<Door>,
    pub objects: Vec<SceneObject>,
    /// Mesh walls/floors; absent in box scenes.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub structure_meshes: Vec<StructureMesh>,
}

impl Scene {
    /// Parses and validates a scene file's text.
    pub fn from_json(text: &str) -> Result<Self, SceneError> {
        let scene: Scene = serde_json::from_str(text).map_err(SceneError::Json)?;
        scene.validate()?;
        Ok(scene)
    }

    pub fn to_json(&self) -> String {
        // Serialising plain structs of numbers and strings cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Checks everything a renderer, body or episode generator relies on.
    pub fn validate(&self) -> Result<(), SceneError> {
        let invalid = |what: String| Err(SceneError::Invalid(what));
        if self.format_version != SCENE_FORMAT_VERSION {
            return invalid(format!(
                "format_version is {}, this build reads {SCENE_FORMAT_VERSION}",
                self.format_version
            ));
        }
        if self.scene_id.trim().is_empty() {
            return invalid("scene_id is empty".into());
        }
        if !(self.wall_height_m.is_finite() && self.wall_height_m > 0.5) {
            return invalid(format!(
                "wall_height_m must be > 0.5, got {}",
                self.wall_height_m
            ));
        }
        if self.rooms.is_empty() {
            return invalid("the scene has no rooms".into());
        }
        let mut room_names = BTreeSet::new();
        for room in &self.rooms {
            if !room_names.insert(room.name.as_str()) {
                return invalid(format!("room name '{}' is used twice", room.name));
            }
            let finite = room.min_m.iter().chain(&room.max_m).all(|v| v.is_finite());
            if !finite || room.max_m[0] <= room.min_m[0] || room.max_m[1] <= room.min_m[1] {
                return invalid(format!(
                    "room '{}': min_m {:?} must be below max_m {:?}",
                    room.name, room.min_m, room.max_m
                ));
            }
            if colour_rgb(&room.floor_colour).is_none() {
                return invalid(format!(
                    "room '{}': unknown floor_colour '{}'",
                    room.name, room.floor_colour
                ));
            }
        }
        for (i, wall) in self.walls.iter().enumerate() {
            check_box(&wall.shape).map_err(|e| SceneError::Invalid(format!("wall {i}: {e}")))?;
            if colour_rgb(&wall.colour).is_none() {
                return invalid(format!("wall {i}: unknown colour '{}'", wall.colour));
            }
        }
        let (lo, hi) = self.bounds_m();
        if hi[0] - lo[0] > MAX_EXTENT_M || hi[1] - lo[1] > MAX_EXTENT_M {
            return invalid(format!(
                "the rooms span {:.0} m × {:.0} m; at most {MAX_EXTENT_M} m is supported",
                hi[0] - lo[0],
                hi[1] - lo[1]
            ));
        }
        let outside = |b: &OrientedBox| {
            let (a, c) = b.footprint_aabb();
            a[0] < lo[0] - SOLID_MARGIN_M
                || a[1] < lo[1] - SOLID_MARGIN_M
                || c[0] > hi[0] + SOLID_MARGIN_M
                || c[1] > hi[1] + SOLID_MARGIN_M
        };
        if let Some(i) = self.walls.iter().position(|w| outside(&w.shape)) {
            return invalid(format!(
                "wall {i} lies more than {SOLID_MARGIN_M} m outside the rooms"
            ));
        }
        if let Some(o) = self.objects.iter().find(|o| outside(&o.shape)) {
            return invalid(format!(
                "object '{}' lies more than {SOLID_MARGIN_M} m outside the rooms",
                o.id
            ));
        }
        let mut ids = BTreeSet::new();
        for object in &self.objects {
            if object.id.trim().is_empty() {
                return invalid("an object has an empty id".into());
            }
            if !ids.insert(object.id.as_str()) {
                return invalid(format!("object id '{}' is used twice", object.id));
            }
        }
        for object in &self.objects {
            let name = &object.id;
            check_box(&object.shape)
                .map_err(|e| SceneError::Invalid(format!("object '{name}': {e}")))?;
            if object.category.trim().is_empty() {
                return invalid(format!("object '{name}': empty category"));
            }
            if colour_rgb(&object.attributes.colour).is_none() {
                return invalid(format!(
                    "object '{name}': unknown colour '{}'",
                    object.attributes.colour
                ));
            }
            if !room_names.contains(object.room.as_str()) {
                return invalid(format!("object '{name}': unknown room '{}'", object.room));
            }
            if let Some(parent) = &object.parent
                && (!ids.contains(parent.as_str()) || parent == name)
            {
                return invalid(format!("object '{name}': unknown parent '{parent}'"));
            }
            if let Some(mesh) = &object.mesh {
                check_mesh(mesh, Some(&object.shape))
                    .map_err(|e| SceneError::Invalid(format!("object '{name}': mesh: {e}")))?;
            }
        }
        for (i, structure) in self.structure_meshes.iter().enumerate() {
            check_mesh(&structure.mesh, None)
                .map_err(|e| SceneError::Invalid(format!("structure mesh {i}: {e}")))?;
            if colour_rgb(&structure.colour).is_none() {
                return invalid(format!(
                    "structure mesh {i}: unknown colour '{}'",
                    structure.colour
                ));
            }
            let (vertices, _) = structure.mesh.world_triangles();
            if vertices.iter().any(|v| {
                v[0] < lo[0] - SOLID_MARGIN_M
                    || v[1] < lo[1] - SOLID_MARGIN_M
                    || v[0] > hi[0] + SOLID_MARGIN_M
                    || v[1] > hi[1] + SOLID_MARGIN_M
            }) {
                return invalid(format!(
                    "structure mesh {i} lies more than {SOLID_MARGIN_M} m outside the rooms"
                ));
            }
        }
        let triangles: usize = self.meshes().map(MeshShape::triangle_count).sum();
        if triangles > MAX_SCENE_TRIANGLES {
            return invalid(format!(
                "the meshes hold {triangles} triangles; at most {MAX_SCENE_TRIANGLES} are supported"
            ));
        }
        Ok(())
    }

    /// Every mesh of the scene (objects' first, then structure).
    pub fn meshes(&self) -> impl Iterator<Item = &MeshShape> {
        self.objects
            .iter()
            .filter_map(|o| o.mesh.as_ref())
            .chain(self.structure_meshes.iter().map(|s| &s.mesh))
    }

    /// Every mesh, mutable (the loader inlines file references through this).
    pub fn meshes_mut(&mut self) -> impl Iterator<Item = &mut MeshShape> {
        self.objects
            .iter_mut()
            .filter_map(|o| o.mesh.as_mut())
            .chain(self.structure_meshes.iter_mut().map(|s| &mut s.mesh))
    }

    /// Paths of mesh files not yet inlined.
    pub fn unresolved_mesh_files(&self) -> Vec<String> {
        self.meshes()
            .filter_map(|m| match &m.source {
                MeshSource::File(f) => Some(f.path.clone()),
                MeshSource::Inline(_) => None,
            })
            .collect()
    }

    /// Floor-plan bounds over all rooms: `([x_min, y_min], [x_max, y_max])`.
    pub fn bounds_m(&self) -> ([f64; 2], [f64; 2]) {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for room in &self.rooms {
            for k in 0..2 {
                lo[k] = lo[k].min(room.min_m[k]);
                hi[k] = hi[k].max(room.max_m[k]);
            }
        }
        (lo, hi)
    }

    /// The room containing the floor point, if any (first match).
    pub fn room_at(&self, p: [f64; 2]) -> Option<&Room> {
        self.rooms.iter().find(|r| r.contains(p))
    }

    pub fn object(&self, id: &str) -> Option<&SceneObject> {
        self.objects.iter().find(|o| o.id == id)
    }

    /// Index of an object; renderer instance labels are `index + 1`.
    pub fn object_index(&self, id: &str) -> Option<usize> {
        self.objects.iter().position(|o| o.id == id)
    }

    /// Sorted, de-duplicated categories of the scene's objects.
    pub fn categories(&self) -> Vec<String> {
        let set: BTreeSet<&str> = self.objects.iter().map(|o| o.category.as_str()).collect();
        set.into_iter().map(str::to_owned).collect()
    }
}

fn check_box(b: &OrientedBox) -> Result<(), String> {
    let finite = b
        .centre_m
        .iter()
        .chain(&b.half_extents_m)
        .all(|v| v.is_finite())
        && b.yaw_rad.is_finite();
    if !finite {
        return Err("box has a non-finite number".into());
    }
    if b.half_extents_m.iter().any(|&h| h <= 0.0) {
        return Err(format!(
            "half_extents_m must be positive, got {:?}",
            b.half_extents_m
        ));
    }
    Ok(())
}

/// Checks an inline mesh (file references are checked when the loader inlines them):
/// finite pose and vertices, at least one triangle, indices in range, colours per
/// triangle if any, and every vertex inside `bounds` (an object's box, 1 mm slack).
fn check_mesh(mesh: &MeshShape, bounds: Option<&OrientedBox>) -> Result<(), String> {
    let pose = &mesh.pose;
    let pose_finite = pose
        .translation_m
        .iter()
        .chain(&pose.scale)
        .all(|v| v.is_finite())
        && pose.yaw_rad.is_finite();
    if !pose_finite {
        return Err("pose has a non-finite number".into());
    }
    if pose.scale.iter().any(|&k| k <= 0.0) {
        return Err(format!("scale must be positive, got {:?}", pose.scale));
    }
    let data = match &mesh.source {
        MeshSource::Inline(data) => data,
        MeshSource::File(file) => {
            if file.path.trim().is_empty() {
                return Err("file path is empty".into());
            }
            if file.up_axis != "y" && file.up_axis != "z" {
                return Err(format!(
                    "file '{}': up_axis must be \"y\" or \"z\", got '{}'",
                    file.path, file.up_axis
                ));
            }
            return Ok(());
        }
    };
    if data.triangles.is_empty() {
        return Err("has 0 triangles".into());
    }
    if let Some(i) = data
        .vertices
        .iter()
        .position(|v| v.iter().any(|c| !c.is_finite()))
    {
        return Err(format!("vertex {i} is not finite: {:?}", data.vertices[i]));
    }
    let n = data.vertices.len();
    if let Some(i) = data
        .triangles
        .iter()
        .position(|t| t.iter().any(|&k| k as usize >= n))
    {
        return Err(format!(
            "triangle {i} {:?} indexes past the {n} vertices",
            data.triangles[i]
        ));
    }
    if !data.triangle_rgb.is_empty() && data.triangle_rgb.len() != data.triangles.len() {
        return Err(format!(
            "triangle_rgb has {} colours for {} triangles",
            data.triangle_rgb.len(),
            data.triangles.len()
        ));
    }
    if let Some(b) = bounds {
        // The box grown by 1 mm; vertices on its faces are inside.
        let slack = OrientedBox {
            half_extents_m: b.half_extents_m.map(|h| h + 1e-3),
            ..*b
        };
        if let Some(i) = data
            .vertices
            .iter()
            .position(|&v| !slack.contains(pose.apply(v)))
        {
            return Err(format!(
                "vertex {i} lies at {:?}, outside the object's shape box",
                pose.apply(data.vertices[i])
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny_scene() -> Scene {
        Scene {
            format_version: SCENE_FORMAT_VERSION,
            scene_id: "tiny".into(),
            source: "test".into(),
            wall_height_m: 2.5,
            rooms: vec![Room {
                name: "kitchen".into(),
                kind: "kitchen".into(),
                min_m: [0.0, 0.0],
                max_m: [4.0, 3.0],
                floor_colour: "grey".into(),
            }],
            walls: vec![],
            doors: vec![],
            objects: vec![SceneObject {
                id: "mug_1".into(),
                category: "mug".into(),
                attributes: Attributes {
                    colour: "red".into(),
                    material: None,
                    size: None,
                },
                room: "kitchen".into(),
                parent: None,
                shape: OrientedBox::resting(1.0, 1.0, 0.0, [0.1, 0.1, 0.1], 0.0),
                mesh: None,
            }],
            structure_meshes: vec![],
        }
    }

    #[test]
    fn round_trips_through_json() {
        let scene = tiny_scene();
        let back = Scene::from_json(&scene.to_json()).expect("valid");
        assert_eq!(scene, back);
    }

    #[test]
    fn refuses_bad_files_with_a_clear_message() {
        let err = Scene::from_json("{ not json").expect_err("bad json");
        assert!(err.to_string().contains("JSON"), "{err}");

        let mut scene = tiny_scene();
        scene.objects[0].room = "garage".into();
        let err = Scene::from_json(&scene.to_json()).expect_err("unknown room");
        assert!(
            err.to_string().contains("mug_1") && err.to_string().contains("garage"),
            "{err}"
        );

        let mut scene = tiny_scene();
        scene.objects[0].shape.half_extents_m[1] = -0.1;
        let err = Scene::from_json(&scene.to_json()).expect_err("negative size");
        assert!(err.to_string().contains("half_extents_m"), "{err}");

        let mut scene = tiny_scene();
        scene.objects[0].attributes.colour = "ultraviolet".into();
        assert!(Scene::from_json(&scene.to_json()).is_err());

        let mut scene = tiny_scene();
        scene.objects[0].shape.centre_m[0] = 1e9;
        let err = Scene::from_json(&scene.to_json()).expect_err("far away");
        assert!(err.to_string().contains("outside the rooms"), "{err}");

        let mut scene = tiny_scene();
        scene.rooms[0].max_m = [1e6, 3.0];
        let err = Scene::from_json(&scene.to_json()).expect_err("huge");
        assert!(err.to_string().contains("at most"), "{err}");

        let text = tiny_scene()
            .to_json()
            .replace("\"scene_id\"", "\"scene_idx\"");
        let err = Scene::from_json(&text).expect_err("unknown key");
        assert!(err.to_string().contains("scene_idx"), "{err}");
    }

    fn mesh_scene() -> Scene {
        let mut scene = tiny_scene();
        scene.objects[0].mesh = Some(MeshShape {
            source: MeshSource::Inline(crate::shapes::box_mesh([0.05; 3], 1)),
            pose: MeshPose {
                translation_m: [1.0, 1.0, 0.05],
                ..MeshPose::default()
            },
        });
        scene
    }

    #[test]
    fn box_scenes_write_no_mesh_keys_and_mesh_scenes_round_trip() {
        let text = tiny_scene().to_json();
        assert!(!text.contains("mesh"), "{text}");
        let scene = mesh_scene();
        let back = Scene::from_json(&scene.to_json()).expect("valid");
        assert_eq!(scene, back);
    }

    #[test]
    fn refuses_bad_meshes_naming_the_element() {
        let with = |f: &dyn Fn(&mut MeshShape)| {
            let mut scene = mesh_scene();
            if let Some(m) = scene.objects[0].mesh.as_mut() {
                f(m);
            }
            Scene::from_json(&scene.to_json())
                .expect_err("bad mesh")
                .to_string()
        };
        fn data(m: &mut MeshShape) -> Option<&mut MeshData> {
            match &mut m.source {
                MeshSource::Inline(d) => Some(d),
                MeshSource::File(_) => None,
            }
        }
        let err = with(&|m| {
            if let Some(d) = data(m) {
                d.triangles.clear();
            }
        });
        assert!(
            err.contains("mug_1") && err.contains("0 triangles"),
            "{err}"
        );
        let err = with(&|m| {
            if let Some(d) = data(m) {
                d.triangles[3] = [0, 1, 99];
            }
        });
        assert!(err.contains("triangle 3") && err.contains("99"), "{err}");
        let err = with(&|m| m.pose.translation_m[0] = 2.0);
        assert!(err.contains("outside the object's shape box"), "{err}");
        let err = with(&|m| m.pose.scale = [1.0, 0.0, 1.0]);
        assert!(err.contains("scale"), "{err}");
        let err = with(&|m| {
            if let Some(d) = data(m) {
                d.triangle_rgb = vec![[1, 2, 3]];
            }
        });
        assert!(err.contains("triangle_rgb"), "{err}");
        // JSON has no NaN: a non-finite vertex arrives as null and fails to parse.
        let text = mesh_scene().to_json().replacen("-0.05,", "null,", 1);
        assert!(Scene::from_json(&text).is_err());
    }

    #[test]
    fn footprint_distance_respects_yaw() {
        let b = OrientedBox::resting(0.0, 0.0, 0.0, [2.0, 0.2, 1.0], std::f64::consts::FRAC_PI_2);
        // Turned 90°: long along y.
        assert!(b.footprint_distance_m([0.0, 0.9]) < 1e-12);
        assert!((b.footprint_distance_m([0.5, 0.0]) - 0.4).abs() < 1e-9);
    }
}
