//! A deterministic synthetic house for benchmarks and tests of the core: a square of
//! rooms with doors and furniture on a 5 cm grid, object sources, a partially explored
//! copy of the map, and a depth frame rendered from the ground truth by 2-D ray casting.
//! Pure and seeded (a small SplitMix64, no `rand`), so every run builds the same case.

use nalgebra::Isometry3;

use crate::camera::{PinholeIntrinsics, t_world_camera};
use crate::field::FieldSource;
use crate::graph::NodeId;
use crate::grid::{CellState, OccupancyGrid};

/// SplitMix64: tiny, deterministic, good enough for layouts.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
}

/// Parameters of the synthetic house.
#[derive(Clone, Debug, PartialEq)]
pub struct HouseSpec {
    pub seed: u64,
    pub side_m: f64,
    pub resolution_m: f64,
    /// Rooms per side.
    pub rooms_per_side: u32,
    pub wall_thickness_m: f64,
    pub door_width_m: f64,
    pub furniture_per_room: u32,
    pub sources: usize,
    /// Unknown margin around the house inside the grid.
    pub border_m: f64,
}

impl Default for HouseSpec {
    fn default() -> Self {
        Self {
            seed: 7,
            side_m: 30.0,
            resolution_m: 0.05,
            rooms_per_side: 6,
            wall_thickness_m: 0.1,
            door_width_m: 1.0,
            furniture_per_room: 3,
            sources: 200,
            border_m: 1.0,
        }
    }
}

/// The generated case.
#[derive(Clone, Debug)]
pub struct SyntheticHouse {
    /// Ground truth: the house known, the border around it unknown.
    pub truth: OccupancyGrid,
    /// The same map with the rooms beyond the diagonal still unknown (frontiers at doors).
    pub explored: OccupancyGrid,
    /// Object sources with positive relevance, in id order.
    pub sources: Vec<FieldSource>,
    /// Robot position (near the centre of a known room next to an unknown one).
    pub robot_m: (f64, f64),
    /// Robot heading: +x, towards the unknown room.
    pub robot_yaw_rad: f64,
    /// Walls are this high (for rendering depth).
    pub wall_height_m: f64,
}

