//! The renderer benchmark behind `cgfm bench render`: frames per second of the column
//! renderer (the default) and of the per-pixel grid walk against the brute-force caster
//! on the same poses of a procedural house, one thread, plus a check that the default and
//! the baseline produce the same depth.

use std::time::Instant;

use serde::Serialize;

use crate::body::BodyConfig;
use crate::error::SceneError;
use crate::generate::{GeneratorConfig, generate_house};
use crate::navgrid::NavGrid;
use crate::render::{CameraConfig, CastMethod, LabelImage, Renderer, RgbdImage};

/// MiniWorld's software OpenGL gives ~70–100 fps at 320×240 on these machines; the
/// issue asks for at least 100.
pub const TARGET_FPS: f64 = 100.0;

#[derive(Clone, Debug, PartialEq)]
pub struct RenderBenchConfig {
    pub frames: usize,
    pub baseline_frames: usize,
    pub width: u32,
    pub height: u32,
    pub objects: usize,
    pub seed: u64,
}

impl Default for RenderBenchConfig {
    fn default() -> Self {
        Self {
            frames: 300,
            baseline_frames: 20,
            width: 320,
            height: 240,
            objects: 150,
            seed: 1,
        }
    }
}

/// What `cgfm bench render --json` writes.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RenderBenchReport {
    pub fps: f64,
    pub width: u32,
    pub height: u32,
    pub objects: usize,
    pub boxes: usize,
    pub ms_per_frame: f64,
    pub frames: usize,
    pub method: &'static str,
    /// The per-pixel grid walk (`Raycaster::cast`), for comparison.
    pub grid_fps: f64,
    pub grid_ms_per_frame: f64,
    pub baseline: &'static str,
    pub baseline_fps: f64,
    pub baseline_ms_per_frame: f64,
    pub baseline_frames: usize,
    pub speedup: f64,
    pub depth_mismatched_px: usize,
    pub target_fps: f64,
    pub meets_target: bool,
}

const NO_FLOOR: &str = "the house has no navigable floor";

/// `frames` poses spread over the navigable floor, headings cycling through 30° steps;
/// `None` when there is no navigable floor.
fn bench_poses(nav: &NavGrid, frames: usize) -> Option<Vec<[f64; 3]>> {
    let cells: Vec<_> = nav.navigable_cells().collect();
    if cells.is_empty() {
        return None;
    }
    Some(
        (0..frames)
            .map(|i| {
                let p = nav.cell_centre(cells[(i * 7919) % cells.len()]);
                [p[0], p[1], (i % 12) as f64 * 30f64.to_radians()]
            })
            .collect(),
    )
}

pub fn run_render_bench(config: &RenderBenchConfig) -> Result<RenderBenchReport, SceneError> {
    let bad = |what: &str| SceneError::Invalid(format!("render bench: {what}"));
    if config.frames == 0 || config.baseline_frames == 0 || config.width == 0 || config.height == 0
    {
        return Err(bad("frames and image size must be positive"));
    }
    let scene = generate_house(&GeneratorConfig {
        seed: config.seed,
        target_objects: Some(config.objects),
        ..Default::default()
    });
    let camera = CameraConfig {
        width: config.width,
        height: config.height,
        ..CameraConfig::default()
    };
    let renderer = Renderer::new(&scene, camera);
    let nav = NavGrid::build(&scene, &BodyConfig::default())?;
    let poses = bench_poses(&nav, config.frames).ok_or_else(|| bad(NO_FLOOR))?;
    let mut image = RgbdImage::new(config.width, config.height);
    let mut labels = LabelImage::new(config.width, config.height);
    let mut time = |method: CastMethod, n: usize| {
        // One warm-up frame, then the timed loop.
        renderer.render_with(
            method,
            poses[0][0],
            poses[0][1],
            poses[0][2],
            &mut image,
            &mut labels,
        );
        let t0 = Instant::now();
        for p in poses.iter().take(n) {
            renderer.render_with(method, p[0], p[1], p[2], &mut image, &mut labels);
        }
        t0.elapsed().as_secs_f64() / n as f64
    };
    let columns_s = time(CastMethod::Columns, config.frames);
    let grid_s = time(CastMethod::Grid, config.frames);
    let n_base = config.baseline_frames.min(config.frames);
    let base_s = time(CastMethod::BruteForce, n_base);
    let mut a = RgbdImage::new(config.width, config.height);
    let mut b = RgbdImage::new(config.width, config.height);
    let mut la = LabelImage::new(config.width, config.height);
    let mut lb = LabelImage::new(config.width, config.height);
    let mut depth_mismatched_px = 0;
    for p in poses.iter().take(n_base) {
        renderer.render_with(CastMethod::Columns, p[0], p[1], p[2], &mut a, &mut la);
        renderer.render_with(CastMethod::BruteForce, p[0], p[1], p[2], &mut b, &mut lb);
        depth_mismatched_px += a
            .depth_m
            .iter()
            .zip(&b.depth_m)
            .filter(|(x, y)| (**x - **y).abs() > 1e-4)
            .count();
    }
    let fps = 1.0 / columns_s;
    Ok(RenderBenchReport {
        fps,
        width: config.width,
        height: config.height,
        objects: scene.objects.len(),
        boxes: renderer.raycaster().box_count(),
        ms_per_frame: columns_s * 1e3,
        frames: config.frames,
        method: "per image column: horizontal slab intervals once per column, vertical slab per pixel, analytic floor/ceiling, 1 thread",
        grid_fps: 1.0 / grid_s,
        grid_ms_per_frame: grid_s * 1e3,
        baseline: "brute force: every ray tests every box, same poses, 1 thread",
        baseline_fps: 1.0 / base_s,
        baseline_ms_per_frame: base_s * 1e3,
        baseline_frames: n_base,
        speedup: base_s / columns_s,
        depth_mismatched_px,
        target_fps: TARGET_FPS,
        meets_target: fps >= TARGET_FPS,
    })
}

