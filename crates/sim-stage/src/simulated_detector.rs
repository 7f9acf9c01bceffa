//! The simulated detector behind the perception stage (`chain = "simulated"`), for a
//! graph whose frames come from the simulator. The `sensor/rgbd` frame carries no
//! instance labels (a real camera has none), so this chain loads the same scene file as
//! the simulator and recovers the labels by casting each pixel's ray from the frame's own
//! pose and intrinsics — the rays the renderer cast, so labels and depth agree. The labels
//! stay inside `cgfm_sim::perception::SimulatedDetector`; only `Detection`s leave.

use std::path::{Path, PathBuf};

use cgfm_core::detection::Detection;
use cgfm_sim::perception::{DetectorConfig, DetectorInput, SimulatedDetector};
use cgfm_sim::render::{LABEL_NONE, LabelImage, Raycaster, RgbdImage};
use cgfm_sim::scene::Scene;
use cgfm_stages::frames::CapturedFrame;
use cgfm_stages::perception_stage::Detector;
use serde::Deserialize;

/// The `[simulated]` section of a perception stage config.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulatedConfig {
    /// The simulator's scene file (relative to the stage config).
    pub scene: PathBuf,
    /// Noise of the simulated detector; all keys of `cgfm_sim`'s `DetectorConfig`.
    #[serde(default)]
    pub detector: DetectorConfig,
}

/// Farther than any indoor scene; the detector applies its own range limit.
const RAY_LIMIT_M: f64 = 100.0;

pub struct SimulatedChain {
    raycaster: Raycaster,
    detector: SimulatedDetector,
    image: RgbdImage,
    labels: LabelImage,
}

impl SimulatedChain {
    pub fn load(scene_path: &Path, config: DetectorConfig) -> Result<Self, String> {
        let text = std::fs::read_to_string(scene_path)
            .map_err(|e| format!("reading the scene {}: {e}", scene_path.display()))?;
        let scene =
            Scene::from_json(&text).map_err(|e| format!("scene {}: {e}", scene_path.display()))?;
        Ok(Self::new(scene, config))
    }

    pub fn new(scene: Scene, config: DetectorConfig) -> Self {
        Self {
            raycaster: Raycaster::new(&scene),
            detector: SimulatedDetector::new(&scene, config),
            image: RgbdImage::new(1, 1),
            labels: LabelImage::new(1, 1),
        }
    }

    /// Instance labels of every pixel of `frame`, by ray casting the scene.
    pub fn labels_for(&self, frame: &CapturedFrame, labels: &mut LabelImage) {
        let k = frame.intrinsics;
        let (w, h) = (k.width, k.height);
        if labels.width != w || labels.height != h {
            *labels = LabelImage::new(w, h);
        }
        let r = frame.t_world_camera.rotation.to_rotation_matrix();
        let m = r.matrix();
        let t = frame.t_world_camera.translation.vector;
        let origin = [t.x, t.y, t.z];
        for v in 0..h {
            for u in 0..w {
                // Camera-frame direction (a, b, 1): the ray parameter is the optical depth.
                let ray = k.ray_camera(u, v);
                let d = m * ray;
                let hit = self.raycaster.cast(origin, [d.x, d.y, d.z], RAY_LIMIT_M);
                labels.labels[(v * w + u) as usize] = hit.map_or(LABEL_NONE, |hit| hit.label);
            }
        }
    }

    /// The detections of `frame`, as the simulator's own detector reports them.
    pub fn detect_frame(&mut self, frame: &CapturedFrame) -> Vec<Detection> {
        let mut labels = std::mem::replace(&mut self.labels, LabelImage::new(1, 1));
        self.labels_for(frame, &mut labels);
        self.labels = labels;
        let k = frame.intrinsics;
        if self.image.width != k.width || self.image.height != k.height {
            self.image = RgbdImage::new(k.width, k.height);
        }
        self.image.rgb.copy_from_slice(&frame.rgb);
        self.image.depth_m.copy_from_slice(&frame.depth_m);
        let input = DetectorInput {
            frame_seq: frame.seq,
            t_world_camera: &frame.t_world_camera,
            intrinsics: &frame.intrinsics,
            image: &self.image,
            labels: &self.labels,
        };
        self.detector.detect(&input)
    }
}

impl Detector for SimulatedChain {
    fn name(&self) -> &'static str {
        "simulated"
    }

    fn provider(&self) -> &'static str {
        "cpu"
    }

    fn detect(&mut self, frame: &CapturedFrame) -> Result<Vec<Detection>, String> {
        Ok(self.detect_frame(frame))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgfm_core::camera::t_world_camera;
    use cgfm_sim::generate::{GeneratorConfig, generate_house};
    use cgfm_sim::render::{CameraConfig, Renderer};

    #[test]
    fn recovered_labels_equal_the_renderers_and_detections_match_in_process() {
        let scene = generate_house(&GeneratorConfig {
            seed: 3,
            target_objects: Some(40),
            ..Default::default()
        });
        let camera = CameraConfig {
            width: 96,
            height: 72,
            ..CameraConfig::default()
        };
        let renderer = Renderer::new(&scene, camera);
        let (mut image, mut labels) = (RgbdImage::new(1, 1), LabelImage::new(1, 1));
        // A pose inside the first room, looking at its centre.
        let room = &scene.rooms[0];
        let centre = [
            (room.min_m[0] + room.max_m[0]) / 2.0,
            (room.min_m[1] + room.max_m[1]) / 2.0,
        ];
        let (x, y) = (room.min_m[0] + 0.5, room.min_m[1] + 0.5);
        let yaw = (centre[1] - y).atan2(centre[0] - x);
        renderer.render(x, y, yaw, &mut image, &mut labels);
        let frame = CapturedFrame {
            seq: 9,
            stamp_ns: 0,
            t_world_camera: t_world_camera(x, y, yaw, camera.height_m),
            intrinsics: camera.intrinsics(),
            rgb: image.rgb.clone(),
            depth_m: image.depth_m.clone(),
        };
        let chain = SimulatedChain::new(scene.clone(), DetectorConfig::perfect());
        let mut recovered = LabelImage::new(1, 1);
        chain.labels_for(&frame, &mut recovered);
        let visible = labels.labels.iter().filter(|&&l| l != LABEL_NONE).count();
        assert!(visible > 0, "the view sees something");
        // Pixels with a depth return must agree; beyond the camera's range the renderer
        // reports no label while the chain's longer rays may still hit.
        let disagree = (0..labels.labels.len())
            .filter(|&i| image.depth_m[i] > 0.0 && labels.labels[i] != recovered.labels[i])
            .count();
        assert_eq!(disagree, 0);

        let mut chain = SimulatedChain::new(scene.clone(), DetectorConfig::perfect());
        let mut reference = SimulatedDetector::new(&scene, DetectorConfig::perfect());
        let pose = t_world_camera(x, y, yaw, camera.height_m);
        let k = camera.intrinsics();
        let expected = reference.detect(&DetectorInput {
            frame_seq: 9,
            t_world_camera: &pose,
            intrinsics: &k,
            image: &image,
            labels: &labels,
        });
        let got = chain.detect_frame(&frame);
        assert_eq!(got, expected);
    }
}
