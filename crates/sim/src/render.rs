//! RGB-D and instance-label rendering by ray casting.
//!
//! Acceleration: the floor and ceiling are analytic planes; every box (walls, lintels,
//! objects) is binned by its footprint bounds into a 2-D uniform grid over the floor plan,
//! and a ray walks that grid cell by cell (Amanatides–Woo DDA), testing only the boxes of
//! the cells it crosses with an analytic slab test in the box's own frame. The walk stops
//! as soon as the nearest hit so far lies before the current cell's exit, or the ray
//! reaches the floor or ceiling. `Raycaster::cast_brute_force` tests every box and is the
//! baseline that `cgfm bench render` and the tests compare against.
//!
//! Triangle meshes (mesh objects and mesh structure) are not binned: every caster asks
//! `MeshGeometry::cast` (parry3d's BVH) for the nearest triangle before the nearest box
//! or plane hit, and takes it if it is nearer. A scene without meshes never reaches that
//! code, so box scenes render exactly as they did before meshes existed.

use cgfm_core::camera::PinholeIntrinsics;

use crate::colour::colour_rgb;
use crate::mesh::MeshGeometry;
use crate::scene::{OrientedBox, Scene};

/// Label of floor, ceiling and "nothing hit".
pub const LABEL_NONE: u32 = 0;
/// Label of walls and lintels. Objects are labelled `object index + 1`.
pub const LABEL_STRUCTURE: u32 = u32::MAX;

/// Grid cell size of the acceleration structure.
const CELL_M: f64 = 0.5;
/// Direction to the (infinitely far) light used for Lambert shading.
const LIGHT_DIR: [f64; 3] = [0.381, 0.229, 0.896];
const AMBIENT: f32 = 0.6;

/// The camera mounted on the agent.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub width: u32,
    pub height: u32,
    pub hfov_rad: f64,
    /// Height of the optical centre above the floor.
    pub height_m: f64,
    /// Depth beyond this is reported as 0 (no return), like a real sensor's range.
    pub max_depth_m: f64,
}

impl Default for CameraConfig {
    /// 320×240, HFOV 79° (HM3D ObjectNav's), 1.31 m high (GOAT-Bench's camera height).
    fn default() -> Self {
        Self {
            width: 320,
            height: 240,
            hfov_rad: 79f64.to_radians(),
            height_m: 1.31,
            max_depth_m: 10.0,
        }
    }
}

impl CameraConfig {
    pub fn intrinsics(&self) -> PinholeIntrinsics {
        PinholeIntrinsics::from_hfov(self.width, self.height, self.hfov_rad)
    }

    /// Vertical field of view implied by the square-pixel intrinsics.
    pub fn vfov_rad(&self) -> f64 {
        let k = self.intrinsics();
        2.0 * (f64::from(self.height) / 2.0 / k.fy).atan()
    }
}

/// What the agent's RGB-D sensor sees: RGB u8 (row-major, 3 bytes a pixel) and depth in
/// metres along the optical axis (0 = no return).
#[derive(Clone, Debug, PartialEq)]
pub struct RgbdImage {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
    pub depth_m: Vec<f32>,
}

impl RgbdImage {
    pub fn new(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        Self {
            width,
            height,
            rgb: vec![0; 3 * n],
            depth_m: vec![0.0; n],
        }
    }
}

/// Per-pixel instance labels (`LABEL_NONE`, `LABEL_STRUCTURE` or object index + 1).
/// Ground truth: only the simulated detector and the metrics may read it, never the agent.
#[derive(Clone, Debug, PartialEq)]
pub struct LabelImage {
    pub width: u32,
    pub height: u32,
    pub labels: Vec<u32>,
}

impl LabelImage {
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            labels: vec![LABEL_NONE; width as usize * height as usize],
        }
    }
}

/// The nearest surface along a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter: distance in units of the direction vector's length.
    pub t: f64,
    pub label: u32,
    /// Outward unit normal of the surface hit, world frame.
    pub normal: [f64; 3],
    pub albedo: [f32; 3],
}

#[derive(Clone, Copy, Debug)]
struct PreparedBox {
    centre: [f64; 3],
    half: [f64; 3],
    cos: f64,
    sin: f64,
    /// Yaw is a multiple of 90°: the box was re-expressed with yaw 0, and `min`/`max`
    /// allow the cheaper world-frame slab test with the ray's precomputed inverse.
    axis_aligned: bool,
    min: [f64; 3],
    max: [f64; 3],
    label: u32,
    albedo: [f32; 3],
}

/// A ray with its inverse direction, computed once per ray.
#[derive(Clone, Copy, Debug)]
struct Ray {
    o: [f64; 3],
    d: [f64; 3],
    inv: [f64; 3],
}

/// A box's horizontal slab interval along one image column's rays.
#[derive(Clone, Copy, Debug)]
struct ColumnCandidate {
    t0: f64,
    t1: f64,
    axis: usize,
    sign: f64,
    index: usize,
}

impl Ray {
    fn new(o: [f64; 3], d: [f64; 3]) -> Self {
        Self {
            o,
            d,
            inv: d.map(|v| 1.0 / v),
        }
    }
}

