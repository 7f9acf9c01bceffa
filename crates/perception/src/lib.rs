//! Perception for real cameras (paper §II-B1; docs/design.md, perception and embeddings):
//! open-vocabulary detection (YOLOv8 / YOLO-World), promptable masks (SAM / MobileSAM) and
//! CLIP-family image–text features, all ONNX exports the user supplies, run through ONNX
//! Runtime (`ort`, with the runtime library and environment that `cgfm-embed` loads). The
//! chain turns one RGB-D frame into [`cgfm_core::detection::Detection`]s: boxes → masks →
//! world-frame points (median / trimmed) → centroid, extent, crop and L2-normalised
//! feature. It also re-detects an image goal in an observation image (§II-C3).
//!
//! Every adapter reads its tensors' names and shapes from the model and refuses one that
//! does not fit, naming the tensor and the shape it expected. This crate must not
//! download anything, know about the bus or the simulator, or leak anything but what a
//! camera could see into a detection.

pub mod bench;
pub mod chain;
pub mod clip;
pub mod config;
mod error;
pub mod image;
pub mod image_goal;
pub mod lift;
pub mod runtime;
pub mod sam;
pub mod yolo;

pub use chain::{Frame, PerceptionChain};
pub use config::PerceptionConfig;
pub use error::PerceptionError;
pub use image::RgbImage;
pub use runtime::Runtime;

/// Cosine similarity of two embeddings (the shared definition in `cgfm-embed`).
pub use cgfm_embed::cosine_similarity as similarity;

/// One detector box in original-image pixels (x0, y0, x1, y1), before segmentation.
#[derive(Clone, Debug, PartialEq)]
pub struct BoxDetection {
    pub bbox_px: [f32; 4],
    /// Index into the detector's vocabulary.
    pub class_id: usize,
    pub category: String,
    pub score: f32,
}

/// A binary object mask at the image's full resolution, row-major.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mask {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<bool>,
}

impl Mask {
    pub fn empty(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            pixels: vec![false; width as usize * height as usize],
        }
    }

    /// Sets the pixels of [x0, y0, x1, y1) (clamped to the mask).
    pub fn fill_box(&mut self, bbox_px: [u32; 4]) {
        let (x1, y1) = (bbox_px[2].min(self.width), bbox_px[3].min(self.height));
        for v in bbox_px[1].min(y1)..y1 {
            let row = v as usize * self.width as usize;
            for u in bbox_px[0].min(x1)..x1 {
                self.pixels[row + u as usize] = true;
            }
        }
    }

    /// The mask of a detector box (what the chain uses when no segmenter is configured).
    pub fn from_box(width: u32, height: u32, bbox_px: [f32; 4]) -> Self {
        let mut mask = Self::empty(width, height);
        let px = |x: f32| x.max(0.0).round() as u32;
        mask.fill_box([
            px(bbox_px[0]),
            px(bbox_px[1]),
            px(bbox_px[2]),
            px(bbox_px[3]),
        ]);
        mask
    }

    pub fn area(&self) -> usize {
        self.pixels.iter().filter(|p| **p).count()
    }
}

/// Finds objects of its vocabulary in an image.
pub trait Detector: Send {
    fn vocabulary(&self) -> &[String];
    /// Boxes after NMS, best first.
    fn detect(&mut self, image: &RgbImage<'_>) -> Result<Vec<BoxDetection>, PerceptionError>;
}

/// Turns box prompts into masks.
pub trait Segmenter: Send {
    /// One full-resolution mask per box, in order.
    fn segment(
        &mut self,
        image: &RgbImage<'_>,
        boxes_px: &[[f32; 4]],
    ) -> Result<Vec<Mask>, PerceptionError>;
}

/// Joint image–text embedding space (CLIP family); every vector is L2-normalised.
pub trait ImageTextEmbedder: Send {
    fn dimension(&self) -> usize;
    fn embed_images(&mut self, images: &[RgbImage<'_>]) -> Result<Vec<Vec<f32>>, PerceptionError>;
    fn embed_texts(&mut self, texts: &[&str]) -> Result<Vec<Vec<f32>>, PerceptionError>;
}
