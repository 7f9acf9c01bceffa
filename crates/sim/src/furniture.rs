//! Real shapes for procedural furniture: tables and desks on legs, chairs with a seat and a
//! back, sofas and armchairs with a seat, a back and arms, and round things (lamps, plants,
//! bins, mugs, bottles, vases) as surfaces of revolution. Each mesh lies inside its
//! object's box, which stays what the detector, the viewpoint sampler and the descriptions
//! reason about; the renderer, the body and the ground-truth grid use the triangles.
//!
//! [`shape_furniture`] runs after a house is generated and draws no random numbers, so a
//! house's layout, objects and ids are those of its box version for the same seed, and the
//! shapes are a function of the boxes (deterministic per seed). Objects it has no shape
//! for (beds, counters, wardrobes, books, laptops) stay boxes.

use crate::scene::{MeshData, MeshPose, MeshShape, MeshSource, OrientedBox, Scene, SceneObject};

/// Which shapes a generated house's furniture has.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum FurnitureShapes {
    /// Every object is its box (the original houses, bit for bit).
    #[default]
    Boxes,
    /// Tables on legs, chairs, sofas and round objects as meshes ([`shape_furniture`]).
    Meshes,
}

impl FurnitureShapes {
    pub const ALL: [FurnitureShapes; 2] = [FurnitureShapes::Boxes, FurnitureShapes::Meshes];