impl PreparedBox {
    fn new(shape: &OrientedBox, label: u32, albedo: [f32; 3]) -> Self {
        let quarter_turns = shape.yaw_rad / std::f64::consts::FRAC_PI_2;
        let nearest = quarter_turns.round();
        let (sin, cos, half, axis_aligned) = if (quarter_turns - nearest).abs() < 1e-9 {
            let [hx, hy, hz] = shape.half_extents_m;
            let half = if (nearest as i64).rem_euclid(2) == 1 {
                [hy, hx, hz]
            } else {
                [hx, hy, hz]
            };
            (0.0, 1.0, half, true)
        } else {
            let (sin, cos) = shape.yaw_rad.sin_cos();
            (sin, cos, shape.half_extents_m, false)
        };
        let c = shape.centre_m;
        Self {
            centre: c,
            half,
            cos,
            sin,
            axis_aligned,
            min: [c[0] - half[0], c[1] - half[1], c[2] - half[2]],
            max: [c[0] + half[0], c[1] + half[1], c[2] + half[2]],
            label,
            albedo,
        }
    }

    /// Entry parameter and hit axis (0, 1, 2 in the box frame, with the sign of the
    /// outward normal) of a ray from outside the box, if it enters before `t_best`;
    /// `None` if it misses, enters later or starts inside.
    #[inline(always)]
    fn intersect(&self, ray: &Ray, t_best: f64) -> Option<(f64, usize, f64)> {
        let (t_near, t_far, axis);
        let sign;
        if self.axis_aligned {
            (t_near, t_far, axis) = slabs(self.min, self.max, ray.o, ray.inv);
            sign = -ray.d[axis].signum();
        } else {
            let (o, d) = (ray.o, ray.d);
            let px = o[0] - self.centre[0];
            let py = o[1] - self.centre[1];
            let lo = [
                self.cos * px + self.sin * py,
                -self.sin * px + self.cos * py,
                o[2] - self.centre[2],
            ];
            let ld = [
                self.cos * d[0] + self.sin * d[1],
                -self.sin * d[0] + self.cos * d[1],
                d[2],
            ];
            let half = self.half;
            (t_near, t_far, axis) = slabs(
                [-half[0], -half[1], -half[2]],
                half,
                lo,
                [1.0 / ld[0], 1.0 / ld[1], 1.0 / ld[2]],
            );
            sign = -ld[axis].signum();
        }
        if t_near > t_far || t_near <= 1e-9 || t_near >= t_best {
            return None;
        }
        Some((t_near, axis, sign))
    }

    fn world_normal(&self, axis: usize, sign: f64) -> [f64; 3] {
        match axis {
            0 => [self.cos * sign, self.sin * sign, 0.0],
            1 => [-self.sin * sign, self.cos * sign, 0.0],
            _ => [0.0, 0.0, sign],
        }
    }
}

#[derive(Clone, Debug)]
struct FloorPatch {
    min: [f64; 2],
    max: [f64; 2],
    albedo: [f32; 3],
}

/// Ray casting against one scene (immutable after construction).
#[derive(Clone, Debug)]
pub struct Raycaster {
    boxes: Vec<PreparedBox>,
    grid_min: [f64; 2],
    nx: usize,
    ny: usize,
    cell_start: Vec<u32>,
    cell_items: Vec<u32>,
    wall_height_m: f64,
    floors: Vec<FloorPatch>,
    meshes: MeshGeometry,
}

fn albedo_of(name: &str) -> [f32; 3] {
    let rgb = colour_rgb(name).unwrap_or([128, 128, 128]);
    rgb.map(|c| f32::from(c) / 255.0)
}

impl Raycaster {
    pub fn new(scene: &Scene) -> Self {
        let mut boxes = Vec::with_capacity(scene.walls.len() + scene.objects.len());
        for wall in &scene.walls {
            boxes.push(PreparedBox::new(
                &wall.shape,
                LABEL_STRUCTURE,
                albedo_of(&wall.colour),
            ));
        }
        // Mesh objects are drawn by their mesh, not by their bounding box.
        let box_objects = || {
            scene
                .objects
                .iter()
                .enumerate()
                .filter(|(_, o)| o.mesh.is_none())
        };
        for (i, object) in box_objects() {
            let label = u32::try_from(i + 1).unwrap_or(LABEL_STRUCTURE - 1);
            boxes.push(PreparedBox::new(
                &object.shape,
                label,
                albedo_of(&object.attributes.colour),
            ));
        }
        // Grid over everything that can be hit, with a margin.
        let (mut lo, mut hi) = scene.bounds_m();
        let footprints: Vec<([f64; 2], [f64; 2])> = scene
            .walls
            .iter()
            .map(|w| w.shape.footprint_aabb())
            .chain(box_objects().map(|(_, o)| o.shape.footprint_aabb()))
            .collect();
        for (a, b) in &footprints {
            for k in 0..2 {
                lo[k] = lo[k].min(a[k]);
                hi[k] = hi[k].max(b[k]);
            }
        }
        let grid_min = [lo[0] - CELL_M, lo[1] - CELL_M];
        let nx = (((hi[0] - grid_min[0]) / CELL_M).ceil() as usize + 1).max(1);
        let ny = (((hi[1] - grid_min[1]) / CELL_M).ceil() as usize + 1).max(1);
        let cell_of = |v: f64, k: usize, n: usize| -> usize {
            (((v - grid_min[k]) / CELL_M).floor().max(0.0) as usize).min(n - 1)
        };
        let mut per_cell: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
        for (i, (a, b)) in footprints.iter().enumerate() {
            let (x0, x1) = (cell_of(a[0], 0, nx), cell_of(b[0], 0, nx));
            let (y0, y1) = (cell_of(a[1], 1, ny), cell_of(b[1], 1, ny));
            for iy in y0..=y1 {
                for ix in x0..=x1 {
                    per_cell[iy * nx + ix].push(i as u32);
                }
            }
        }
        let mut cell_start = Vec::with_capacity(nx * ny + 1);
        let mut cell_items = Vec::new();
        for items in per_cell {
            cell_start.push(cell_items.len() as u32);
            cell_items.extend(items);
        }
        cell_start.push(cell_items.len() as u32);
        let floors = scene
            .rooms
            .iter()
            .map(|r| FloorPatch {
                min: r.min_m,
                max: r.max_m,
                albedo: albedo_of(&r.floor_colour),
            })
            .collect();
        Self {
            boxes,
            grid_min,
            nx,
            ny,
            cell_start,
            cell_items,
            wall_height_m: scene.wall_height_m,
            floors,
            meshes: MeshGeometry::new(scene),
        }
    }