impl SyntheticHouse {
    pub fn generate(spec: &HouseSpec) -> Self {
        let mut rng = SplitMix64::new(spec.seed);
        let border = spec.border_m.max(0.0);
        let n = ((spec.side_m + 2.0 * border) / spec.resolution_m).round() as u32;
        let mut truth =
            match OccupancyGrid::new(-border, -border, spec.resolution_m, n.max(1), n.max(1)) {
                Ok(g) => g,
                Err(_) => return Self::empty(),
            };
        truth.fill_world_rect(0.0, 0.0, spec.side_m, spec.side_m, CellState::Free);
        let room = spec.side_m / f64::from(spec.rooms_per_side.max(1));
        let t = spec.wall_thickness_m;
        let s = spec.side_m;
        // Outer walls.
        for (x0, y0, x1, y1) in [
            (0.0, 0.0, s, t),
            (0.0, s - t, s, s),
            (0.0, 0.0, t, s),
            (s - t, 0.0, s, s),
        ] {
            truth.fill_world_rect(x0, y0, x1, y1, CellState::Obstacle);
        }
        let k = spec.rooms_per_side;
        // Interior walls with one door per room side.
        for i in 1..k {
            let p = f64::from(i) * room;
            for j in 0..k {
                let a = f64::from(j) * room;
                let door = rng.uniform(a + 0.5, a + room - 0.5 - spec.door_width_m);
                // Vertical wall at x = p, segment [a, a + room] in y with a door.
                truth.fill_world_rect(p - t / 2.0, a, p + t / 2.0, door, CellState::Obstacle);
                truth.fill_world_rect(
                    p - t / 2.0,
                    door + spec.door_width_m,
                    p + t / 2.0,
                    a + room,
                    CellState::Obstacle,
                );
                let door = rng.uniform(a + 0.5, a + room - 0.5 - spec.door_width_m);
                truth.fill_world_rect(a, p - t / 2.0, door, p + t / 2.0, CellState::Obstacle);
                truth.fill_world_rect(
                    door + spec.door_width_m,
                    p - t / 2.0,
                    a + room,
                    p + t / 2.0,
                    CellState::Obstacle,
                );
            }
        }
        // Furniture away from the walls (doors stay usable), and object sources.
        let mut sources = Vec::with_capacity(spec.sources);
        let mut furniture = Vec::new();
        for i in 0..k {
            for j in 0..k {
                let (rx, ry) = (f64::from(i) * room, f64::from(j) * room);
                for _ in 0..spec.furniture_per_room {
                    let (w, h) = (rng.uniform(0.4, 1.4), rng.uniform(0.4, 1.0));
                    let x = rng.uniform(rx + 1.2, rx + room - 1.2 - w);
                    let y = rng.uniform(ry + 1.2, ry + room - 1.2 - h);
                    truth.fill_world_rect(x, y, x + w, y + h, CellState::Obstacle);
                    furniture.push((x + w / 2.0, y + h / 2.0));
                }
            }
        }
        for id in 0..spec.sources {
            // Half the objects sit on furniture, half stand in free space.
            let (x, y) = if id % 2 == 0 && !furniture.is_empty() {
                furniture[(rng.next_u64() % furniture.len() as u64) as usize]
            } else {
                (rng.uniform(0.5, s - 0.5), rng.uniform(0.5, s - 0.5))
            };
            sources.push(FieldSource {
                id: NodeId(id as u64),
                x_m: x,
                y_m: y,
                relevance: rng.uniform(0.02, 0.35) as f32,
            });
        }
        // Exploration has covered the rooms on the robot's side of the diagonal; the
        // others are unknown up to their walls (frontiers sit in the doorways).
        let mut explored = truth.clone();
        for i in 0..k {
            for j in 0..k {
                if i + j >= k {
                    let (rx, ry) = (f64::from(i) * room, f64::from(j) * room);
                    // Up to the wall faces (outer walls are t thick, inner ones t/2 per side).
                    let lo = |a: f64, first: bool| if first { a + t } else { a + t / 2.0 };
                    let hi = |a: f64, last: bool| {
                        if last {
                            a + room - t
                        } else {
                            a + room - t / 2.0
                        }
                    };
                    explored.fill_world_rect(
                        lo(rx, i == 0),
                        lo(ry, j == 0),
                        hi(rx, i + 1 == k),
                        hi(ry, j + 1 == k),
                        CellState::Unknown,
                    );
                }
            }
        }
        // The robot stands near the centre of a known room on the exploration front,
        // facing +x into an unknown room.
        let mask = truth.traversable(0.18, crate::grid::UnknownCells::Blocked);
        let front = (
            f64::from((k / 2).saturating_sub(1)) + 0.5,
            f64::from(k / 2) + 0.5,
        );
        let centre = (front.0 * room, front.1 * room);
        let robot_m = truth
            .world_to_cell(centre.0, centre.1)
            .and_then(|c| {
                crate::planner::nearest_passable(&mask, c, (room / 2.0 / spec.resolution_m) as u32)
            })
            .map_or(centre, |c| truth.cell_center_m(c));
        Self {
            truth,
            explored,
            sources,
            robot_m,
            robot_yaw_rad: 0.0,
            wall_height_m: 2.5,
        }
    }

    fn empty() -> Self {
        let g = OccupancyGrid::from_cells(0.0, 0.0, 1.0, 1, 1, vec![CellState::Free])
            .unwrap_or_else(|_| unreachable!("a 1 x 1 grid is valid"));
        Self {
            truth: g.clone(),
            explored: g,
            sources: Vec::new(),
            robot_m: (0.5, 0.5),
            robot_yaw_rad: 0.0,
            wall_height_m: 2.5,
        }
    }

