//! What perception hands to the scene graph: one detected object instance in one frame,
//! already lifted to the world frame. The simulated detector and the ONNX chain both
//! produce this; neither may put instance ids or goal identity in it.

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

/// An RGB u8 image patch (row-major, 3 bytes a pixel) kept as an observation image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageCrop {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl ImageCrop {
    /// This crop shrunk (box filter, each output pixel the mean of the source pixels it
    /// covers) so that neither side exceeds `max_side` pixels, keeping the aspect ratio;
    /// unchanged when it already fits, or when its pixel buffer does not match its size.
    pub fn fitted(&self, max_side: u32) -> ImageCrop {
        let (w, h) = (self.width as usize, self.height as usize);
        let longest = self.width.max(self.height);
        if max_side == 0 || longest <= max_side || self.rgb.len() != w * h * 3 {
            return self.clone();
        }
        let scale = f64::from(max_side) / f64::from(longest);
        let out_w = ((w as f64 * scale).round() as usize).clamp(1, max_side as usize);
        let out_h = ((h as f64 * scale).round() as usize).clamp(1, max_side as usize);
        let mut rgb = Vec::with_capacity(out_w * out_h * 3);
        for oy in 0..out_h {
            let (y0, y1) = (
                oy * h / out_h,
                ((oy + 1) * h / out_h).max(oy * h / out_h + 1),
            );
            for ox in 0..out_w {
                let (x0, x1) = (
                    ox * w / out_w,
                    ((ox + 1) * w / out_w).max(ox * w / out_w + 1),
                );
                let mut sum = [0u32; 3];
                for y in y0..y1 {
                    for x in x0..x1 {
                        let i = (y * w + x) * 3;
                        for (c, s) in sum.iter_mut().enumerate() {
                            *s += u32::from(self.rgb[i + c]);
                        }
                    }
                }
                let n = ((y1 - y0) * (x1 - x0)) as u32;
                rgb.extend(sum.iter().map(|s| ((s + n / 2) / n) as u8));
            }
        }
        ImageCrop {
            width: out_w as u32,
            height: out_h as u32,
            rgb,
        }
    }
}

/// One view of an object: where the camera was and where the object appeared.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationView {
    /// Sequence number of the frame the view comes from.
    pub frame_seq: u64,
    pub t_world_camera: Isometry3<f64>,
    /// Bounding box in pixels: x0, y0, x1, y1 (exclusive upper bounds).
    pub bbox_px: [u32; 4],
    /// How informative the view is (e.g. mask area × detector score); larger is better.
    pub quality: f32,
    pub crop: Option<ImageCrop>,
}

/// One detected object in one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// Open-vocabulary label, e.g. "mug".
    pub category: String,
    /// Descriptive words the detector saw (colour, material, size), possibly empty.
    pub attributes: Vec<String>,
    /// Detector confidence in [0, 1].
    pub score: f32,
    /// Outlier-robust centre of the object's 3-D points, world frame, metres.
    pub centroid_world: Point3<f64>,
    /// Axis-aligned extent of the object's 3-D points, world frame, metres.
    pub extent_world_m: Vector3<f64>,
    /// Visual-semantic feature (L2-normalised), empty until an embedder fills it.
    pub feature: Vec<f32>,
    pub view: ObservationView,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fitted_averages_blocks_keeps_the_aspect_and_leaves_small_or_bad_crops_alone() {
        // 4×2, left half black, right half white → 2×1 at max side 2: one black, one white.
        let mut rgb = Vec::new();
        for _ in 0..2 {
            for x in 0..4 {
                let v = if x < 2 { 0 } else { 255 };
                rgb.extend([v, v, v]);
            }
        }
        let crop = ImageCrop {
            width: 4,
            height: 2,
            rgb,
        };
        let small = crop.fitted(2);
        assert_eq!((small.width, small.height), (2, 1));
        assert_eq!(small.rgb, vec![0, 0, 0, 255, 255, 255]);
        // A 3×3 average: the mean of a 0/255 checkerboard's block, rounded.
        let board = ImageCrop {
            width: 6,
            height: 6,
            rgb: (0..36)
                .flat_map(|i| {
                    let v = if (i % 6 + i / 6) % 2 == 0 { 0 } else { 255 };
                    [v, v, v]
                })
                .collect(),
        };
        let two = board.fitted(2);
        assert_eq!((two.width, two.height), (2, 2));
        assert!(
            two.rgb.iter().all(|&v| v == 113 || v == 142),
            "{:?}",
            two.rgb
        );
        assert_eq!(crop.fitted(4), crop, "fits already");
        assert_eq!(crop.fitted(0), crop, "0: no bound");
        let bad = ImageCrop {
            width: 10,
            height: 10,
            rgb: vec![1, 2, 3],
        };
        assert_eq!(
            bad.fitted(2),
            bad,
            "a buffer that does not match its size is left"
        );
        // A sliver keeps at least one pixel on its short side.
        let sliver = ImageCrop {
            width: 1000,
            height: 1,
            rgb: vec![7; 3000],
        };
        assert_eq!((sliver.fitted(10).width, sliver.fitted(10).height), (10, 1));
    }
}
