//! A scene's triangle meshes, prepared once: every mesh transformed to the world frame in
//! one parry3d `TriMesh` (its BVH answers the renderer's and the visibility check's ray
//! casts), with a label and an albedo per triangle; and the same triangles sliced to the
//! body's height band and projected to the floor (`Footprint`s), which the body's
//! collision and the ground-truth grid share. One set of triangles serves the camera, the
//! body and the grid, so what blocks the robot is exactly what the camera sees between
//! `max_step_height_m` and `body_height_m`.

use parry3d::math::Vector;
use parry3d::query::{Ray, RayCast};
use parry3d::shape::TriMesh;

use crate::body::BodyConfig;
use crate::colour::colour_rgb;
use crate::render::LABEL_STRUCTURE;
use crate::scene::{MeshShape, MeshSource, Scene};

/// A mesh hit: ray parameter, label, unit normal facing the ray origin, albedo.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeshHit {
    pub t: f64,
    pub label: u32,
    pub normal: [f64; 3],
    pub albedo: [f32; 3],
}

/// All of a scene's meshes in the world frame.
#[derive(Clone)]
pub struct MeshGeometry {
    trimesh: Option<TriMesh>,
    labels: Vec<u32>,
    albedo: Vec<[f32; 3]>,
    /// World-frame triangles in f64 (the slicing for body and grid).
    triangles: Vec<[[f64; 3]; 3]>,
}

impl std::fmt::Debug for MeshGeometry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MeshGeometry")
            .field("triangles", &self.triangles.len())
            .finish()
    }
}

fn srgb_albedo(rgb: [u8; 3]) -> [f32; 3] {
    rgb.map(|c| f32::from(c) / 255.0)
}

impl MeshGeometry {
    /// Object meshes are labelled `object index + 1`, structure meshes
    /// `LABEL_STRUCTURE`, as the box renderer labels them.
    pub fn new(scene: &Scene) -> Self {
        let mut parts: Vec<(&MeshShape, u32, [u8; 3])> = Vec::new();
        for (i, object) in scene.objects.iter().enumerate() {
            if let Some(mesh) = &object.mesh {
                let label = u32::try_from(i + 1).unwrap_or(LABEL_STRUCTURE - 1);
                let rgb = colour_rgb(&object.attributes.colour).unwrap_or([128; 3]);
                parts.push((mesh, label, rgb));
            }
        }
        for structure in &scene.structure_meshes {
            let rgb = colour_rgb(&structure.colour).unwrap_or([128; 3]);
            parts.push((&structure.mesh, LABEL_STRUCTURE, rgb));
        }
        let mut vertices: Vec<Vector> = Vec::new();
        let mut indices: Vec<[u32; 3]> = Vec::new();
        let mut labels = Vec::new();
        let mut albedo = Vec::new();
        let mut triangles = Vec::new();
        for (mesh, label, rgb) in parts {
            let MeshSource::Inline(data) = &mesh.source else {
                continue;
            };
            let world: Vec<[f64; 3]> = data.vertices.iter().map(|&v| mesh.pose.apply(v)).collect();
            let base = vertices.len() as u32;
            vertices.extend(
                world
                    .iter()
                    .map(|p| Vector::new(p[0] as f32, p[1] as f32, p[2] as f32)),
            );
            for (k, t) in data.triangles.iter().enumerate() {
                indices.push(t.map(|i| base + i));
                labels.push(label);
                albedo.push(srgb_albedo(
                    data.triangle_rgb.get(k).copied().unwrap_or(rgb),
                ));
                triangles.push(t.map(|i| world[i as usize]));
            }
        }
        // Validation guarantees in-range indices and at least one triangle per mesh; a
        // build error can then only mean no meshes at all.
        let trimesh = if indices.is_empty() {
            None
        } else {
            TriMesh::new(vertices, indices).ok()
        };
        Self {
            trimesh,
            labels,
            albedo,
            triangles,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.trimesh.is_none()
    }

    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// Nearest triangle along `o + t·d` for `0 < t < t_max` (both sides of every
    /// triangle are hit).
    #[inline]
    pub fn cast(&self, o: [f64; 3], d: [f64; 3], t_max: f64) -> Option<MeshHit> {
        let trimesh = self.trimesh.as_ref()?;
        let ray = Ray::new(
            Vector::new(o[0] as f32, o[1] as f32, o[2] as f32),
            Vector::new(d[0] as f32, d[1] as f32, d[2] as f32),
        );
        let hit = trimesh.cast_local_ray_and_get_normal(&ray, t_max as f32, false)?;
        let t = f64::from(hit.time_of_impact);
        if t <= 1e-6 {
            return None;
        }
        let tri = hit.subshape as usize;
        let mut n = [
            f64::from(hit.normal.x),
            f64::from(hit.normal.y),
            f64::from(hit.normal.z),
        ];
        if n[0] * d[0] + n[1] * d[1] + n[2] * d[2] > 0.0 {
            n = n.map(|c| -c);
        }
        Some(MeshHit {
            t,
            label: self.labels.get(tri).copied().unwrap_or(LABEL_STRUCTURE),
            normal: n,
            albedo: self.albedo.get(tri).copied().unwrap_or([0.5; 3]),
        })
    }

    /// The parry3d mesh itself (benchmarks cast against it ray by ray).
    pub fn trimesh(&self) -> Option<&TriMesh> {
        self.trimesh.as_ref()
    }

    /// The floor-plane footprints of everything that blocks `body`: each triangle clipped
    /// to the band `max_step_height_m < z < body_height_m` and projected to the floor
    /// (boxes block when their z range meets the same band: `BodyConfig::blocks`).
    pub fn footprints(&self, body: &BodyConfig) -> Vec<Footprint> {
        let (lo, hi) = (body.max_step_height_m, body.body_height_m);
        self.triangles
            .iter()
            .filter_map(|t| {
                let clipped = clip_z(&clip_z(t, lo, true), hi, false);
                (!clipped.is_empty()).then(|| Footprint::new(clipped.iter().map(|p| [p[0], p[1]])))
            })
            .collect()
    }
}

/// Sutherland–Hodgman against one horizontal plane: keeps `z >= plane` (`keep_above`) or
/// `z <= plane`.
fn clip_z(poly: &[[f64; 3]], plane: f64, keep_above: bool) -> Vec<[f64; 3]> {
    let inside = |p: &[f64; 3]| {
        if keep_above {
            p[2] >= plane
        } else {
            p[2] <= plane
        }
    };
    let mut out = Vec::with_capacity(poly.len() + 1);
    for i in 0..poly.len() {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        let (ia, ib) = (inside(&a), inside(&b));
        if ia {
            out.push(a);
        }
        if ia != ib {
            let s = (plane - a[2]) / (b[2] - a[2]);
            out.push([a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), plane]);
        }
    }
    out
}

