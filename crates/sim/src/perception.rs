//! Simulated perception: a detector built on the renderer's instance labels, standing in
//! for the open-vocabulary detector + segmenter. Per visible instance it reports the
//! category and attribute words from the scene, a mask's bounding box, an outlier-robust
//! 3-D centroid and extent from the back-projected depth, and an RGB crop — with a
//! configurable miss rate, false positives and label confusion.
//!
//! What the agent gets is exactly what a real detector could produce from the RGB-D
//! frame: no instance ids, no object ids, no goal identity. Detections are returned in a
//! shuffled order so that not even the label order leaks.

use std::collections::BTreeMap;

use cgfm_core::camera::PinholeIntrinsics;
use cgfm_core::detection::{Detection, ImageCrop, ObservationView};
use nalgebra::{Isometry3, Point3, Vector3};
use rand::seq::{IndexedRandom, SliceRandom};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::colour::PALETTE;
use crate::render::{LABEL_NONE, LABEL_STRUCTURE, LabelImage, RgbdImage};
use crate::scene::Scene;

/// Detector noise and limits.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorConfig {
    /// Probability that a visible instance is not reported.
    pub miss_rate: f64,
    /// Probability per frame of one spurious detection on background pixels.
    pub false_positive_rate: f64,
    /// Probability that a reported instance gets another category of the scene.
    pub label_confusion_rate: f64,
    /// Instances with fewer mask pixels are not detected.
    pub min_mask_px: usize,
    /// Pixels farther than this are ignored (detectors fail on tiny far objects).
    pub max_range_m: f64,
    /// Keep an RGB crop of the box in the observation view.
    pub crops: bool,
    pub seed: u64,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            miss_rate: 0.1,
            false_positive_rate: 0.05,
            label_confusion_rate: 0.05,
            min_mask_px: 40,
            max_range_m: 6.0,
            crops: true,
            seed: 0,
        }
    }
}

impl DetectorConfig {
    /// A detector that sees every instance above the size limit, correctly labelled.
    pub fn perfect() -> Self {
        Self {
            miss_rate: 0.0,
            false_positive_rate: 0.0,
            label_confusion_rate: 0.0,
            ..Self::default()
        }
    }
}

/// What the detector knows of a scene: per instance label (label `i + 1` is
/// `instances[i]`) the category and attribute words a perfect recogniser would report,
/// and the scene's categories that a confused label is drawn from. The simulator hands
/// it over with each frame's labels (`sim/truth`), so a perception process runs the same
/// detector without the scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InstanceTable {
    pub categories: Vec<String>,
    pub instances: Vec<InstanceInfo>,
}

/// One instance of an [`InstanceTable`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InstanceInfo {
    pub category: String,
    pub attributes: Vec<String>,
}

impl InstanceTable {
    pub fn of(scene: &Scene) -> Self {
        Self {
            categories: scene.categories(),
            instances: scene
                .objects
                .iter()
                .map(|o| InstanceInfo {
                    category: o.category.clone(),
                    attributes: o.attributes.words(),
                })
                .collect(),
        }
    }
}

/// The simulated detector (stateful only through its random stream).
#[derive(Clone, Debug)]
pub struct SimulatedDetector {
    config: DetectorConfig,
    rng: ChaCha8Rng,
    table: InstanceTable,
}

/// One frame as the detector sees it.
pub struct DetectorInput<'a> {
    pub frame_seq: u64,
    pub t_world_camera: &'a Isometry3<f64>,
    pub intrinsics: &'a PinholeIntrinsics,
    pub image: &'a RgbdImage,
    /// Ground-truth labels: read here, never passed on.
    pub labels: &'a LabelImage,
}

impl SimulatedDetector {
    pub fn new(scene: &Scene, config: DetectorConfig) -> Self {
        Self::with_table(InstanceTable::of(scene), config)
    }

