//! A model file as named elements, and a model turned into a scene through a category
//! map (`cgfm scene import-mesh`).

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use cgfm_sim::colour::nearest_colour;
use cgfm_sim::scene::{
    Attributes, MeshData, MeshPose, MeshShape, MeshSource, OrientedBox, Room, SCENE_FORMAT_VERSION,
    Scene, SceneObject, StructureMesh,
};
use serde::Deserialize;

use crate::error::MeshImportError;
use crate::gltf_model::parse_gltf;
use crate::obj::parse_obj;

/// One named part of a model (OBJ `o`/`g`, glTF node): its own compact vertex list.
#[derive(Clone, Debug, PartialEq)]
pub struct Element {
    pub name: String,
    pub mesh: MeshData,
}

impl Element {
    /// Keeps only the vertices the triangles use, renumbered.
    pub fn from_indexed(
        name: String,
        vertices: &[[f32; 3]],
        triangles: &[[u32; 3]],
        colours: Vec<[u8; 3]>,
    ) -> Self {
        let mut map: BTreeMap<u32, u32> = BTreeMap::new();
        let mut compact = Vec::new();
        let triangles = triangles
            .iter()
            .map(|t| {
                t.map(|i| {
                    *map.entry(i).or_insert_with(|| {
                        compact.push(vertices[i as usize]);
                        compact.len() as u32 - 1
                    })
                })
            })
            .collect();
        Self {
            name,
            mesh: MeshData {
                vertices: compact,
                triangles,
                triangle_rgb: colours,
            },
        }
    }

    /// y-up (glTF, most OBJ exporters) to the simulator's z-up: (x, y, z) → (x, −z, y).
    pub fn y_up_to_z_up(&mut self) {
        for v in &mut self.mesh.vertices {
            *v = [v[0], -v[2], v[1]];
        }
    }
}

/// Reads an OBJ (`.obj`, its `mtllib`s next to it), glTF (`.gltf`) or GLB (`.glb`) file
/// and converts it to z-up (`up_axis` "y" or "z").
pub fn read_model(path: &Path, up_axis: &str) -> Result<Vec<Element>, MeshImportError> {
    let file = path.display().to_string();
    let io = |source| MeshImportError::Io {
        file: file.clone(),
        source,
    };
    let dir = path.parent().unwrap_or(Path::new("."));
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    let mut elements = match ext.as_str() {
        "obj" => {
            let text = std::fs::read_to_string(path).map_err(io)?;
            parse_obj(&file, &text, |lib| {
                std::fs::read_to_string(dir.join(lib)).ok()
            })?
        }
        "glb" | "gltf" => {
            let bytes = std::fs::read(path).map_err(io)?;
            parse_gltf(&file, &bytes, dir)?
        }
        _ => {
            return Err(MeshImportError::bad(
                &file,
                "unknown mesh format (expected .obj, .gltf or .glb)",
            ));
        }
    };
    match up_axis {
        "y" => elements.iter_mut().for_each(Element::y_up_to_z_up),
        "z" => {}
        other => {
            return Err(MeshImportError::bad(
                &file,
                format!("up axis must be \"y\" or \"z\", got '{other}'"),
            ));
        }
    }
    Ok(elements)
}

/// How `cgfm scene import-mesh` turns a model's elements into a scene (TOML).
#[derive(Clone, Debug, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CategoryMap {
    /// Element name → object category ("table" → "dining table").
    #[serde(default)]
    pub objects: BTreeMap<String, String>,
    /// Elements that are walls, floors or ceilings.
    #[serde(default)]
    pub structure: Vec<String>,
    /// "y" (default) or "z".
    #[serde(default)]
    pub up_axis: Option<String>,
    /// Kind of the one room the scene gets (default "living room").
    #[serde(default)]
    pub room_kind: Option<String>,
    /// Floor around the model's footprint (default 0).
    #[serde(default)]
    pub room_margin_m: Option<f64>,
}

impl CategoryMap {
    pub fn from_toml(file: &str, text: &str) -> Result<Self, MeshImportError> {
        toml::from_str(text).map_err(|e| MeshImportError::bad(file, e.to_string()))
    }
}

/// The (b − a) × (c − a) normal of a triangle: its length is twice the area.
pub(crate) fn triangle_normal(a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ]
}