/// The mesh rows of `cgfm bench render`: the same house with every wall a tessellated box
/// and every object a tessellated ellipsoid inside its box (no boxes left: every pixel
/// goes through the BVH, as in an HM3D scene), at several triangle counts.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshBenchConfig {
    pub triangles: Vec<usize>,
    pub frames: usize,
    /// Frames for parry's plain ray-by-ray cast (no floor/ceiling bound).
    pub baseline_frames: usize,
    pub width: u32,
    pub height: u32,
    pub objects: usize,
    pub seed: u64,
}

impl Default for MeshBenchConfig {
    fn default() -> Self {
        Self {
            triangles: vec![10_000, 100_000, 1_000_000],
            frames: 60,
            baseline_frames: 10,
            width: 320,
            height: 240,
            objects: 150,
            seed: 1,
        }
    }
}

/// One mesh row.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MeshRenderRow {
    pub triangles_requested: usize,
    pub triangles: usize,
    /// Building the scene's `MeshGeometry` (world transform, parry BVH) once.
    pub build_s: f64,
    pub fps: f64,
    pub ms_per_frame: f64,
    pub frames: usize,
    /// parry3d `TriMesh::cast_ray_and_get_normal` per pixel, bounded only by the sensor
    /// range: the plain way to use parry for a camera.
    pub parry_plain_fps: f64,
    pub parry_plain_frames: usize,
    /// Pixels whose depth differs by more than 1 mm between the two (should be 0 apart
    /// from floor/ceiling pixels, which the plain cast does not have).
    pub depth_mismatched_px: usize,
    pub target_fps: f64,
    pub meets_target: bool,
}

/// Ray-cast frame rate targets of the issue: 100k triangles ≥ 30 fps, 1M ≥ 10 fps.
pub fn mesh_target_fps(triangles: usize) -> f64 {
    if triangles <= 100_000 { 30.0 } else { 10.0 }
}

/// The procedural house of `seed` tessellated to about `triangles` triangles.
pub fn tessellated_house(seed: u64, objects: usize, triangles: usize) -> crate::scene::Scene {
    use crate::scene::{MeshPose, MeshShape, MeshSource, StructureMesh};
    use crate::shapes::{box_mesh, ellipsoid};
    let mut scene = generate_house(&GeneratorConfig {
        seed,
        target_objects: Some(objects),
        ..Default::default()
    });
    // Half the triangles to walls, half to objects.
    let per_wall = (triangles / 2) / scene.walls.len().max(1);
    let per_object = (triangles / 2) / scene.objects.len().max(1);
    let wall_n = ((per_wall as f64 / 12.0).sqrt().round() as u32).max(1);
    let stacks = ((per_object as f64 / 4.0).sqrt().round() as u32).max(2);
    for wall in std::mem::take(&mut scene.walls) {
        scene.structure_meshes.push(StructureMesh {
            mesh: MeshShape {
                source: MeshSource::Inline(box_mesh(wall.shape.half_extents_m, wall_n)),
                pose: MeshPose {
                    translation_m: wall.shape.centre_m,
                    yaw_rad: wall.shape.yaw_rad,
                    scale: [1.0; 3],
                },
            },
            colour: wall.colour,
        });
    }
    for object in &mut scene.objects {
        // 0.999: the ellipsoid's f32 vertices stay inside the box.
        let half = object.shape.half_extents_m.map(|h| h * 0.999);
        object.mesh = Some(MeshShape {
            source: MeshSource::Inline(ellipsoid(half, stacks, 2 * stacks)),
            pose: MeshPose {
                translation_m: object.shape.centre_m,
                yaw_rad: object.shape.yaw_rad,
                scale: [1.0; 3],
            },
        });
    }
    scene
}