    pub fn name(self) -> &'static str {
        match self {
            FurnitureShapes::Boxes => "box",
            FurnitureShapes::Meshes => "mesh",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Applies these shapes to a generated house.
    pub fn apply(self, scene: &mut Scene) {
        if self == FurnitureShapes::Meshes {
            shape_furniture(scene);
        }
    }
}

/// Sides of a surface of revolution: enough for a round silhouette at the camera's
/// resolution, few enough that a house stays around 10k triangles.
const ROUND_SIDES: u32 = 12;
/// Leg cross-section of tables and chairs (m), and how far legs sit in from the edge.
const LEG_M: f64 = 0.05;
const LEG_INSET_M: f64 = 0.02;
/// Table tops and chair seats (m).
const SLAB_M: f64 = 0.04;

/// What shape a category gets.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    /// Four legs under a top slab (small objects stand on the top, as on the box).
    Table,
    /// Four legs, a seat at half height and a back on the side away from its table.
    Chair,
    /// A disc base, a column, a seat and a back.
    OfficeChair,
    /// A seat block, a back along the wall and two arms.
    Sofa,
    /// A surface of revolution: rings of (height fraction, radius fraction).
    Round(&'static [(f64, f64)]),
}

const CYLINDER: &[(f64, f64)] = &[(0.0, 1.0), (1.0, 1.0)];
const TAPERED: &[(f64, f64)] = &[(0.0, 0.8), (1.0, 1.0)];
const BOWL: &[(f64, f64)] = &[(0.0, 0.55), (0.5, 0.85), (1.0, 1.0)];
const BOTTLE: &[(f64, f64)] = &[(0.0, 1.0), (0.6, 1.0), (0.75, 0.4), (1.0, 0.35)];
const VASE: &[(f64, f64)] = &[(0.0, 0.6), (0.4, 1.0), (0.8, 0.5), (1.0, 0.7)];
const PLANT: &[(f64, f64)] = &[
    (0.0, 0.45),
    (0.3, 0.55),
    (0.32, 0.75),
    (0.6, 1.0),
    (0.85, 0.8),
    (1.0, 0.25),
];
const FLOOR_LAMP: &[(f64, f64)] = &[
    (0.0, 0.9),
    (0.03, 0.9),
    (0.03, 0.1),
    (0.72, 0.1),
    (0.72, 1.0),
    (1.0, 0.6),
];
const TABLE_LAMP: &[(f64, f64)] = &[
    (0.0, 0.6),
    (0.08, 0.6),
    (0.08, 0.12),
    (0.5, 0.12),
    (0.5, 1.0),
    (1.0, 0.65),
];
const COAT_RACK: &[(f64, f64)] = &[
    (0.0, 1.0),
    (0.04, 1.0),
    (0.04, 0.1),
    (0.9, 0.1),
    (0.9, 0.6),
    (1.0, 0.6),
];

fn kind_of(category: &str) -> Option<Kind> {
    Some(match category {
        "dining table" | "desk" | "coffee table" | "side table" => Kind::Table,
        "chair" => Kind::Chair,
        "office chair" => Kind::OfficeChair,
        "sofa" | "armchair" => Kind::Sofa,
        "trash can" | "laundry basket" => Kind::Round(TAPERED),
        "potted plant" | "plant" => Kind::Round(PLANT),
        "floor lamp" => Kind::Round(FLOOR_LAMP),
        "table lamp" => Kind::Round(TABLE_LAMP),
        "coat rack" => Kind::Round(COAT_RACK),
        "mug" | "candle" | "toilet paper" | "pot" => Kind::Round(CYLINDER),
        "bowl" | "fruit bowl" | "plate" => Kind::Round(BOWL),
        "bottle" | "soap bottle" => Kind::Round(BOTTLE),
        "vase" => Kind::Round(VASE),
        _ => return None,
    })
}

/// Gives every object of a known kind its mesh, and puts what rests on a sofa or an
/// armchair on its seat (the box's top is the top of the back).
pub fn shape_furniture(scene: &mut Scene) {
    let boxes: Vec<(String, String, String, OrientedBox)> = scene
        .objects
        .iter()
        .map(|o| (o.id.clone(), o.category.clone(), o.room.clone(), o.shape))
        .collect();
    let mut seats: Vec<(String, Seat)> = Vec::new();
    for object in &mut scene.objects {
        let Some(kind) = kind_of(&object.category) else {
            continue;
        };
        let back = match kind {
            Kind::Chair | Kind::OfficeChair => Some(chair_back_side(object, &boxes)),
            Kind::Sofa => Some(wall_side(
                object,
                scene.rooms.iter().find(|r| r.name == object.room),
            )),
            _ => None,
        };
        let (mesh, seat) = build(kind, object.shape.half_extents_m, back);
        if let Some(seat) = seat {
            seats.push((object.id.clone(), seat));
        }
        object.mesh = Some(MeshShape {
            source: MeshSource::Inline(mesh),
            pose: MeshPose {
                translation_m: object.shape.centre_m,
                yaw_rad: object.shape.yaw_rad,
                scale: [1.0; 3],
            },
        });
    }
    for object in &mut scene.objects {
        let Some(parent) = object.parent.as_deref() else {
            continue;
        };
        let Some((_, seat)) = seats.iter().find(|(id, _)| id == parent) else {
            continue;
        };
        let Some(parent_box) = boxes.iter().find(|(id, ..)| id == parent).map(|(.., b)| *b) else {
            continue;
        };
        onto_seat(object, &parent_box, seat);
    }
}

/// A side of a box in its own frame: local axis 0 (x) or 1 (y), sign ±1.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Side {
    axis: usize,
    sign: f64,
}

/// The free part of a seat in the seat object's frame, and its height above the box's
/// bottom: where a pillow on a sofa rests.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Seat {
    lo: [f64; 2],
    hi: [f64; 2],
    top_m: f64,
}

/// The side of a chair away from the nearest table or desk of its room (chairs stand
/// beside them, facing in).
fn chair_back_side(chair: &SceneObject, boxes: &[(String, String, String, OrientedBox)]) -> Side {
    let nearest = boxes
        .iter()
        .filter(|(_, category, room, _)| {
            *room == chair.room && matches!(category.as_str(), "dining table" | "desk")
        })
        .map(|(.., b)| b.centre_m)
        .min_by(|a, b| {
            let d = |p: &[f64; 3]| {
                (p[0] - chair.shape.centre_m[0]).hypot(p[1] - chair.shape.centre_m[1])
            };
            d(a).total_cmp(&d(b))
        });
    match nearest {
        Some(table) => {
            let toward = local_direction(&chair.shape, [table[0], table[1]]);
            let side = dominant_side(toward);
            Side {
                axis: side.axis,
                sign: -side.sign,
            }
        }
        None => Side { axis: 1, sign: 1.0 },
    }
}

