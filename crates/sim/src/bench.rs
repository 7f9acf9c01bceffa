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
    // Poses spread over the navigable floor, headings cycling through 30° steps.
    let cells: Vec<_> = nav.navigable_cells().collect();
    if cells.is_empty() {
        return Err(bad("the house has no navigable floor"));
    }
    let poses: Vec<[f64; 3]> = (0..config.frames)
        .map(|i| {
            let p = nav.cell_centre(cells[(i * 7919) % cells.len()]);
            [p[0], p[1], (i % 12) as f64 * 30f64.to_radians()]
        })
        .collect();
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
