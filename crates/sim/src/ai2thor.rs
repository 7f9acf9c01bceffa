//! Importer for AI2-THOR's hand-designed rooms, from `ai2thor-object-metadata.json` of the
//! PyPI `procthor` wheel (0.0.1.dev2): `{group: [scene: [object metadata]]}` with groups
//! `kitchens`, `living_rooms`, `bedrooms`, `bathrooms` (30 each) and `robothor` (75).
//!
//! Conversion: Unity's left-handed y-up frame (x, y, z) becomes cgfm's right-handed z-up
//! frame (x, z, y); Unity yaw (clockwise seen from above) becomes −yaw. Objects with an
//! oriented bounding box keep their yaw, the others their axis-aligned box. The file has
//! no walls: each scene becomes one room whose extent is the `Floor` object's box (or,
//! without a floor, the objects' footprint with a margin), closed by four walls.
//! Colours are not in the file: each type gets a typical colour word.

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::colour::PALETTE;
use crate::error::ImportError;
use crate::scene::{Attributes, OrientedBox, Room, SCENE_FORMAT_VERSION, Scene, SceneObject, Wall};

const WALL_HEIGHT_M: f64 = 2.8;
const WALL_THICKNESS_M: f64 = 0.1;

#[derive(Debug, Deserialize)]
struct Vec3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Debug, Deserialize)]
struct Aabb {
    center: Vec3,
    size: Vec3,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct Obb {
    corner_points: Vec<[f64; 3]>,
}

#[derive(Debug, Deserialize)]
#[serde(rename_all = "camelCase")]
struct ThorObject {
    object_id: String,
    object_type: String,
    rotation: Vec3,
    axis_aligned_bounding_box: Aabb,
    #[serde(default)]
    object_oriented_bounding_box: Option<Obb>,
    #[serde(default)]
    parent_receptacles: Option<Vec<String>>,
    #[serde(default)]
    salient_materials: Option<Vec<String>>,
}

/// "CounterTop" → "counter top", "TVStand" → "tv stand".
pub fn category_of(object_type: &str) -> String {
    let chars: Vec<char> = object_type.chars().collect();
    let mut out = String::new();
    for (i, &c) in chars.iter().enumerate() {
        let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
        let prev_lower = i > 0 && chars[i - 1].is_lowercase();
        if i > 0 && c.is_uppercase() && (prev_lower || next_lower) {
            out.push(' ');
        }
        out.extend(c.to_lowercase());
    }
    out
}

fn material_word(m: &str) -> Option<String> {
    Some(
        match m {
            "Wood" => "wooden",
            "Metal" => "metal",
            "Plastic" => "plastic",
            "Fabric" => "fabric",
            "Glass" => "glass",
            "Paper" => "paper",
            "Ceramic" => "ceramic",
            "Stone" => "stone",
            "Rubber" => "rubber",
            "Leather" => "leather",
            "Wax" => "wax",
            _ => return None,
        }
        .to_owned(),
    )
}

/// A typical colour for an AI2-THOR type (the file has none); unknown types get a
/// stable palette colour from their name.
fn colour_of(object_type: &str) -> String {
    let c = match object_type {
        "Apple" | "Tomato" | "BasketBall" => "red",
        "Lettuce" | "HousePlant" => "green",
        "Bread" | "Potato" | "Egg" | "Box" => "tan",
        "Fridge" | "Toilet" | "Bathtub" | "BathtubBasin" | "Sink" | "SinkBasin" | "ToiletPaper"
        | "Pillow" | "Plate" | "Towel" | "HandTowel" | "TissueBox" => "white",
        "Cabinet" | "Drawer" | "Dresser" | "DiningTable" | "CoffeeTable" | "SideTable" | "Desk"
        | "Shelf" | "ShelvingUnit" | "TVStand" | "Chair" | "Stool" => "brown",
        "CounterTop" | "Floor" => "grey",
        "Television" | "Laptop" | "CellPhone" | "RemoteControl" | "Desktop" | "Pan"
        | "Microwave" | "CoffeeMachine" => "black",
        "Faucet" | "Pot" | "Kettle" | "Toaster" | "Knife" | "Fork" | "Spoon" | "ButterKnife"
        | "Ladle" | "Spatula" | "StoveBurner" | "StoveKnob" | "GarbageCan" => "silver",
        "Sofa" | "ArmChair" | "Ottoman" => "blue",
        "Bed" => "beige",
        "Book" => "maroon",
        "Mug" | "Cup" | "Vase" => "teal",
        "Bottle" | "WineBottle" => "olive",
        "Window" | "Mirror" | "ShowerGlass" | "ShowerDoor" => "cream",
        _ => {
            let h = object_type
                .bytes()
                .fold(7u32, |h, b| h.wrapping_mul(31).wrapping_add(u32::from(b)));
            PALETTE[h as usize % PALETTE.len()].0
        }
    };
    c.to_owned()
}

fn room_kind(group: &str) -> &'static str {
    match group {
        "kitchens" => "kitchen",
        "living_rooms" => "living room",
        "bedrooms" => "bedroom",
        "bathrooms" => "bathroom",
        _ => "apartment",
    }
}