/// The side of a sofa nearest its room's wall (sofas stand against one).
fn wall_side(object: &SceneObject, room: Option<&crate::scene::Room>) -> Side {
    let Some(room) = room else {
        return Side { axis: 1, sign: 1.0 };
    };
    let (s, c) = object.shape.yaw_rad.sin_cos();
    let [hx, hy, _] = object.shape.half_extents_m;
    let sides = [
        Side { axis: 0, sign: 1.0 },
        Side {
            axis: 0,
            sign: -1.0,
        },
        Side { axis: 1, sign: 1.0 },
        Side {
            axis: 1,
            sign: -1.0,
        },
    ];
    let gap = |side: &Side| {
        let (lx, ly) = if side.axis == 0 {
            (side.sign * hx, 0.0)
        } else {
            (0.0, side.sign * hy)
        };
        let x = object.shape.centre_m[0] + c * lx - s * ly;
        let y = object.shape.centre_m[1] + s * lx + c * ly;
        (x - room.min_m[0])
            .min(room.max_m[0] - x)
            .min(y - room.min_m[1])
            .min(room.max_m[1] - y)
    };
    sides
        .into_iter()
        .min_by(|a, b| gap(a).total_cmp(&gap(b)))
        .unwrap_or(Side { axis: 1, sign: 1.0 })
}

/// `p` (world, floor plane) in the box's own frame, relative to its centre.
fn local_direction(b: &OrientedBox, p: [f64; 2]) -> [f64; 2] {
    let (s, c) = b.yaw_rad.sin_cos();
    let (dx, dy) = (p[0] - b.centre_m[0], p[1] - b.centre_m[1]);
    [c * dx + s * dy, -s * dx + c * dy]
}

fn dominant_side(v: [f64; 2]) -> Side {
    if v[0].abs() >= v[1].abs() {
        Side {
            axis: 0,
            sign: if v[0] >= 0.0 { 1.0 } else { -1.0 },
        }
    } else {
        Side {
            axis: 1,
            sign: if v[1] >= 0.0 { 1.0 } else { -1.0 },
        }
    }
}