    /// The scene's meshes (empty for a box scene).
    pub fn meshes(&self) -> &MeshGeometry {
        &self.meshes
    }

    /// The nearer of a box/plane result and the nearest mesh triangle. Ties go to the
    /// box or plane (a mesh floor at z = 0 coincides with the analytic floor; its f32
    /// hit lands within 1e-5 of it either side), so labels do not flicker.
    #[inline]
    fn nearer_mesh(&self, o: [f64; 3], d: [f64; 3], t_limit: f64, hit: Option<Hit>) -> Option<Hit> {
        if self.meshes.is_empty() {
            return hit;
        }
        let bound = hit.map_or(t_limit, |h| h.t * (1.0 - 1e-5));
        match self.meshes.cast(o, d, bound) {
            Some(m) if m.t < bound => Some(Hit {
                t: m.t,
                label: m.label,
                normal: m.normal,
                albedo: m.albedo,
            }),
            _ => hit,
        }
    }

    /// Number of boxes (walls, lintels and objects) in the scene.
    pub fn box_count(&self) -> usize {
        self.boxes.len()
    }

    /// Where the ray meets the floor or the ceiling first. Only the ray parameter and the
    /// floor point: the shading waits for [`Raycaster::plane_surface`], which most rays
    /// never need because a box or a wall is nearer.
    fn plane_crossing(&self, o: [f64; 3], d: [f64; 3], t_limit: f64) -> Option<PlaneCrossing> {
        if d[2] < -1e-12 {
            let t = -o[2] / d[2];
            if t > 0.0 && t <= t_limit {
                let p = [o[0] + t * d[0], o[1] + t * d[1]];
                return Some(PlaneCrossing { t, floor: Some(p) });
            }
        } else if d[2] > 1e-12 {
            let t = (self.wall_height_m - o[2]) / d[2];
            if t > 0.0 && t <= t_limit {
                return Some(PlaneCrossing { t, floor: None });
            }
        }
        None
    }

    fn plane_surface(&self, crossing: PlaneCrossing) -> Hit {
        match crossing.floor {
            Some(p) => Hit {
                t: crossing.t,
                label: LABEL_NONE,
                normal: [0.0, 0.0, 1.0],
                albedo: self.floor_albedo(p),
            },
            None => Hit {
                t: crossing.t,
                label: LABEL_NONE,
                normal: [0.0, 0.0, -1.0],
                albedo: [0.93, 0.93, 0.91],
            },
        }
    }

    fn floor_albedo(&self, p: [f64; 2]) -> [f32; 3] {
        let base = self
            .floors
            .iter()
            .find(|f| p[0] >= f.min[0] && p[0] <= f.max[0] && p[1] >= f.min[1] && p[1] <= f.max[1])
            .map_or([0.4, 0.4, 0.4], |f| f.albedo);
        // 0.5 m tiles with thin darker joints: texture for the eye, nothing semantic.
        let fx = (p[0] * 2.0).rem_euclid(1.0);
        let fy = (p[1] * 2.0).rem_euclid(1.0);
        if fx < 0.03 || fy < 0.03 {
            base.map(|c| c * 0.8)
        } else {
            base
        }
    }

    fn box_hit(&self, index: usize, t: f64, axis: usize, sign: f64) -> Hit {
        let b = &self.boxes[index];
        Hit {
            t,
            label: b.label,
            normal: b.world_normal(axis, sign),
            albedo: b.albedo,
        }
    }

    /// Nearest surface along `origin + t·dir` for `0 < t <= t_limit`.
    pub fn cast(&self, o: [f64; 3], d: [f64; 3], t_limit: f64) -> Option<Hit> {
        let hit = self.cast_boxes(o, d, t_limit);
        self.nearer_mesh(o, d, t_limit, hit)
    }