    /// The detector of a scene known only by its [`InstanceTable`]; the same random
    /// stream as [`SimulatedDetector::new`] on that scene.
    pub fn with_table(table: InstanceTable, config: DetectorConfig) -> Self {
        let rng = ChaCha8Rng::seed_from_u64(config.seed);
        Self { config, rng, table }
    }

    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    pub fn table(&self) -> &InstanceTable {
        &self.table
    }

    /// Where the random stream stands (words drawn since the seed): with
    /// [`SimulatedDetector::set_stream_position`] a restarted detector continues exactly.
    pub fn stream_position(&self) -> u128 {
        self.rng.get_word_pos()
    }

    pub fn set_stream_position(&mut self, position: u128) {
        self.rng.set_word_pos(position);
    }

    pub fn detect(&mut self, input: &DetectorInput<'_>) -> Vec<Detection> {
        let (w, h) = (input.image.width, input.image.height);
        let max_range = self.config.max_range_m as f32;
        let mut masks: BTreeMap<u32, Vec<u32>> = BTreeMap::new();
        for (i, &label) in input.labels.labels.iter().enumerate() {
            let d = input.image.depth_m[i];
            if label != LABEL_NONE && label != LABEL_STRUCTURE && d > 0.0 && d <= max_range {
                masks.entry(label).or_default().push(i as u32);
            }
        }
        let mut detections = Vec::new();
        for (label, pixels) in masks {
            if pixels.len() < self.config.min_mask_px {
                continue;
            }
            let Some(object) = self.table.instances.get(label as usize - 1) else {
                continue;
            };
            if self.rng.random_bool(self.config.miss_rate.clamp(0.0, 1.0)) {
                continue;
            }
            let mut category = object.category.clone();
            let attributes = object.attributes.clone();
            if self
                .rng
                .random_bool(self.config.label_confusion_rate.clamp(0.0, 1.0))
            {
                let others: Vec<&String> = self
                    .table
                    .categories
                    .iter()
                    .filter(|c| **c != category)
                    .collect();
                if let Some(c) = others.choose(&mut self.rng) {
                    category = (*c).clone();
                }
            }
            let area = pixels.len() as f32;
            let score =
                (0.55 + 0.4 * (area / 3000.0).min(1.0) + self.rng.random_range(-0.05..0.05))
                    .clamp(0.05, 1.0);
            if let Some(d) = self.lift(input, &pixels, category, attributes, score, w) {
                detections.push(d);
            }
        }
        if self
            .rng
            .random_bool(self.config.false_positive_rate.clamp(0.0, 1.0))
            && let Some(d) = self.false_positive(input, w, h)
        {
            detections.push(d);
        }
        detections.shuffle(&mut self.rng);
        detections
    }

    /// A spurious detection on a background patch (wall, floor).
    fn false_positive(&mut self, input: &DetectorInput<'_>, w: u32, h: u32) -> Option<Detection> {
        let category = self.table.categories.choose(&mut self.rng)?.clone();
        let colour = PALETTE
            .choose(&mut self.rng)
            .map(|(n, _)| (*n).to_owned())?;
        let size = self.rng.random_range(12..40u32);
        let u0 = self.rng.random_range(0..w.saturating_sub(size).max(1));
        let v0 = self.rng.random_range(0..h.saturating_sub(size).max(1));
        let mut pixels = Vec::new();
        for v in v0..(v0 + size).min(h) {
            for u in u0..(u0 + size).min(w) {
                let i = (v * w + u) as usize;
                let label = input.labels.labels[i];
                if (label == LABEL_NONE || label == LABEL_STRUCTURE) && input.image.depth_m[i] > 0.0
                {
                    pixels.push(i as u32);
                }
            }
        }
        if pixels.len() < self.config.min_mask_px {
            return None;
        }
        let score = self.rng.random_range(0.25..0.6);
        self.lift(input, &pixels, category, vec![colour], score, w)
    }