/// The mesh of `kind` in its box's frame (centred, z from −h to +h), and its seat if it
/// has one that things rest on.
fn build(kind: Kind, half: [f64; 3], back: Option<Side>) -> (MeshData, Option<Seat>) {
    let mut mesh = Builder::default();
    let [hx, hy, hz] = half;
    let bottom = -hz;
    let height = 2.0 * hz;
    let mut seat = None;
    match kind {
        Kind::Table => {
            let slab = SLAB_M.min(0.15 * height);
            mesh.cuboid([-hx, -hy, hz - slab], [hx, hy, hz]);
            legs(&mut mesh, hx, hy, bottom, hz - slab);
        }
        Kind::Chair => {
            let back = back.unwrap_or(Side { axis: 1, sign: 1.0 });
            let seat_top = bottom + 0.5 * height;
            mesh.cuboid([-hx, -hy, seat_top - SLAB_M], [hx, hy, seat_top]);
            legs(&mut mesh, hx, hy, bottom, seat_top - SLAB_M);
            let (lo, hi) = strip([hx, hy], back, LEG_M);
            mesh.cuboid([lo[0], lo[1], seat_top], [hi[0], hi[1], hz]);
        }
        Kind::OfficeChair => {
            let back = back.unwrap_or(Side { axis: 1, sign: 1.0 });
            let seat_top = bottom + 0.5 * height;
            let base = 0.06 * height;
            mesh.lathe(
                [0.0, 0.0],
                [hx, hy],
                bottom,
                base,
                &[(0.0, 1.0), (1.0, 1.0)],
            );
            mesh.lathe(
                [0.0, 0.0],
                [hx, hy],
                bottom + base,
                seat_top - 0.08 - (bottom + base),
                &[(0.0, 0.08), (1.0, 0.08)],
            );
            mesh.cuboid(
                [-hx * 0.85, -hy * 0.85, seat_top - 0.08],
                [hx * 0.85, hy * 0.85, seat_top],
            );
            let (lo, hi) = strip([hx * 0.85, hy * 0.85], back, 0.06);
            mesh.cuboid([lo[0], lo[1], seat_top], [hi[0], hi[1], hz]);
        }
        Kind::Sofa => {
            let back = back.unwrap_or(Side { axis: 1, sign: 1.0 });
            let seat_top = bottom + 0.5 * height;
            mesh.cuboid([-hx, -hy, bottom], [hx, hy, seat_top]);
            // The back: a quarter of the depth, up to the top.
            let depth = 2.0 * if back.axis == 0 { hx } else { hy };
            let (lo, hi) = strip([hx, hy], back, 0.25 * depth);
            mesh.cuboid([lo[0], lo[1], seat_top], [hi[0], hi[1], hz]);
            // Arms at both ends of the other axis, up to 70 % of the height.
            let across = 1 - back.axis;
            let length = 2.0 * half[across];
            let arm = (0.12 * length).min(0.2);
            let arm_top = bottom + 0.7 * height;
            let mut free_lo = [-hx, -hy];
            let mut free_hi = [hx, hy];
            for sign in [-1.0, 1.0] {
                let (lo, hi) = strip([hx, hy], Side { axis: across, sign }, arm);
                mesh.cuboid([lo[0], lo[1], seat_top], [hi[0], hi[1], arm_top]);
            }
            free_lo[across] += arm;
            free_hi[across] -= arm;
            if back.sign > 0.0 {
                free_hi[back.axis] -= 0.25 * depth;
            } else {
                free_lo[back.axis] += 0.25 * depth;
            }
            seat = Some(Seat {
                lo: free_lo,
                hi: free_hi,
                top_m: seat_top + hz,
            });
        }
        Kind::Round(rings) => {
            mesh.lathe([0.0, 0.0], [hx, hy], bottom, height, rings);
        }
    }
    (mesh.finish(), seat)
}

/// Four legs at the corners of a `hx` × `hy` top, from `z0` to `z1`.
fn legs(mesh: &mut Builder, hx: f64, hy: f64, z0: f64, z1: f64) {
    let leg = LEG_M.min(hx).min(hy);
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            let outer = [
                sx * (hx - LEG_INSET_M.min(hx - leg)),
                sy * (hy - LEG_INSET_M.min(hy - leg)),
            ];
            let inner = [outer[0] - sx * leg, outer[1] - sy * leg];
            mesh.cuboid(
                [outer[0].min(inner[0]), outer[1].min(inner[1]), z0],
                [outer[0].max(inner[0]), outer[1].max(inner[1]), z1],
            );
        }
    }
}

/// The strip of a `half`-sized footprint along `side`, `thickness` deep.
fn strip(half: [f64; 2], side: Side, thickness: f64) -> ([f64; 2], [f64; 2]) {
    let mut lo = [-half[0], -half[1]];
    let mut hi = half;
    let t = thickness.min(2.0 * half[side.axis]);
    if side.sign > 0.0 {
        lo[side.axis] = half[side.axis] - t;
    } else {
        hi[side.axis] = -half[side.axis] + t;
    }
    (lo, hi)
}