    /// `cast` without the meshes: the 2-D grid walk over the boxes.
    fn cast_boxes(&self, o: [f64; 3], d: [f64; 3], t_limit: f64) -> Option<Hit> {
        let plane = self.plane_crossing(o, d, t_limit);
        let t_stop = plane.map_or(t_limit, |h| h.t);
        let mut best_t = t_stop;
        let mut best: Option<(usize, usize, f64)> = None;
        let ray = Ray::new(o, d);

        // Clip the ray to the grid rectangle.
        let grid_max = [
            self.grid_min[0] + self.nx as f64 * CELL_M,
            self.grid_min[1] + self.ny as f64 * CELL_M,
        ];
        let mut t0: f64 = 0.0;
        let mut t1 = t_stop;
        for k in 0..2 {
            let inv = 1.0 / d[k];
            let mut ta = (self.grid_min[k] - o[k]) * inv;
            let mut tb = (grid_max[k] - o[k]) * inv;
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            if ta.is_nan() || tb.is_nan() {
                // Parallel to this axis and exactly on the boundary: treat as inside.
                continue;
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
        if t0 <= t1 {
            let px = o[0] + t0 * d[0];
            let py = o[1] + t0 * d[1];
            let mut ix = (((px - self.grid_min[0]) / CELL_M).floor().max(0.0) as usize)
                .min(self.nx - 1) as isize;
            let mut iy = (((py - self.grid_min[1]) / CELL_M).floor().max(0.0) as usize)
                .min(self.ny - 1) as isize;
            let (step_x, delta_x, mut next_x) = dda_axis(o[0], d[0], self.grid_min[0], ix);
            let (step_y, delta_y, mut next_y) = dda_axis(o[1], d[1], self.grid_min[1], iy);
            loop {
                let cell = iy as usize * self.nx + ix as usize;
                let (a, b) = (
                    self.cell_start[cell] as usize,
                    self.cell_start[cell + 1] as usize,
                );
                for &item in &self.cell_items[a..b] {
                    let item = item as usize;
                    if let Some((t, axis, sign)) = self.boxes[item].intersect(&ray, best_t) {
                        best_t = t;
                        best = Some((item, axis, sign));
                    }
                }
                let t_exit = next_x.min(next_y);
                if best_t <= t_exit {
                    break;
                }
                if next_x < next_y {
                    ix += step_x;
                    if ix < 0 || ix >= self.nx as isize {
                        break;
                    }
                    next_x += delta_x;
                } else {
                    iy += step_y;
                    if iy < 0 || iy >= self.ny as isize {
                        break;
                    }
                    next_y += delta_y;
                }
            }
        }
        match best {
            Some((item, axis, sign)) => Some(self.box_hit(item, best_t, axis, sign)),
            None => plane.map(|c| self.plane_surface(c)),
        }
    }

    /// Boxes a vertical fan of rays from `o` with horizontal direction `dxy` can hit,
    /// with their horizontal slab intervals, sorted by entry and cut after the first
    /// floor-to-ceiling box the fan enters (nothing behind it is visible).
    fn column_candidates(&self, o: [f64; 3], dxy: [f64; 2], out: &mut Vec<ColumnCandidate>) {
        out.clear();
        let inv = [1.0 / dxy[0], 1.0 / dxy[1]];
        for (index, b) in self.boxes.iter().enumerate() {
            let (t0, t1, axis);
            let sign;
            if b.axis_aligned {
                (t0, t1, axis) = slabs(
                    [b.min[0], b.min[1]],
                    [b.max[0], b.max[1]],
                    [o[0], o[1]],
                    inv,
                );
                sign = -dxy[axis].signum();
            } else {
                let px = o[0] - b.centre[0];
                let py = o[1] - b.centre[1];
                let lo = [b.cos * px + b.sin * py, -b.sin * px + b.cos * py];
                let ld = [
                    b.cos * dxy[0] + b.sin * dxy[1],
                    -b.sin * dxy[0] + b.cos * dxy[1],
                ];
                (t0, t1, axis) = slabs(
                    [-b.half[0], -b.half[1]],
                    [b.half[0], b.half[1]],
                    lo,
                    [1.0 / ld[0], 1.0 / ld[1]],
                );
                sign = -ld[axis].signum();
            }
            if t0 <= t1 && t1 > 1e-9 {
                out.push(ColumnCandidate {
                    t0,
                    t1,
                    axis,
                    sign,
                    index,
                });
            }
        }
        out.sort_by(|a, b| a.t0.total_cmp(&b.t0));
        let full_height =
            |b: &PreparedBox| b.min[2] <= 1e-9 && b.max[2] >= self.wall_height_m - 1e-9;
        if let Some(cut) = out
            .iter()
            .position(|c| c.t0 > 1e-9 && full_height(&self.boxes[c.index]))
        {
            out.truncate(cut + 1);
        }
    }

    /// One ray of a column: the vertical slab against the column's candidates, then the
    /// meshes.
    fn cast_column_pixel(
        &self,
        o: [f64; 3],
        d: [f64; 3],
        t_limit: f64,
        candidates: &[ColumnCandidate],
    ) -> Option<Hit> {
        let hit = self.cast_column_boxes(o, d, t_limit, candidates);
        self.nearer_mesh(o, d, t_limit, hit)
    }

    fn cast_column_boxes(
        &self,
        o: [f64; 3],
        d: [f64; 3],
        t_limit: f64,
        candidates: &[ColumnCandidate],
    ) -> Option<Hit> {
        let plane = self.plane_crossing(o, d, t_limit);
        let mut best_t = plane.map_or(t_limit, |h| h.t);
        let mut best = None;
        let inv_z = 1.0 / d[2];
        for c in candidates {
            if c.t0 >= best_t {
                break;
            }
            let b = &self.boxes[c.index];
            // The same z-slab arithmetic as `PreparedBox::intersect`.
            let (mut ta, mut tb) = if b.axis_aligned {
                ((b.min[2] - o[2]) * inv_z, (b.max[2] - o[2]) * inv_z)
            } else {
                let lz = o[2] - b.centre[2];
                ((-b.half[2] - lz) * inv_z, (b.half[2] - lz) * inv_z)
            };
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            let (mut t_near, mut axis, mut sign) = (c.t0, c.axis, c.sign);
            if ta > t_near {
                t_near = ta;
                axis = 2;
                sign = -d[2].signum();
            }
            let t_far = c.t1.min(tb);
            if t_near <= t_far && t_near > 1e-9 && t_near < best_t {
                best_t = t_near;
                best = Some((c.index, axis, sign));
            }
        }
        match best {
            Some((item, axis, sign)) => Some(self.box_hit(item, best_t, axis, sign)),
            None => plane.map(|c| self.plane_surface(c)),
        }
    }

    /// The same query testing every box (and the meshes through their BVH): the
    /// baseline for tests and benchmarks.
    pub fn cast_brute_force(&self, o: [f64; 3], d: [f64; 3], t_limit: f64) -> Option<Hit> {
        let hit = self.cast_brute_force_boxes(o, d, t_limit);
        self.nearer_mesh(o, d, t_limit, hit)
    }

    fn cast_brute_force_boxes(&self, o: [f64; 3], d: [f64; 3], t_limit: f64) -> Option<Hit> {
        let plane = self.plane_crossing(o, d, t_limit);
        let mut best_t = plane.map_or(t_limit, |h| h.t);
        let mut best = None;
        let ray = Ray::new(o, d);
        for (i, b) in self.boxes.iter().enumerate() {
            if let Some((t, axis, sign)) = b.intersect(&ray, best_t) {
                best_t = t;
                best = Some((i, axis, sign));
            }
        }
        match best {
            Some((item, axis, sign)) => Some(self.box_hit(item, best_t, axis, sign)),
            None => plane.map(|c| self.plane_surface(c)),
        }
    }
}

/// Step direction, parameter increment per cell and parameter of the first boundary.
#[inline]
fn dda_axis(o: f64, d: f64, grid_min: f64, i: isize) -> (isize, f64, f64) {
    if d > 0.0 {
        (1, CELL_M / d, (grid_min + (i + 1) as f64 * CELL_M - o) / d)
    } else if d < 0.0 {
        (-1, -CELL_M / d, (grid_min + i as f64 * CELL_M - o) / d)
    } else {
        (0, f64::INFINITY, f64::INFINITY)
    }
}

/// A ray's crossing of the floor (with the point hit) or of the ceiling.
#[derive(Clone, Copy, Debug)]
struct PlaneCrossing {
    t: f64,
    floor: Option<[f64; 2]>,
}

fn shade(hit: &Hit) -> [u8; 3] {
    let n = hit.normal;
    let lambert = (n[0] * LIGHT_DIR[0] + n[1] * LIGHT_DIR[1] + n[2] * LIGHT_DIR[2]).max(0.0) as f32;
    let k = AMBIENT + (1.0 - AMBIENT) * lambert;
    hit.albedo.map(|c| (c * k * 255.0).clamp(0.0, 255.0) as u8)
}

/// Which ray caster a render uses (the brute-force one exists for baselines).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CastMethod {
    /// Per image column: the column's rays share one horizontal direction, so each box's
    /// horizontal slab interval is computed once per column and each pixel only adds the
    /// vertical slab (exact: the same slab arithmetic, split by axis). The default.
    Columns,
    /// Per pixel: the 2-D grid walk of `Raycaster::cast`.
    Grid,
    /// Per pixel: every box (the baseline).
    BruteForce,
}

/// Renders the camera of an agent standing at a floor pose.
#[derive(Clone, Debug)]
pub struct Renderer {
    raycaster: Raycaster,
    camera: CameraConfig,
}

impl Renderer {
    pub fn new(scene: &Scene, camera: CameraConfig) -> Self {
        Self {
            raycaster: Raycaster::new(scene),
            camera,
        }
    }