/// Area-weighted mean colour of a mesh's triangles, as the nearest palette name.
fn dominant_colour(mesh: &MeshData) -> &'static str {
    let mut sum = [0f64; 3];
    let mut total = 0f64;
    for (t, rgb) in mesh.triangles.iter().zip(&mesh.triangle_rgb) {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize].map(f64::from));
        let n = triangle_normal(a, b, c);
        let area = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        for k in 0..3 {
            sum[k] += area * f64::from(rgb[k]);
        }
        total += area;
    }
    if total <= 0.0 {
        return "grey";
    }
    nearest_colour(sum.map(|s| (s / total).round().clamp(0.0, 255.0) as u8))
}

/// Axis-aligned bounds of vertices.
pub(crate) fn bounds(vertices: impl Iterator<Item = [f32; 3]>) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for v in vertices {
        for k in 0..3 {
            lo[k] = lo[k].min(f64::from(v[k]));
            hi[k] = hi[k].max(f64::from(v[k]));
        }
    }
    (lo, hi)
}

/// One room holding the model: elements named in `map.objects` become objects (their
/// axis-aligned bounds as `shape`), `map.structure` structure meshes; any other element
/// is refused by name. The model is lifted so its lowest point is on the floor (z = 0).
pub fn model_scene(
    file: &str,
    scene_id: &str,
    mut elements: Vec<Element>,
    map: &CategoryMap,
) -> Result<Scene, MeshImportError> {
    let bad = |what: String| MeshImportError::bad(file, what);
    let structure: BTreeSet<&str> = map.structure.iter().map(String::as_str).collect();
    for e in &elements {
        if !map.objects.contains_key(&e.name) && !structure.contains(e.name.as_str()) {
            return Err(bad(format!(
                "element '{}' has no category in the category map (add it under [objects] or to structure)",
                e.name
            )));
        }
    }
    let (lo, hi) = bounds(
        elements
            .iter()
            .flat_map(|e| e.mesh.vertices.iter().copied()),
    );
    let lift = -lo[2] as f32;
    for e in &mut elements {
        for v in &mut e.mesh.vertices {
            v[2] += lift;
        }
    }
    let margin = map.room_margin_m.unwrap_or(0.0);
    if !(margin.is_finite() && margin >= 0.0) {
        return Err(bad(format!("room_margin_m must be ≥ 0, got {margin}")));
    }
    let room = Room {
        name: "room".into(),
        kind: map
            .room_kind
            .clone()
            .unwrap_or_else(|| "living room".into()),
        min_m: [lo[0] - margin, lo[1] - margin],
        max_m: [hi[0] + margin, hi[1] + margin],
        floor_colour: "grey".into(),
    };
    let mut objects = Vec::new();
    let mut structure_meshes = Vec::new();
    let mut ids = BTreeSet::new();
    for e in elements {
        let colour = dominant_colour(&e.mesh).to_owned();
        let shape_mesh = MeshShape {
            source: MeshSource::Inline(e.mesh),
            pose: MeshPose::default(),
        };
        let Some(category) = map.objects.get(&e.name) else {
            structure_meshes.push(StructureMesh {
                mesh: shape_mesh,
                colour,
            });
            continue;
        };
        let MeshSource::Inline(data) = &shape_mesh.source else {
            continue;
        };
        let (a, b) = bounds(data.vertices.iter().copied());
        // Flat elements get 5 mm of thickness: a box needs positive extents.
        let half = [0, 1, 2].map(|k| ((b[k] - a[k]) / 2.0).max(0.005));
        let centre = [0, 1, 2].map(|k| (a[k] + b[k]) / 2.0);
        let mut id = e.name.replace(char::is_whitespace, "_");
        let mut n = 2;
        while !ids.insert(id.clone()) {
            id = format!("{}_{n}", e.name);
            n += 1;
        }
        objects.push(SceneObject {
            id,
            category: category.clone(),
            attributes: Attributes {
                colour,
                material: None,
                size: None,
            },
            room: "room".into(),
            parent: None,
            shape: OrientedBox {
                centre_m: centre,
                half_extents_m: half,
                yaw_rad: 0.0,
            },
            mesh: Some(shape_mesh),
        });
    }
    let scene = Scene {
        format_version: SCENE_FORMAT_VERSION,
        scene_id: scene_id.into(),
        source: format!("mesh import {file}"),
        wall_height_m: (hi[2] - lo[2]).max(2.5),
        rooms: vec![room],
        walls: vec![],
        doors: vec![],
        objects,
        structure_meshes,
    };
    scene.validate().map_err(|source| MeshImportError::Scene {
        file: file.into(),
        source,
    })?;
    Ok(scene)
}