/// Moves an object resting on a sofa or an armchair down onto its seat and into its free
/// part (off the back and the arms), keeping its own size and yaw.
fn onto_seat(object: &mut SceneObject, parent: &OrientedBox, seat: &Seat) {
    let local = local_direction(parent, [object.shape.centre_m[0], object.shape.centre_m[1]]);
    // The child's half footprint, in the parent's frame, bounded by its circumradius.
    let r = object.shape.half_extents_m[0].hypot(object.shape.half_extents_m[1]);
    let clamp = |v: f64, lo: f64, hi: f64| {
        if lo + r > hi - r {
            (lo + hi) / 2.0
        } else {
            v.clamp(lo + r, hi - r)
        }
    };
    let lx = clamp(local[0], seat.lo[0], seat.hi[0]);
    let ly = clamp(local[1], seat.lo[1], seat.hi[1]);
    let (s, c) = parent.yaw_rad.sin_cos();
    let dx = c * lx - s * ly;
    let dy = s * lx + c * ly;
    let z = parent.z_min_m() + seat.top_m + object.shape.half_extents_m[2];
    let moved = [parent.centre_m[0] + dx, parent.centre_m[1] + dy, z];
    if let Some(mesh) = &mut object.mesh {
        mesh.pose.translation_m = moved;
    }
    object.shape.centre_m = moved;
}

/// Accumulates triangles of axis-aligned parts in one mesh.
#[derive(Default)]
struct Builder {
    vertices: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
}

impl Builder {
    fn vertex(&mut self, p: [f64; 3]) -> u32 {
        self.vertices.push(p.map(|c| c as f32));
        self.vertices.len() as u32 - 1
    }

    /// An axis-aligned box from `lo` to `hi`: 12 triangles.
    fn cuboid(&mut self, lo: [f64; 3], hi: [f64; 3]) {
        let corner = |i: usize| {
            [
                if i & 1 == 0 { lo[0] } else { hi[0] },
                if i & 2 == 0 { lo[1] } else { hi[1] },
                if i & 4 == 0 { lo[2] } else { hi[2] },
            ]
        };
        let base = self.vertices.len() as u32;
        for i in 0..8 {
            self.vertex(corner(i));
        }
        // Faces as corner-index quads, counter-clockwise from outside.
        const FACES: [[u32; 4]; 6] = [
            [0, 2, 3, 1], // z−
            [4, 5, 7, 6], // z+
            [0, 1, 5, 4], // y−
            [2, 6, 7, 3], // y+
            [0, 4, 6, 2], // x−
            [1, 3, 7, 5], // x+
        ];
        for [a, b, c, d] in FACES {
            self.triangles.push([base + a, base + b, base + c]);
            self.triangles.push([base + a, base + c, base + d]);
        }
    }

    /// A closed surface of revolution around `centre`: `rings` of (fraction of `height`
    /// above `z0`, fraction of the semi-axes `radii`), capped at both ends.
    fn lathe(
        &mut self,
        centre: [f64; 2],
        radii: [f64; 2],
        z0: f64,
        height: f64,
        rings: &[(f64, f64)],
    ) {
        let n = ROUND_SIDES;
        let first = self.vertices.len() as u32;
        for &(zf, rf) in rings {
            for j in 0..n {
                let theta = 2.0 * std::f64::consts::PI * f64::from(j) / f64::from(n);
                self.vertex([
                    centre[0] + rf * radii[0] * theta.cos(),
                    centre[1] + rf * radii[1] * theta.sin(),
                    z0 + zf * height,
                ]);
            }
        }
        let at = |ring: u32, j: u32| first + ring * n + j % n;
        for ring in 0..rings.len() as u32 - 1 {
            for j in 0..n {
                let (a, b, c, d) = (
                    at(ring, j),
                    at(ring, j + 1),
                    at(ring + 1, j),
                    at(ring + 1, j + 1),
                );
                self.triangles.push([a, b, d]);
                self.triangles.push([a, d, c]);
            }
        }
        let last = rings.len() as u32 - 1;
        let bottom = self.vertex([centre[0], centre[1], z0 + rings[0].0 * height]);
        let top = self.vertex([centre[0], centre[1], z0 + rings[last as usize].0 * height]);
        for j in 0..n {
            self.triangles.push([bottom, at(0, j + 1), at(0, j)]);
            self.triangles.push([top, at(last, j), at(last, j + 1)]);
        }
    }