    pub fn camera(&self) -> &CameraConfig {
        &self.camera
    }

    pub fn raycaster(&self) -> &Raycaster {
        &self.raycaster
    }

    /// Renders the view from base pose (x, y, yaw) into `image` and `labels` (resized if
    /// their dimensions differ from the camera's), with the column caster: about three
    /// times faster than the grid walk and pixel-identical to it in depth, RGB and labels
    /// on evaluation frames (`column_identity` test).
    pub fn render(
        &self,
        x_m: f64,
        y_m: f64,
        yaw_rad: f64,
        image: &mut RgbdImage,
        labels: &mut LabelImage,
    ) {
        self.render_with(CastMethod::Columns, x_m, y_m, yaw_rad, image, labels);
    }

    pub fn render_with(
        &self,
        method: CastMethod,
        x_m: f64,
        y_m: f64,
        yaw_rad: f64,
        image: &mut RgbdImage,
        labels: &mut LabelImage,
    ) {
        let (w, h) = (self.camera.width, self.camera.height);
        if image.width != w || image.height != h || image.rgb.len() != 3 * w as usize * h as usize {
            *image = RgbdImage::new(w, h);
        }
        if labels.width != w || labels.height != h || labels.labels.len() != w as usize * h as usize
        {
            *labels = LabelImage::new(w, h);
        }
        let k = self.camera.intrinsics();
        // The camera is level (`t_world_camera` has no pitch or roll): pixel (a, b) of the
        // normalised image plane looks along right·a + down·b + forward with right =
        // (sin ψ, −cos ψ, 0), down = (0, 0, −1), forward = (cos ψ, sin ψ, 0). Every
        // method builds its rays with these same expressions.
        let (sin, cos) = yaw_rad.sin_cos();
        let o = [x_m, y_m, self.camera.height_m];
        let t_limit = self.camera.max_depth_m;
        let mut candidates = Vec::new();
        for u in 0..w {
            let a = (f64::from(u) + 0.5 - k.cx) / k.fx;
            let dx = sin * a + cos;
            let dy = -cos * a + sin;
            if method == CastMethod::Columns {
                self.raycaster
                    .column_candidates(o, [dx, dy], &mut candidates);
            }
            for v in 0..h {
                let b = (f64::from(v) + 0.5 - k.cy) / k.fy;
                // Camera-frame direction (a, b, 1): the ray parameter is the optical depth.
                let d = [dx, dy, -b];
                let hit = match method {
                    CastMethod::Columns => {
                        self.raycaster.cast_column_pixel(o, d, t_limit, &candidates)
                    }
                    CastMethod::Grid => self.raycaster.cast(o, d, t_limit),
                    CastMethod::BruteForce => self.raycaster.cast_brute_force(o, d, t_limit),
                };
                let i = v as usize * w as usize + u as usize;
                match hit {
                    Some(hit) => {
                        image.depth_m[i] = hit.t as f32;
                        image.rgb[3 * i..3 * i + 3].copy_from_slice(&shade(&hit));
                        labels.labels[i] = hit.label;
                    }
                    None => {
                        image.depth_m[i] = 0.0;
                        image.rgb[3 * i..3 * i + 3].copy_from_slice(&[0, 0, 0]);
                        labels.labels[i] = LABEL_NONE;
                    }
                }
            }
        }
    }
}

/// A ray against N axis slabs `[min_k, max_k]` (the ray's origin and inverse direction in
/// the slabs' frame): the parameter where it has entered every slab, the one where it
/// leaves the first, and the axis entered last (0 when it never enters).
#[inline(always)]
fn slabs<const N: usize>(
    min: [f64; N],
    max: [f64; N],
    origin: [f64; N],
    inv_dir: [f64; N],
) -> (f64, f64, usize) {
    let (mut t_near, mut t_far, mut axis) = (f64::NEG_INFINITY, f64::INFINITY, 0);
    for k in 0..N {
        let mut ta = (min[k] - origin[k]) * inv_dir[k];
        let mut tb = (max[k] - origin[k]) * inv_dir[k];
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        if ta > t_near {
            t_near = ta;
            axis = k;
        }
        t_far = t_far.min(tb);
    }
    (t_near, t_far, axis)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Attributes, Room, SCENE_FORMAT_VERSION, SceneObject};

