//! `cgfm bench perception`: median time per frame of each configured model and of the
//! whole chain on one synthetic RGB-D frame, next to the Rust preprocessing of the same
//! frame as the in-run baseline (what the models cost beyond getting their input ready).

use std::time::Instant;

use cgfm_core::camera::{PinholeIntrinsics, t_world_camera};
use nalgebra::Isometry3;
use serde::Serialize;

use crate::config::{CLIP_MEAN, CLIP_STD, PerceptionConfig};
use crate::image::{clip_preprocess, letterbox, sam_preprocess};
use crate::image_goal::pixel_box;
use crate::lift::DepthView;
use crate::{Frame, PerceptionChain, PerceptionError, RgbImage};

/// One timed step.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BenchRow {
    pub name: String,
    /// "baseline" (Rust preprocessing only), "model" or "chain".
    pub kind: &'static str,
    pub median_ms: f64,
    pub frames_per_s: f64,
    pub runs: usize,
    /// Boxes or detections the step handled per frame.
    pub items: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PerceptionBench {
    pub width: u32,
    pub height: u32,
    pub provider: &'static str,
    pub rows: Vec<BenchRow>,
}

/// A 640 × 480-style frame with red, green and blue squares (on a 32 px grid) at 2 m in
/// front of a wall at 4 m: real detectors may find nothing in it, the timings still hold.
pub struct SyntheticFrame {
    pub rgb: Vec<u8>,
    pub depth_m: Vec<f32>,
    pub intrinsics: PinholeIntrinsics,
    pub t_world_camera: Isometry3<f64>,
}

impl SyntheticFrame {
    pub fn new(width: u32, height: u32) -> Self {
        let mut rgb = [128u8, 128, 128].repeat((width * height) as usize);
        let mut depth_m = vec![4.0f32; (width * height) as usize];
        let side = 96u32.min(width / 4).min(height / 2);
        let squares = [
            ([255u8, 0, 0], width / 2 - side / 2, height / 2 - side / 2),
            ([0, 255, 0], width / 16, height / 16),
            (
                [0, 0, 255],
                width - side - width / 16,
                height - side - height / 16,
            ),
        ];
        for (colour, x0, y0) in squares {
            for v in y0..(y0 + side).min(height) {
                for u in x0..(x0 + side).min(width) {
                    let i = (v * width + u) as usize;
                    rgb[3 * i..3 * i + 3].copy_from_slice(&colour);
                    depth_m[i] = 2.0;
                }
            }
        }
        Self {
            rgb,
            depth_m,
            intrinsics: PinholeIntrinsics::from_hfov(width, height, 79f64.to_radians()),
            t_world_camera: t_world_camera(0.0, 0.0, 0.0, 1.31),
        }
    }

    pub fn frame(&self) -> Result<Frame<'_>, PerceptionError> {
        Ok(Frame {
            seq: 0,
            image: RgbImage::new(self.intrinsics.width, self.intrinsics.height, &self.rgb)?,
            depth: DepthView {
                depth_m: &self.depth_m,
                intrinsics: &self.intrinsics,
                t_world_camera: &self.t_world_camera,
            },
        })
    }
}

/// Runs `step` `warmup + runs` times; the median of the last `runs`.
fn time<T>(
    warmup: usize,
    runs: usize,
    mut step: impl FnMut() -> Result<T, PerceptionError>,
) -> Result<f64, PerceptionError> {
    for _ in 0..warmup {
        step()?;
    }
    let mut ms = Vec::with_capacity(runs.max(1));
    for _ in 0..runs.max(1) {
        let started = Instant::now();
        step()?;
        ms.push(started.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    Ok(cgfm_core::quantile::nearest_rank(&ms, 0.5).unwrap_or(f64::NAN))
}

fn row(
    name: impl Into<String>,
    kind: &'static str,
    median_ms: f64,
    runs: usize,
    items: usize,
) -> BenchRow {
    BenchRow {
        name: name.into(),
        kind,
        median_ms,
        frames_per_s: if median_ms > 0.0 {
            1e3 / median_ms
        } else {
            f64::INFINITY
        },
        runs,
        items,
    }
}

/// Times preprocessing, every configured model and the whole chain on a synthetic frame.
pub fn run_perception_bench(
    config: &PerceptionConfig,
    width: u32,
    height: u32,
    warmup: usize,
    runs: usize,
) -> Result<PerceptionBench, PerceptionError> {
    let mut chain = PerceptionChain::from_config(config)?;
    let synthetic = SyntheticFrame::new(width, height);
    let frame = synthetic.frame()?;
    let image = frame.image;
    let mut rows = Vec::new();

    if let Some(d) = &config.detector {
        let (w, h) = (d.input_width.unwrap_or(640), d.input_height.unwrap_or(640));
        let ms = time(warmup, runs, || Ok(letterbox(&image, w, h)))?;
        rows.push(row(
            format!("letterbox {w}x{h} (Rust)"),
            "baseline",
            ms,
            runs,
            1,
        ));
    }
    if let Some(c) = &config.clip {
        let s = c.image_size.unwrap_or(224);
        let ms = time(warmup, runs, || {
            Ok(clip_preprocess(&image, s, CLIP_MEAN, CLIP_STD))
        })?;
        rows.push(row(
            format!("CLIP preprocess {s} (Rust)"),
            "baseline",
            ms,
            runs,
            1,
        ));
    }
    if let Some(s) = &config.segmenter {
        let l = s.long_side.unwrap_or(1024);
        let ms = time(warmup, runs, || Ok(sam_preprocess(&image, l)))?;
        rows.push(row(
            format!("SAM preprocess {l} (Rust)"),
            "baseline",
            ms,
            runs,
            1,
        ));
    }

    let boxes = chain.detector_mut().detect(&image)?;
    let ms = time(warmup, runs, || chain.detector_mut().detect(&image))?;
    let detector_name = match config.detector.as_ref().map(|d| d.kind) {
        Some(crate::config::DetectorKind::YoloWorld) => "detector (YOLO-World)",
        _ => "detector (YOLOv8)",
    };
    rows.push(row(detector_name, "model", ms, runs, boxes.len()));

    // Segment and embed what the detector found, or one centre box if it found nothing.
    let prompts: Vec<[f32; 4]> = if boxes.is_empty() {
        let (w, h) = (width as f32, height as f32);
        vec![[w * 0.4, h * 0.4, w * 0.6, h * 0.6]]
    } else {
        boxes.iter().map(|b| b.bbox_px).collect()
    };
    if let Some(segmenter) = chain.segmenter_mut() {
        let ms = time(warmup, runs, || segmenter.segment(&image, &prompts))?;
        rows.push(row(
            "segmenter (SAM encoder + decoder)",
            "model",
            ms,
            runs,
            prompts.len(),
        ));
    }
    if let Some(embedder) = chain.embedder_mut() {
        let crops: Vec<_> = prompts
            .iter()
            .map(|b| image.crop(pixel_box(&image, *b)))
            .collect();
        let views = crops
            .iter()
            .map(RgbImage::from_crop)
            .collect::<Result<Vec<_>, _>>()?;
        let ms = time(warmup, runs, || embedder.embed_images(&views))?;
        rows.push(row(
            "CLIP image encoder (crops)",
            "model",
            ms,
            runs,
            views.len(),
        ));
    }
    let detections = chain.process(&frame)?.len();
    let ms = time(warmup, runs, || chain.process(&frame))?;
    rows.push(row("whole chain per frame", "chain", ms, runs, detections));
    Ok(PerceptionBench {
        width,
        height,
        provider: chain.provider(),
        rows,
    })
}