/// Unity (x, y, z) → cgfm (x, z, y).
fn to_z_up(p: [f64; 3]) -> [f64; 3] {
    [p[0], p[2], p[1]]
}

fn object_box(o: &ThorObject) -> OrientedBox {
    let a = &o.axis_aligned_bounding_box;
    let aabb = OrientedBox {
        centre_m: to_z_up([a.center.x, a.center.y, a.center.z]),
        half_extents_m: [a.size.x / 2.0, a.size.z / 2.0, a.size.y / 2.0].map(|h| h.max(0.005)),
        yaw_rad: 0.0,
    };
    let Some(obb) = o
        .object_oriented_bounding_box
        .as_ref()
        .filter(|b| b.corner_points.len() == 8)
    else {
        return aabb;
    };
    let yaw = -o.rotation.y.to_radians();
    let (s, c) = yaw.sin_cos();
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &obb.corner_points {
        let q = to_z_up(*p);
        let local = [c * q[0] + s * q[1], -s * q[0] + c * q[1], q[2]];
        for k in 0..3 {
            lo[k] = lo[k].min(local[k]);
            hi[k] = hi[k].max(local[k]);
        }
    }
    if !lo.iter().chain(&hi).all(|v| v.is_finite()) {
        return aabb;
    }
    let mid = [
        (lo[0] + hi[0]) / 2.0,
        (lo[1] + hi[1]) / 2.0,
        (lo[2] + hi[2]) / 2.0,
    ];
    OrientedBox {
        centre_m: [c * mid[0] - s * mid[1], s * mid[0] + c * mid[1], mid[2]],
        half_extents_m: [
            (hi[0] - lo[0]) / 2.0,
            (hi[1] - lo[1]) / 2.0,
            (hi[2] - lo[2]) / 2.0,
        ]
        .map(|h| h.max(0.005)),
        yaw_rad: yaw,
    }
}

/// Converts every scene of the metadata file (`limit`: only the first N in file order).
pub fn import_metadata(text: &str, limit: Option<usize>) -> Result<Vec<Scene>, ImportError> {
    let value: serde_json::Value = serde_json::from_str(text).map_err(ImportError::Json)?;
    let groups = value
        .as_object()
        .ok_or_else(|| ImportError::Shape("top level is not an object of scene groups".into()))?;
    let mut scenes = Vec::new();
    for (group, list) in groups {
        let list = list.as_array().ok_or_else(|| {
            ImportError::Shape(format!("group '{group}' is not a list of scenes"))
        })?;
        for (i, raw) in list.iter().enumerate() {
            if limit.is_some_and(|n| scenes.len() >= n) {
                return Ok(scenes);
            }
            let objects: Vec<ThorObject> = serde_json::from_value(raw.clone())
                .map_err(|e| ImportError::Shape(format!("{group}[{i}]: {e}")))?;
            scenes.push(convert(group, i, &objects)?);
        }
    }
    Ok(scenes)
}