    fn box_scene(shape: OrientedBox) -> Scene {
        Scene {
            format_version: SCENE_FORMAT_VERSION,
            scene_id: "box".into(),
            source: "test".into(),
            wall_height_m: 3.0,
            rooms: vec![Room {
                name: "room".into(),
                kind: "living room".into(),
                min_m: [-5.0, -5.0],
                max_m: [5.0, 5.0],
                floor_colour: "grey".into(),
            }],
            walls: vec![],
            doors: vec![],
            objects: vec![SceneObject {
                id: "box_1".into(),
                category: "box".into(),
                attributes: Attributes {
                    colour: "red".into(),
                    material: None,
                    size: None,
                },
                room: "room".into(),
                parent: None,
                shape,
                mesh: None,
            }],
            structure_meshes: vec![],
        }
    }

    #[test]
    fn depth_matches_analytic_distance_to_a_known_box() {
        // Box face at x = 2.0, spanning y in [-1, 1], z in [0, 2.5]; camera at origin
        // looking along +x, 1.31 m high. Depth along the optical axis equals 2.0 for every
        // pixel that sees the face; floor pixels see z = 0 at depth 1.31 / tan(angle).
        let scene = box_scene(OrientedBox::resting(2.5, 0.0, 0.0, [1.0, 2.0, 2.5], 0.0));
        let renderer = Renderer::new(&scene, CameraConfig::default());
        let mut image = RgbdImage::new(1, 1);
        let mut labels = LabelImage::new(1, 1);
        renderer.render(0.0, 0.0, 0.0, &mut image, &mut labels);
        let (w, h) = (image.width as usize, image.height as usize);
        let centre = (h / 2) * w + w / 2;
        assert!(
            (image.depth_m[centre] - 2.0).abs() < 1e-5,
            "{}",
            image.depth_m[centre]
        );
        assert_eq!(labels.labels[centre], 1);
        let k = renderer.camera().intrinsics();
        let mut face_pixels = 0;
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                if labels.labels[i] == 1 {
                    face_pixels += 1;
                    assert!(
                        (image.depth_m[i] - 2.0).abs() < 1e-4,
                        "pixel {u},{v}: {}",
                        image.depth_m[i]
                    );
                } else {
                    // Must be the floor (below the box bottom) or beyond its side.
                    let p = k.back_project(u as u32, v as u32, f64::from(image.depth_m[i]));
                    let world_z = 1.31 - p.y;
                    let lateral = p.x.abs();
                    assert!(
                        world_z.abs() < 1e-3
                            || (world_z - 3.0).abs() < 1e-3
                            || lateral > 0.99
                            || image.depth_m[i] == 0.0,
                        "pixel {u},{v} label {} depth {}",
                        labels.labels[i],
                        image.depth_m[i]
                    );
                }
            }
        }
        assert!(face_pixels > 1000, "{face_pixels}");
    }

    #[test]
    fn column_renderer_matches_per_pixel_casting() {
        let scene = crate::generate::generate_house(&crate::generate::GeneratorConfig {
            seed: 8,
            target_objects: Some(120),
            ..Default::default()
        });
        let camera = CameraConfig {
            width: 80,
            height: 60,
            ..CameraConfig::default()
        };
        let renderer = Renderer::new(&scene, camera);
        let (lo, hi) = scene.bounds_m();
        let mut images = [
            RgbdImage::new(1, 1),
            RgbdImage::new(1, 1),
            RgbdImage::new(1, 1),
        ];
        let mut labels = [
            LabelImage::new(1, 1),
            LabelImage::new(1, 1),
            LabelImage::new(1, 1),
        ];
        for i in 0..12 {
            let t = f64::from(i) / 12.0;
            let (x, y, yaw) = (
                lo[0] + 0.5 + t * (hi[0] - lo[0] - 1.0),
                lo[1] + 0.3 + (hi[1] - lo[1] - 0.6) * (1.0 - t),
                t * 6.0,
            );
            for (k, method) in [
                CastMethod::Columns,
                CastMethod::Grid,
                CastMethod::BruteForce,
            ]
            .into_iter()
            .enumerate()
            {
                renderer.render_with(method, x, y, yaw, &mut images[k], &mut labels[k]);
            }
            assert_eq!(
                images[0].depth_m, images[2].depth_m,
                "columns vs brute force at pose {i}"
            );
            assert_eq!(
                images[1].depth_m, images[2].depth_m,
                "grid vs brute force at pose {i}"
            );
            let same_labels = labels[0]
                .labels
                .iter()
                .zip(&labels[2].labels)
                .filter(|(a, b)| a == b)
                .count();
            assert!(
                same_labels as f64 >= 0.999 * labels[0].labels.len() as f64,
                "labels differ beyond exact ties"
            );
        }
    }

    #[test]
    fn a_box_as_a_mesh_renders_like_the_box() {
        use crate::scene::{MeshPose, MeshShape, MeshSource};
        let shape = OrientedBox::resting(2.5, 0.3, 0.0, [1.0, 2.0, 1.0], 0.4);
        let boxed = box_scene(shape);
        let mut meshed = boxed.clone();
        meshed.objects[0].mesh = Some(MeshShape {
            source: MeshSource::Inline(crate::shapes::box_mesh(
                shape.half_extents_m.map(|h| h * 0.99999),
                3,
            )),
            pose: MeshPose {
                translation_m: shape.centre_m,
                yaw_rad: shape.yaw_rad,
                scale: [1.0; 3],
            },
        });
        let camera = CameraConfig {
            width: 120,
            height: 90,
            ..CameraConfig::default()
        };
        let (mut a, mut b) = (RgbdImage::new(1, 1), RgbdImage::new(1, 1));
        let (mut la, mut lb) = (LabelImage::new(1, 1), LabelImage::new(1, 1));
        Renderer::new(&boxed, camera).render(0.0, 0.0, 0.1, &mut a, &mut la);
        let renderer = Renderer::new(&meshed, camera);
        assert_eq!(renderer.raycaster().box_count(), 0);
        renderer.render(0.0, 0.0, 0.1, &mut b, &mut lb);
        let mut object_px = 0;
        let mut differing = 0;
        for i in 0..la.labels.len() {
            if la.labels[i] == 1 {
                object_px += 1;
            }
            if la.labels[i] != lb.labels[i] {
                differing += 1;
                continue;
            }
            assert!((a.depth_m[i] - b.depth_m[i]).abs() < 1e-3, "pixel {i}");
            if la.labels[i] == 1 {
                // Same face, same normal up to f32: same shade within one step.
                for k in 0..3 {
                    assert!(
                        a.rgb[3 * i + k].abs_diff(b.rgb[3 * i + k]) <= 1,
                        "pixel {i}"
                    );
                }
            }
        }
        assert!(object_px > 1000, "{object_px}");
        // Only silhouette pixels may flip (the mesh is 10 µm smaller).
        assert!(differing < 60, "{differing} of {object_px}");
    }

    #[test]
    fn turned_box_is_hit_at_its_rotated_face() {
        // A 2 m cube turned by 45° at x = 4: the corner points at the camera, 4 − √2 away.
        let shape =
            OrientedBox::resting(4.0, 0.0, 0.0, [2.0, 2.0, 3.0], std::f64::consts::FRAC_PI_4);
        let scene = box_scene(shape);
        let caster = Raycaster::new(&scene);
        let hit = caster
            .cast([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], 100.0)
            .expect("hit");
        assert!((hit.t - (4.0 - 2f64.sqrt())).abs() < 1e-9, "{}", hit.t);
        assert_eq!(hit.label, 1);
    }

    #[test]
    fn grid_walk_agrees_with_brute_force_on_a_generated_house() {
        let scene = crate::generate::generate_house(&crate::generate::GeneratorConfig {
            seed: 3,
            ..Default::default()
        });
        let caster = Raycaster::new(&scene);
        let (lo, hi) = scene.bounds_m();
        let mut rng_state = 12345u64;
        let mut next = || {
            rng_state = rng_state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (rng_state >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..5000 {
            let o = [
                lo[0] + next() * (hi[0] - lo[0]),
                lo[1] + next() * (hi[1] - lo[1]),
                0.2 + next() * 2.0,
            ];
            let d = [next() - 0.5, next() - 0.5, next() - 0.5];
            let a = caster.cast(o, d, 50.0);
            let b = caster.cast_brute_force(o, d, 50.0);
            match (a, b) {
                (Some(a), Some(b)) => {
                    assert!((a.t - b.t).abs() < 1e-9, "{o:?} {d:?}: {a:?} vs {b:?}");
                    assert_eq!(a.label, b.label);
                }
                (None, None) => {}
                (a, b) => panic!("{o:?} {d:?}: {a:?} vs {b:?}"),
            }
        }
    }
}

#[cfg(test)]
mod column_identity {
    use super::*;

    /// Renders many poses of several generated houses at the evaluation's 160 × 120 with the
    /// column caster and the grid caster and counts pixels whose depth, RGB or label differ.
    #[test]
    fn columns_equal_grid_on_evaluation_frames() {
        let mut differing = [0usize; 3];
        let mut total = 0usize;
        for seed in 1..=6u64 {
            let scene = crate::generate::generate_house(&crate::generate::GeneratorConfig {
                seed,
                target_objects: None,
                ..Default::default()
            });
            let camera = CameraConfig {
                width: 160,
                height: 120,
                ..CameraConfig::default()
            };
            let renderer = Renderer::new(&scene, camera);
            let (lo, hi) = scene.bounds_m();
            let (mut a, mut b) = (RgbdImage::new(1, 1), RgbdImage::new(1, 1));
            let (mut la, mut lb) = (LabelImage::new(1, 1), LabelImage::new(1, 1));
            for i in 0..60 {
                let t = f64::from(i) / 60.0;
                let (x, y, yaw) = (
                    lo[0] + 0.5 + ((t * 7.3) % 1.0) * (hi[0] - lo[0] - 1.0),
                    lo[1] + 0.5 + ((t * 3.1) % 1.0) * (hi[1] - lo[1] - 1.0),
                    t * 37.0,
                );
                renderer.render_with(CastMethod::Columns, x, y, yaw, &mut a, &mut la);
                renderer.render_with(CastMethod::Grid, x, y, yaw, &mut b, &mut lb);
                total += la.labels.len();
                differing[0] += a
                    .depth_m
                    .iter()
                    .zip(&b.depth_m)
                    .filter(|(p, q)| p != q)
                    .count();
                differing[1] += a
                    .rgb
                    .chunks(3)
                    .zip(b.rgb.chunks(3))
                    .filter(|(p, q)| p != q)
                    .count();
                differing[2] += la
                    .labels
                    .iter()
                    .zip(&lb.labels)
                    .filter(|(p, q)| p != q)
                    .count();
            }
        }
        assert_eq!(
            differing,
            [0, 0, 0],
            "of {total} pixels (depth, rgb, label)"
        );
    }
}

#[cfg(test)]
mod box_scene_golden {
    use super::*;

    /// `box_render_hash()` of the renderer at db4fa7c, before mesh support.
    const BOX_RENDER_HASH_BEFORE_MESHES: u64 = 0x36e3_8077_7352_7ba9;

    /// FNV-1a over RGB, depth bits and labels of a few frames of generated box houses.
    pub(super) fn box_render_hash() -> u64 {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        let mut eat = |bytes: &[u8]| {
            for &b in bytes {
                h ^= u64::from(b);
                h = h.wrapping_mul(0x0100_0000_01b3);
            }
        };
        for seed in [2u64, 5] {
            let scene = crate::generate::generate_house(&crate::generate::GeneratorConfig {
                seed,
                ..Default::default()
            });
            let camera = CameraConfig {
                width: 160,
                height: 120,
                ..CameraConfig::default()
            };
            let renderer = Renderer::new(&scene, camera);
            let (lo, hi) = scene.bounds_m();
            let (mut image, mut labels) = (RgbdImage::new(1, 1), LabelImage::new(1, 1));
            for i in 0..8 {
                let t = f64::from(i) / 8.0;
                let x = lo[0] + 0.5 + ((t * 7.3) % 1.0) * (hi[0] - lo[0] - 1.0);
                let y = lo[1] + 0.5 + ((t * 3.1) % 1.0) * (hi[1] - lo[1] - 1.0);
                renderer.render(x, y, t * 37.0, &mut image, &mut labels);
                eat(&image.rgb);
                for d in &image.depth_m {
                    eat(&d.to_bits().to_le_bytes());
                }
                for l in &labels.labels {
                    eat(&l.to_le_bytes());
                }
            }
        }
        h
    }

    /// Box scenes render bit-identically to the renderer before mesh support (the hash
    /// was taken with that build): meshes must never touch the box path.
    #[test]
    fn box_scenes_render_as_before_meshes() {
        assert_eq!(box_render_hash(), BOX_RENDER_HASH_BEFORE_MESHES);
    }
}