    /// Box, robust 3-D summary and crop of a mask.
    fn lift(
        &self,
        input: &DetectorInput<'_>,
        pixels: &[u32],
        category: String,
        attributes: Vec<String>,
        score: f32,
        w: u32,
    ) -> Option<Detection> {
        let mut bbox = [u32::MAX, u32::MAX, 0, 0];
        let mut xs = Vec::with_capacity(pixels.len());
        let mut ys = Vec::with_capacity(pixels.len());
        let mut zs = Vec::with_capacity(pixels.len());
        for &i in pixels {
            let (u, v) = (i % w, i / w);
            bbox[0] = bbox[0].min(u);
            bbox[1] = bbox[1].min(v);
            bbox[2] = bbox[2].max(u + 1);
            bbox[3] = bbox[3].max(v + 1);
            let depth = f64::from(input.image.depth_m[i as usize]);
            let p = input.t_world_camera * input.intrinsics.back_project(u, v, depth);
            xs.push(p.x);
            ys.push(p.y);
            zs.push(p.z);
        }
        let (cx, ex) = robust_centre_extent(&mut xs)?;
        let (cy, ey) = robust_centre_extent(&mut ys)?;
        let (cz, ez) = robust_centre_extent(&mut zs)?;
        let crop = self.config.crops.then(|| crop(input.image, bbox));
        Some(Detection {
            category,
            attributes,
            score,
            centroid_world: Point3::new(cx, cy, cz),
            extent_world_m: Vector3::new(ex, ey, ez),
            feature: Vec::new(),
            view: ObservationView {
                frame_seq: input.frame_seq,
                t_world_camera: *input.t_world_camera,
                bbox_px: bbox,
                quality: pixels.len() as f32 * score,
                crop,
            },
        })
    }
}

/// Median and 10th–90th percentile spread: robust to mask pixels that bleed onto the
/// background at depth edges.
fn robust_centre_extent(values: &mut [f64]) -> Option<(f64, f64)> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let at = |q: f64| values[((values.len() - 1) as f64 * q).round() as usize];
    Some((at(0.5), at(0.9) - at(0.1)))
}