    /// Depth (metres along the optical axis) seen by a level camera at `height_m` on a
    /// base at (x, y, yaw): per image column a 2-D ray is cast through the ground truth;
    /// every obstacle cell is a vertical box up to a flat ceiling at `wall_height_m`.
    pub fn render_depth(
        &self,
        intrinsics: &PinholeIntrinsics,
        x_m: f64,
        y_m: f64,
        yaw_rad: f64,
        height_m: f64,
    ) -> (Isometry3<f64>, Vec<f32>) {
        let pose = t_world_camera(x_m, y_m, yaw_rad, height_m);
        let (w, h) = (intrinsics.width, intrinsics.height);
        let mut depth = vec![f32::INFINITY; (w * h) as usize];
        let step = self.truth.resolution_m() * 0.5;
        for u in 0..w {
            let ray = intrinsics.ray_camera(u, h / 2);
            // Horizontal direction in the world: forward = yaw, camera x = right.
            let (fwd, right) = (1.0, ray.x);
            let (c, s) = (yaw_rad.cos(), yaw_rad.sin());
            let dir = (fwd * c + right * s, fwd * s - right * c);
            let norm = dir.0.hypot(dir.1);
            let dir = (dir.0 / norm, dir.1 / norm);
            let mut hit = f64::INFINITY;
            let mut t = 0.0;
            while t < 12.0 {
                match self.truth.world_to_cell(x_m + dir.0 * t, y_m + dir.1 * t) {
                    Some(cell) if self.truth.get(cell) == Some(CellState::Obstacle) => {
                        hit = t;
                        break;
                    }
                    Some(_) => {}
                    None => break,
                }
                t += step;
            }
            // Depth along the optical axis = horizontal range × cos(angle to the axis).
            let forward_hit = hit / norm;
            for v in 0..h {
                let r = intrinsics.ray_camera(u, v);
                let to_floor = if r.y > 0.0 {
                    height_m / r.y
                } else {
                    f64::INFINITY
                };
                // A ceiling at wall height closes the house.
                let to_ceiling = if r.y < 0.0 {
                    (self.wall_height_m - height_m) / -r.y
                } else {
                    f64::INFINITY
                };
                let d = forward_hit.min(to_floor).min(to_ceiling);
                depth[(v * w + u) as usize] = d as f32;
            }
        }
        (pose, depth)
    }
}

/// A detection of an axis-aligned box of `size_m` centred at `centre_m`, labelled
/// `category` (score 0.9, no attributes or feature), seen in frame 1 from the origin:
/// the smallest input a scene-graph test needs.
pub fn box_detection(
    category: &str,
    centre_m: [f64; 3],
    size_m: [f64; 3],
) -> crate::detection::Detection {
    use crate::detection::{Detection, ObservationView};
    use nalgebra::{Point3, Vector3};
    Detection {
        category: category.into(),
        attributes: Vec::new(),
        score: 0.9,
        centroid_world: Point3::new(centre_m[0], centre_m[1], centre_m[2]),
        extent_world_m: Vector3::new(size_m[0], size_m[1], size_m[2]),
        feature: Vec::new(),
        view: ObservationView {
            frame_seq: 1,
            t_world_camera: Isometry3::identity(),
            bbox_px: [0, 0, 10, 10],
            quality: 1.0,
            crop: None,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geodesic::geodesic_from;
    use crate::grid::UnknownCells;

    #[test]
    fn house_is_connected_and_deterministic() {
        let spec = HouseSpec {
            side_m: 10.0,
            rooms_per_side: 2,
            sources: 10,
            ..HouseSpec::default()
        };
        let a = SyntheticHouse::generate(&spec);
        let b = SyntheticHouse::generate(&spec);
        assert_eq!(a.truth, b.truth);
        assert_eq!(a.sources, b.sources);
        let m = a.truth.traversable(0.18, UnknownCells::Blocked);
        let robot = a.truth.world_to_cell(a.robot_m.0, a.robot_m.1).unwrap();
        let d = geodesic_from(&m, robot);
        for (x, y) in [(7.5, 2.5), (2.5, 7.5), (7.5, 7.5)] {
            let c = a.truth.world_to_cell(x, y).unwrap();
            let c = crate::planner::nearest_passable(&m, c, 20).unwrap();
            assert!(d.is_reachable(c), "room at ({x}, {y}) unreachable");
        }
        let k = PinholeIntrinsics::from_hfov(32, 24, 79f64.to_radians());
        let (_, depth) = a.render_depth(&k, a.robot_m.0, a.robot_m.1, 0.0, 0.88);
        assert!(depth.iter().all(|d| d.is_finite() && *d > 0.0));
    }
}