pub fn run_mesh_render_bench(config: &MeshBenchConfig) -> Result<Vec<MeshRenderRow>, SceneError> {
    use parry3d::math::Vector;
    use parry3d::query::{Ray, RayCast};
    let bad = |what: &str| SceneError::Invalid(format!("mesh render bench: {what}"));
    if config.frames == 0 || config.baseline_frames == 0 || config.width == 0 || config.height == 0
    {
        return Err(bad("frames and image size must be positive"));
    }
    let box_scene = generate_house(&GeneratorConfig {
        seed: config.seed,
        target_objects: Some(config.objects),
        ..Default::default()
    });
    let nav = NavGrid::build(&box_scene, &BodyConfig::default())?;
    let poses = bench_poses(&nav, config.frames).ok_or_else(|| bad(NO_FLOOR))?;
    let camera = CameraConfig {
        width: config.width,
        height: config.height,
        ..CameraConfig::default()
    };
    let mut rows = Vec::new();
    for &requested in &config.triangles {
        let scene = tessellated_house(config.seed, config.objects, requested);
        scene.validate()?;
        let t0 = Instant::now();
        let renderer = Renderer::new(&scene, camera);
        let build_s = t0.elapsed().as_secs_f64();
        let meshes = renderer.raycaster().meshes();
        let trimesh = meshes
            .trimesh()
            .ok_or_else(|| bad("the tessellated house has no triangles"))?;
        let mut image = RgbdImage::new(config.width, config.height);
        let mut labels = LabelImage::new(config.width, config.height);
        renderer.render(
            poses[0][0],
            poses[0][1],
            poses[0][2],
            &mut image,
            &mut labels,
        );
        let t0 = Instant::now();
        for p in &poses {
            renderer.render(p[0], p[1], p[2], &mut image, &mut labels);
        }
        let render_s = t0.elapsed().as_secs_f64() / poses.len() as f64;
        // Plain parry: one ray per pixel, the same rays, against the whole mesh.
        let k = camera.intrinsics();
        let n_base = config.baseline_frames.min(poses.len());
        let mut plain = vec![0f32; config.width as usize * config.height as usize];
        let mut depth_mismatched_px = 0;
        let mut plain_s = 0.0;
        for p in poses.iter().take(n_base) {
            let t0 = Instant::now();
            let (sin, cos) = p[2].sin_cos();
            let o = Vector::new(p[0] as f32, p[1] as f32, camera.height_m as f32);
            for u in 0..config.width {
                let a = (f64::from(u) + 0.5 - k.cx) / k.fx;
                let (dx, dy) = (sin * a + cos, -cos * a + sin);
                for v in 0..config.height {
                    let b = (f64::from(v) + 0.5 - k.cy) / k.fy;
                    let ray = Ray::new(o, Vector::new(dx as f32, dy as f32, -b as f32));
                    let hit = trimesh.cast_local_ray_and_get_normal(
                        &ray,
                        camera.max_depth_m as f32,
                        false,
                    );
                    plain[v as usize * config.width as usize + u as usize] =
                        hit.map_or(0.0, |h| h.time_of_impact);
                }
            }
            plain_s += t0.elapsed().as_secs_f64();
            renderer.render(p[0], p[1], p[2], &mut image, &mut labels);
            depth_mismatched_px += image
                .depth_m
                .iter()
                .zip(&labels.labels)
                .zip(&plain)
                .filter(|((d, l), q)| **l != crate::render::LABEL_NONE && (**d - **q).abs() > 1e-3)
                .count();
        }
        let fps = 1.0 / render_s;
        let target = mesh_target_fps(requested);
        rows.push(MeshRenderRow {
            triangles_requested: requested,
            triangles: meshes.triangle_count(),
            build_s,
            fps,
            ms_per_frame: render_s * 1e3,
            frames: poses.len(),
            parry_plain_fps: n_base as f64 / plain_s,
            parry_plain_frames: n_base,
            depth_mismatched_px,
            target_fps: target,
            meets_target: fps >= target,
        });
    }
    Ok(rows)
}