/// A convex floor polygon (possibly degenerate: a vertical triangle projects to a
/// segment) that the body's centre must stay `radius` away from.
#[derive(Clone, Debug, PartialEq)]
pub struct Footprint {
    points: Vec<[f64; 2]>,
    /// Twice the signed area: > 0 counter-clockwise, ≈ 0 degenerate.
    area2: f64,
    pub min: [f64; 2],
    pub max: [f64; 2],
}

impl Footprint {
    pub fn new(points: impl Iterator<Item = [f64; 2]>) -> Self {
        let points: Vec<[f64; 2]> = points.collect();
        let mut area2 = 0.0;
        let mut min = [f64::INFINITY; 2];
        let mut max = [f64::NEG_INFINITY; 2];
        for (i, p) in points.iter().enumerate() {
            let q = points[(i + 1) % points.len()];
            area2 += p[0] * q[1] - q[0] * p[1];
            for k in 0..2 {
                min[k] = min[k].min(p[k]);
                max[k] = max[k].max(p[k]);
            }
        }
        Self {
            points,
            area2,
            min,
            max,
        }
    }

    /// Whether `p` lies inside a non-degenerate polygon.
    fn contains(&self, p: [f64; 2]) -> bool {
        if self.area2.abs() < 1e-12 {
            return false;
        }
        let sign = self.area2.signum();
        (0..self.points.len()).all(|i| {
            let a = self.points[i];
            let b = self.points[(i + 1) % self.points.len()];
            sign * ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])) >= 0.0
        })
    }

    /// Closest boundary point to `p` and its distance.
    fn closest_boundary(&self, p: [f64; 2]) -> ([f64; 2], f64) {
        let mut best = (self.points[0], f64::INFINITY);
        for i in 0..self.points.len() {
            let a = self.points[i];
            let b = self.points[(i + 1) % self.points.len()];
            let ab = [b[0] - a[0], b[1] - a[1]];
            let len2 = ab[0] * ab[0] + ab[1] * ab[1];
            let s = if len2 > 0.0 {
                (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let q = [a[0] + s * ab[0], a[1] + s * ab[1]];
            let dist = (p[0] - q[0]).hypot(p[1] - q[1]);
            if dist < best.1 {
                best = (q, dist);
            }
        }
        best
    }

    /// Distance on the floor plane from `p` to the polygon (0 inside).
    pub fn distance_m(&self, p: [f64; 2]) -> f64 {
        if self.contains(p) {
            0.0
        } else {
            self.closest_boundary(p).1
        }
    }

    /// Penetration depth and outward unit normal of a disc of `radius` at `p`, if it
    /// overlaps the polygon.
    pub fn contact(&self, p: [f64; 2], radius: f64) -> Option<(f64, [f64; 2])> {
        if p[0] < self.min[0] - radius
            || p[1] < self.min[1] - radius
            || p[0] > self.max[0] + radius
            || p[1] > self.max[1] + radius
        {
            return None;
        }
        let (q, dist) = self.closest_boundary(p);
        if self.contains(p) {
            // Leave through the nearest edge: its outward normal is p → q.
            let n = if dist > 1e-12 {
                [(q[0] - p[0]) / dist, (q[1] - p[1]) / dist]
            } else {
                [1.0, 0.0]
            };
            return Some((radius + dist, n));
        }
        if dist >= radius {
            return None;
        }
        let n = if dist > 1e-12 {
            [(p[0] - q[0]) / dist, (p[1] - q[1]) / dist]
        } else {
            [1.0, 0.0]
        };
        Some((radius - dist, n))
    }
}

/// Footprints binned on a uniform floor grid (0.5 m), each in every cell its bounds grown
/// by `reach` touch: the body's per-position contact query looks at one cell.
#[derive(Clone, Debug, Default)]
pub struct FootprintIndex {
    footprints: Vec<Footprint>,
    min: [f64; 2],
    nx: usize,
    ny: usize,
    cell_start: Vec<u32>,
    items: Vec<u32>,
}

const FOOTPRINT_CELL_M: f64 = 0.5;

impl FootprintIndex {
    pub fn new(footprints: Vec<Footprint>, reach: f64) -> Self {
        if footprints.is_empty() {
            return Self::default();
        }
        let mut min = [f64::INFINITY; 2];
        let mut max = [f64::NEG_INFINITY; 2];
        for f in &footprints {
            for k in 0..2 {
                min[k] = min[k].min(f.min[k] - reach);
                max[k] = max[k].max(f.max[k] + reach);
            }
        }
        let nx = (((max[0] - min[0]) / FOOTPRINT_CELL_M).ceil() as usize).max(1);
        let ny = (((max[1] - min[1]) / FOOTPRINT_CELL_M).ceil() as usize).max(1);
        let cell = |v: f64, k: usize, n: usize| {
            (((v - min[k]) / FOOTPRINT_CELL_M).floor().max(0.0) as usize).min(n - 1)
        };
        let mut per_cell: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
        for (i, f) in footprints.iter().enumerate() {
            for iy in cell(f.min[1] - reach, 1, ny)..=cell(f.max[1] + reach, 1, ny) {
                for ix in cell(f.min[0] - reach, 0, nx)..=cell(f.max[0] + reach, 0, nx) {
                    per_cell[iy * nx + ix].push(i as u32);
                }
            }
        }
        let mut cell_start = Vec::with_capacity(nx * ny + 1);
        let mut items = Vec::new();
        for c in per_cell {
            cell_start.push(items.len() as u32);
            items.extend(c);
        }
        cell_start.push(items.len() as u32);
        Self {
            footprints,
            min,
            nx,
            ny,
            cell_start,
            items,
        }
    }

    pub fn footprints(&self) -> &[Footprint] {
        &self.footprints
    }

    /// Footprints that may lie within `reach` of `p`.
    pub fn near(&self, p: [f64; 2]) -> impl Iterator<Item = &Footprint> {
        let span = if self.nx == 0 {
            0..0
        } else {
            let ix = (p[0] - self.min[0]) / FOOTPRINT_CELL_M;
            let iy = (p[1] - self.min[1]) / FOOTPRINT_CELL_M;
            if ix < 0.0 || iy < 0.0 || ix >= self.nx as f64 || iy >= self.ny as f64 {
                0..0
            } else {
                let c = iy as usize * self.nx + ix as usize;
                self.cell_start[c] as usize..self.cell_start[c + 1] as usize
            }
        };
        self.items[span]
            .iter()
            .map(|&i| &self.footprints[i as usize])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slicing_keeps_only_the_body_band() {
        let body = BodyConfig::default();
        // A horizontal triangle at 2 m (over the body) and one at 0.75 m (a table top).
        let high = [[0.0, 0.0, 2.0], [1.0, 0.0, 2.0], [0.0, 1.0, 2.0]];
        let top = [[0.0, 0.0, 0.75], [1.0, 0.0, 0.75], [0.0, 1.0, 0.75]];
        let cut_hi = clip_z(&clip_z(&high, body.max_step_height_m, true), 1.5, false);
        assert!(cut_hi.is_empty());
        let cut_top = clip_z(&clip_z(&top, body.max_step_height_m, true), 1.5, false);
        assert_eq!(cut_top.len(), 3);
        // A vertical triangle crossing the band becomes a segment-like footprint.
        let wall = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 3.0]];
        let cut = clip_z(&clip_z(&wall, 0.05, true), 1.5, false);
        let f = Footprint::new(cut.iter().map(|p| [p[0], p[1]]));
        assert!((f.distance_m([1.0, 0.3]) - 0.3).abs() < 1e-9);
        let (depth, n) = f.contact([1.0, 0.1], 0.17).expect("contact");
        assert!((depth - 0.07).abs() < 1e-9 && (n[1] - 1.0).abs() < 1e-9);
    }

    #[test]
    fn inside_a_polygon_pushes_out_through_the_nearest_edge() {
        let f = Footprint::new([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]].into_iter());
        assert_eq!(f.distance_m([1.0, 0.2]), 0.0);
        let (depth, n) = f.contact([1.0, 0.2], 0.17).expect("inside");
        assert!((depth - 0.37).abs() < 1e-9, "{depth}");
        assert!((n[1] + 1.0).abs() < 1e-9, "{n:?}");
    }
}