fn convert(group: &str, index: usize, objects: &[ThorObject]) -> Result<Scene, ImportError> {
    let scene_id = format!("ai2thor_{group}_{index:02}");
    let kind = room_kind(group);
    let floor = objects
        .iter()
        .find(|o| o.object_type == "Floor")
        .map(object_box);
    let (lo, hi) = match floor {
        Some(f) => f.footprint_aabb(),
        None => {
            let mut lo = [f64::INFINITY; 2];
            let mut hi = [f64::NEG_INFINITY; 2];
            for o in objects {
                let (a, b) = object_box(o).footprint_aabb();
                for k in 0..2 {
                    lo[k] = lo[k].min(a[k] - 0.5);
                    hi[k] = hi[k].max(b[k] + 0.5);
                }
            }
            (lo, hi)
        }
    };
    if !(lo[0] < hi[0] && lo[1] < hi[1]) {
        return Err(ImportError::Shape(format!(
            "{group}[{index}]: no extent (no objects)"
        )));
    }
    let room_name = kind.replace(' ', "_");
    let rooms = vec![Room {
        name: room_name.clone(),
        kind: kind.to_owned(),
        min_m: lo,
        max_m: hi,
        floor_colour: if kind == "bathroom" || kind == "kitchen" {
            "grey".into()
        } else {
            "tan".into()
        },
    }];
    let t = WALL_THICKNESS_M;
    let (cx, cy) = ((lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0);
    let (w, d) = (hi[0] - lo[0] + 2.0 * t, hi[1] - lo[1] + 2.0 * t);
    let wall = |x: f64, y: f64, sx: f64, sy: f64| Wall {
        shape: OrientedBox::resting(x, y, 0.0, [sx, sy, WALL_HEIGHT_M], 0.0),
        colour: "cream".into(),
    };
    let walls = vec![
        wall(cx, lo[1] - t / 2.0, w, t),
        wall(cx, hi[1] + t / 2.0, w, t),
        wall(lo[0] - t / 2.0, cy, t, d),
        wall(hi[0] + t / 2.0, cy, t, d),
    ];
    let mut counters: BTreeMap<String, usize> = BTreeMap::new();
    let mut ids: BTreeMap<&str, String> = BTreeMap::new();
    for o in objects.iter().filter(|o| o.object_type != "Floor") {
        let category = category_of(&o.object_type);
        let n = counters.entry(category.clone()).or_insert(0);
        *n += 1;
        ids.insert(
            o.object_id.as_str(),
            format!("{}_{}", category.replace(' ', "_"), n),
        );
    }
    let mut out = Vec::new();
    for o in objects.iter().filter(|o| o.object_type != "Floor") {
        let Some(id) = ids.get(o.object_id.as_str()) else {
            continue;
        };
        let parent = o
            .parent_receptacles
            .as_ref()
            .and_then(|p| p.first())
            .and_then(|p| ids.get(p.as_str()))
            .filter(|p| *p != id)
            .cloned();
        let material = o
            .salient_materials
            .as_ref()
            .and_then(|m| m.iter().find_map(|m| material_word(m)));
        out.push(SceneObject {
            id: id.clone(),
            category: category_of(&o.object_type),
            attributes: Attributes {
                colour: colour_of(&o.object_type),
                material,
                size: None,
            },
            room: room_name.clone(),
            parent,
            shape: object_box(o),
            mesh: None,
        });
    }
    let scene = Scene {
        format_version: SCENE_FORMAT_VERSION,
        scene_id: scene_id.clone(),
        source: format!(
            "AI2-THOR via procthor 0.0.1.dev2 ai2thor-object-metadata.json {group}[{index}]"
        ),
        wall_height_m: WALL_HEIGHT_M,
        rooms,
        walls,
        doors: Vec::new(),
        objects: out,
        structure_meshes: vec![],
    };
    scene
        .validate()
        .map_err(|e| ImportError::Shape(format!("{scene_id}: converted scene is invalid: {e}")))?;
    Ok(scene)
}

#[cfg(test)]
mod tests {
    use super::*;

    const FIXTURE: &str = include_str!("../tests/fixtures/ai2thor-object-metadata.excerpt.json");

    #[test]
    fn category_words() {
        assert_eq!(category_of("CounterTop"), "counter top");
        assert_eq!(category_of("TVStand"), "tv stand");
        assert_eq!(category_of("Mug"), "mug");
        assert_eq!(category_of("CD"), "cd");
    }

    #[test]
    fn imports_the_fixture_excerpt() {
        let scenes = import_metadata(FIXTURE, None).expect("fixture imports");
        assert_eq!(scenes.len(), 2);
        let kitchen = scenes
            .iter()
            .find(|s| s.rooms[0].kind == "kitchen")
            .expect("a kitchen");
        kitchen.validate().expect("valid");
        assert_eq!(kitchen.walls.len(), 4);
        // The kitchen's floor box (Unity centre x 0.015, z −0.2; size 4.83 × 5.4).
        let room = &kitchen.rooms[0];
        assert!(
            (room.min_m[0] - (0.015 - 2.415)).abs() < 1e-3
                && (room.max_m[1] - (-0.2 + 2.7)).abs() < 1e-3,
            "{room:?}"
        );
        // The mug stands on a counter top, 0.9 m up (Unity y → z).
        let mug = kitchen
            .objects
            .iter()
            .find(|o| o.category == "mug")
            .expect("a mug");
        let parent = kitchen
            .object(mug.parent.as_deref().expect("parent"))
            .expect("parent exists");
        assert_eq!(parent.category, "counter top");
        assert!(
            (mug.shape.z_min_m() - 0.9).abs() < 0.02,
            "{}",
            mug.shape.z_min_m()
        );
        assert_eq!(mug.attributes.material.as_deref(), Some("ceramic"));
        // Every object lies inside the room's walls, give or take a few centimetres.
        for o in &kitchen.objects {
            let (a, b) = o.shape.footprint_aabb();
            assert!(
                a[0] > room.min_m[0] - 0.3 && b[1] < room.max_m[1] + 0.3,
                "{} outside",
                o.id
            );
        }
        assert!(scenes.iter().all(|s| s.objects.len() >= 10));
        assert_eq!(import_metadata(FIXTURE, Some(1)).expect("limit").len(), 1);
    }

    #[test]
    fn refuses_malformed_metadata() {
        assert!(matches!(
            import_metadata("{", None),
            Err(ImportError::Json(_))
        ));
        let err = import_metadata("[1, 2]", None).expect_err("not an object");
        assert!(err.to_string().contains("scene groups"), "{err}");
        let err = import_metadata(r#"{"kitchens": [[{"objectType": "Mug"}]]}"#, None)
            .expect_err("missing fields");
        assert!(err.to_string().contains("kitchens[0]"), "{err}");
    }
}