    fn finish(self) -> MeshData {
        MeshData {
            vertices: self.vertices,
            triangles: self.triangles,
            triangle_rgb: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generate::{GeneratorConfig, HouseSize, generate_house};
    use crate::render::Raycaster;
    use crate::scene::{Attributes, Room, SCENE_FORMAT_VERSION};

    fn meshed(seed: u64, size: HouseSize) -> (Scene, Scene) {
        let boxes = generate_house(&GeneratorConfig {
            seed,
            target_objects: None,
            size,
        });
        let mut meshes = boxes.clone();
        FurnitureShapes::Meshes.apply(&mut meshes);
        (boxes, meshes)
    }

    #[test]
    fn meshed_houses_validate_and_keep_the_layout() {
        for (seed, size) in [
            (1, HouseSize::Small),
            (2, HouseSize::Small),
            (3, HouseSize::Large),
        ] {
            let (boxes, meshes) = meshed(seed, size);
            meshes
                .validate()
                .unwrap_or_else(|e| panic!("seed {seed}: a mesh leaves its box: {e}"));
            assert_eq!(boxes.objects.len(), meshes.objects.len());
            let mut shaped = 0;
            for (b, m) in boxes.objects.iter().zip(&meshes.objects) {
                assert_eq!(
                    (&b.id, &b.category, &b.parent),
                    (&m.id, &m.category, &m.parent)
                );
                assert_eq!(m.mesh.is_some(), kind_of(&m.category).is_some(), "{}", m.id);
                shaped += usize::from(m.mesh.is_some());
                let on_seat = b.parent.as_ref().is_some_and(|p| {
                    boxes
                        .objects
                        .iter()
                        .any(|o| &o.id == p && matches!(o.category.as_str(), "sofa" | "armchair"))
                });
                if on_seat {
                    assert!(
                        m.shape.z_min_m() < b.shape.z_min_m() - 0.2,
                        "{} not on the seat",
                        m.id
                    );
                } else {
                    assert_eq!(b.shape, m.shape, "{} moved", m.id);
                }
            }
            assert!(shaped * 4 >= meshes.objects.len(), "only {shaped} meshes");
            let triangles: usize = meshes.meshes().map(|m| m.triangle_count()).sum();
            assert!(triangles < 40_000, "{triangles} triangles");
            let (_, again) = meshed(seed, size);
            assert_eq!(meshes, again, "seed {seed} not deterministic");
        }
    }

    fn one_object_room(category: &str, size_m: [f64; 3]) -> Scene {
        let mut scene = Scene {
            format_version: SCENE_FORMAT_VERSION,
            scene_id: "one".into(),
            source: "test".into(),
            wall_height_m: 2.5,
            rooms: vec![Room {
                name: "room".into(),
                kind: "living room".into(),
                min_m: [0.0, 0.0],
                max_m: [4.0, 4.0],
                floor_colour: "grey".into(),
            }],
            walls: vec![],
            doors: vec![],
            objects: vec![SceneObject {
                id: format!("{category}_1"),
                category: category.into(),
                attributes: Attributes {
                    colour: "brown".into(),
                    material: None,
                    size: None,
                },
                room: "room".into(),
                parent: None,
                shape: OrientedBox::resting(2.0, 3.5, 0.0, size_m, 0.0),
                mesh: None,
            }],
            structure_meshes: vec![],
        };
        shape_furniture(&mut scene);
        scene.validate().expect("valid");
        scene
    }

    /// The first object hit along a ray, if any (label 1 is the object).
    fn hits_object(scene: &Scene, o: [f64; 3], d: [f64; 3]) -> Option<f64> {
        Raycaster::new(scene)
            .cast(o, d, 10.0)
            .filter(|h| h.label == 1)
            .map(|h| h.t)
    }

    #[test]
    fn a_table_has_room_under_its_top_and_a_top_to_stand_on() {
        let scene = one_object_room("dining table", [1.4, 0.9, 0.75]);
        // Level at 0.3 m through the middle: between the legs, through to the far side.
        assert_eq!(hits_object(&scene, [0.0, 3.5, 0.3], [1.0, 0.0, 0.0]), None);
        // Straight down onto the middle: the top at 0.75 m.
        let t = hits_object(&scene, [2.0, 3.5, 2.0], [0.0, 0.0, -1.0]).expect("top");
        assert!((2.0 - t - 0.75).abs() < 1e-3, "top at {}", 2.0 - t);
        // Level at 0.3 m through a corner's leg.
        assert!(hits_object(&scene, [0.0, 3.5 - 0.45 + 0.045, 0.3], [1.0, 0.0, 0.0]).is_some());
    }

    #[test]
    fn a_sofa_has_its_back_on_the_wall_side_and_a_seat_at_half_height() {
        // The sofa stands at the room's north wall (y = 4): its back is the +y strip.
        let scene = one_object_room("sofa", [2.0, 0.9, 0.85]);
        let down = |y: f64| hits_object(&scene, [2.0, y, 2.0], [0.0, 0.0, -1.0]).map(|t| 2.0 - t);
        let front = down(3.2).expect("seat");
        let back = down(3.9).expect("back");
        assert!((front - 0.425).abs() < 1e-3, "seat at {front}");
        assert!((back - 0.85).abs() < 1e-3, "back at {back}");
    }

    #[test]
    fn a_chair_turns_its_back_on_its_table() {
        let mut scene = one_object_room("dining table", [1.4, 0.9, 0.75]);
        let mut chair = scene.objects[0].clone();
        chair.id = "chair_1".into();
        chair.category = "chair".into();
        chair.mesh = None;
        chair.shape = OrientedBox::resting(2.0, 2.6, 0.0, [0.45, 0.45, 0.9], 0.0);
        scene.objects.push(chair);
        shape_furniture(&mut scene);
        let chair = &scene.objects[1];
        let raycaster = Raycaster::new(&scene);
        let down = |y: f64| {
            raycaster
                .cast([2.0, y, 2.0], [0.0, 0.0, -1.0], 10.0)
                .map(|h| 2.0 - h.t)
        };
        // Back on the south side (away from the table at y = 3.5), seat on the north.
        let back = down(chair.shape.centre_m[1] - 0.2).expect("back");
        let seat = down(chair.shape.centre_m[1] + 0.1).expect("seat");
        assert!(
            (back - 0.9).abs() < 1e-3 && (seat - 0.45).abs() < 1e-3,
            "{back} {seat}"
        );
    }

    #[test]
    fn round_things_are_round() {
        let scene = one_object_room("trash can", [0.4, 0.4, 0.6]);
        // A box would be hit along the diagonal at its corner; the can is not there.
        let corner = [2.0 - 0.19, 3.5 - 0.19];
        assert_eq!(
            hits_object(&scene, [corner[0], corner[1], 2.0], [0.0, 0.0, -1.0]),
            None
        );
        assert!(hits_object(&scene, [2.0, 3.5, 2.0], [0.0, 0.0, -1.0]).is_some());
    }

    #[test]
    fn names_round_trip() {
        for shapes in FurnitureShapes::ALL {
            assert_eq!(FurnitureShapes::from_name(shapes.name()), Some(shapes));
        }
        assert_eq!(FurnitureShapes::from_name("cubes"), None);
        assert_eq!(FurnitureShapes::default(), FurnitureShapes::Boxes);
    }
}