/// The RGB pixels of a box.
pub fn crop(image: &RgbdImage, bbox: [u32; 4]) -> ImageCrop {
    let [x0, y0, x1, y1] = bbox;
    let (cw, ch) = (x1.saturating_sub(x0), y1.saturating_sub(y0));
    let mut rgb = Vec::with_capacity(3 * cw as usize * ch as usize);
    for v in y0..y1 {
        let start = 3 * (v * image.width + x0) as usize;
        rgb.extend_from_slice(&image.rgb[start..start + 3 * cw as usize]);
    }
    ImageCrop {
        width: cw,
        height: ch,
        rgb,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::{CameraConfig, Renderer};
    use crate::scene::{Attributes, OrientedBox, Room, SCENE_FORMAT_VERSION, SceneObject};
    use cgfm_core::camera::t_world_camera;

    fn scene() -> Scene {
        let object = |id: &str, category: &str, colour: &str, shape| SceneObject {
            id: id.into(),
            category: category.into(),
            attributes: Attributes {
                colour: colour.into(),
                material: Some("wooden".into()),
                size: None,
            },
            room: "room".into(),
            parent: None,
            shape,
            mesh: None,
        };
        Scene {
            format_version: SCENE_FORMAT_VERSION,
            scene_id: "det".into(),
            source: "test".into(),
            wall_height_m: 2.5,
            rooms: vec![Room {
                name: "room".into(),
                kind: "office".into(),
                min_m: [-1.0, -4.0],
                max_m: [8.0, 4.0],
                floor_colour: "grey".into(),
            }],
            walls: vec![],
            doors: vec![],
            objects: vec![
                object(
                    "table_1",
                    "table",
                    "brown",
                    OrientedBox::resting(3.0, 0.0, 0.0, [1.0, 1.0, 1.0], 0.0),
                ),
                object(
                    "lamp_1",
                    "lamp",
                    "yellow",
                    OrientedBox::resting(3.0, 1.5, 0.0, [0.4, 0.4, 1.6], 0.0),
                ),
            ],
            structure_meshes: vec![],
        }
    }

    fn frame(scene: &Scene) -> (RgbdImage, LabelImage, Isometry3<f64>, PinholeIntrinsics) {
        let camera = CameraConfig::default();
        let renderer = Renderer::new(scene, camera);
        let mut image = RgbdImage::new(1, 1);
        let mut labels = LabelImage::new(1, 1);
        renderer.render(0.0, 0.0, 0.0, &mut image, &mut labels);
        (
            image,
            labels,
            t_world_camera(0.0, 0.0, 0.0, camera.height_m),
            camera.intrinsics(),
        )
    }

    #[test]
    fn perfect_detector_lifts_objects_to_the_world() {
        let scene = scene();
        let (image, labels, pose, k) = frame(&scene);
        let mut detector = SimulatedDetector::new(&scene, DetectorConfig::perfect());
        let input = DetectorInput {
            frame_seq: 7,
            t_world_camera: &pose,
            intrinsics: &k,
            image: &image,
            labels: &labels,
        };
        let mut detections = detector.detect(&input);
        detections.sort_by(|a, b| a.category.cmp(&b.category));
        assert_eq!(detections.len(), 2);
        let lamp = &detections[0];
        assert_eq!(lamp.category, "lamp");
        assert_eq!(
            lamp.attributes,
            vec!["yellow".to_owned(), "wooden".to_owned()]
        );
        // The visible face of the table is x = 2.5; its centre is at y = 0.
        let table = &detections[1];
        assert!(
            (table.centroid_world.x - 2.5).abs() < 0.05,
            "{}",
            table.centroid_world
        );
        assert!(
            table.centroid_world.y.abs() < 0.05,
            "{}",
            table.centroid_world
        );
        assert!(
            (table.centroid_world.z - 0.5).abs() < 0.1,
            "{}",
            table.centroid_world
        );
        assert!(table.extent_world_m.y > 0.6 && table.extent_world_m.y < 1.0);
        assert_eq!(table.view.frame_seq, 7);
        assert!(table.feature.is_empty());
        let crop = table.view.crop.as_ref().expect("crop");
        let [x0, y0, x1, y1] = table.view.bbox_px;
        assert_eq!((crop.width, crop.height), (x1 - x0, y1 - y0));
    }

    #[test]
    fn noise_settings_take_effect() {
        let scene = scene();
        let (image, labels, pose, k) = frame(&scene);
        let input = DetectorInput {
            frame_seq: 0,
            t_world_camera: &pose,
            intrinsics: &k,
            image: &image,
            labels: &labels,
        };
        let blind = DetectorConfig {
            miss_rate: 1.0,
            false_positive_rate: 0.0,
            ..DetectorConfig::default()
        };
        assert!(
            SimulatedDetector::new(&scene, blind)
                .detect(&input)
                .is_empty()
        );
        let confused = DetectorConfig {
            label_confusion_rate: 1.0,
            ..DetectorConfig::perfect()
        };
        let d = SimulatedDetector::new(&scene, confused).detect(&input);
        assert_eq!(d.len(), 2);
        // With two categories, confusion swaps each label for the other: what is called
        // a lamp stands where the table is (y = 0), not where the lamp is (y = 1.5).
        let called_lamp = d.iter().find(|d| d.category == "lamp").expect("a lamp");
        assert!(
            called_lamp.centroid_world.y.abs() < 0.3,
            "{}",
            called_lamp.centroid_world
        );
        let hallucinating = DetectorConfig {
            false_positive_rate: 1.0,
            ..DetectorConfig::perfect()
        };
        let mut detector = SimulatedDetector::new(&scene, hallucinating);
        let total: usize = (0..20).map(|_| detector.detect(&input).len()).sum();
        assert!(total > 40, "false positives appear: {total}");
    }
}
