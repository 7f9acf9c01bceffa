//! `sim/truth` — what the simulator knows about one frame that a camera does not: the
//! instance label of every pixel, and per label the category and attribute words. Only
//! the simulator writes it, and only a perception stage in its simulated-detector mode
//! reads it (`cgfm-perception --sim-truth`): it runs the simulator's detector — misses,
//! label confusion, false positives, lifting with the frame's depth — on these labels,
//! so the graph has a perception process as on a robot and still gives exactly the
//! detections of the in-process run. No planning stage may read it.
//!
//! Latest-only, like the frame it belongs to (one per `sensor/rgbd` frame, same
//! sequence number): a reader that fell behind skips frames, it never holds the
//! simulator up.

use serde::{Deserialize, Serialize};

use crate::{Channel, Delivery, Message};

pub const TRUTH: Channel = Channel {
    name: "sim/truth",
    delivery: Delivery::LatestOnly,
};

/// The simulated detector's settings (`cgfm_sim::perception::DetectorConfig`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetectorSettings {
    pub miss_rate: f64,
    pub false_positive_rate: f64,
    pub label_confusion_rate: f64,
    pub min_mask_px: u32,
    pub max_range_m: f64,
    pub crops: bool,
    /// The seed of the episode's detector stream.
    pub seed: u64,
}

/// One instance label's category and attribute words.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthInstance {
    pub category: String,
    pub attributes: Vec<String>,
}

/// The ground truth of one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimTruth {
    /// Sequence number of the `sensor/rgbd` frame these labels belong to.
    pub frame_seq: u64,
    /// A new value each time a simulator process starts (a restarted simulator begins
    /// its episodes anew): with `episode_id` and `episode_first_seq` it names one detector
    /// stream, so that a checkpoint of an earlier run is never continued.
    pub source_id: u64,
    pub episode_id: String,
    /// The frame sequence number the episode started at (the same house may come back in
    /// a later episode).
    pub episode_first_seq: u64,
    /// The simulator's own number of this frame within its scene (1 for the first),
    /// which the detector stamps on its observation views.
    pub scene_frame_seq: u64,
    pub detector: DetectorSettings,
    /// The scene's categories, in the order a confused label is drawn from.
    pub categories: Vec<String>,
    /// Label `i + 1` is `instances[i]`.
    pub instances: Vec<TruthInstance>,
    pub width: u32,
    pub height: u32,
    /// The label image, row-major, as (label, run length) pairs.
    pub label_runs: Vec<(u32, u32)>,
}

impl Message for SimTruth {
    const CHANNEL: Channel = TRUTH;
    const SCHEMA_ID: u16 = 22;
    const VERSION: u16 = 1;
}

/// Why a [`SimTruth`]'s labels cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TruthError {
    #[error("label runs cover {covered} pixels, the {width}x{height} frame has {pixels}")]
    RunsDoNotCover {
        covered: u64,
        pixels: u64,
        width: u32,
        height: u32,
    },
}

impl SimTruth {
    /// Run-length codes a row-major label image.
    pub fn encode_labels(labels: &[u32]) -> Vec<(u32, u32)> {
        let mut runs: Vec<(u32, u32)> = Vec::new();
        for &label in labels {
            match runs.last_mut() {
                Some((l, n)) if *l == label && *n < u32::MAX => *n += 1,
                _ => runs.push((label, 1)),
            }
        }
        runs
    }

    /// The label image, one label per pixel; refused unless the runs cover exactly
    /// `width × height` pixels.
    pub fn labels(&self) -> Result<Vec<u32>, TruthError> {
        let pixels = u64::from(self.width) * u64::from(self.height);
        let covered: u64 = self.label_runs.iter().map(|&(_, n)| u64::from(n)).sum();
        if covered != pixels {
            return Err(TruthError::RunsDoNotCover {
                covered,
                pixels,
                width: self.width,
                height: self.height,
            });
        }
        let mut labels = Vec::with_capacity(pixels as usize);
        for &(label, n) in &self.label_runs {
            labels.extend(std::iter::repeat_n(label, n as usize));
        }
        Ok(labels)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(width: u32, height: u32, labels: &[u32]) -> SimTruth {
        SimTruth {
            frame_seq: 1,
            source_id: 5,
            episode_id: "e".into(),
            episode_first_seq: 0,
            scene_frame_seq: 1,
            detector: DetectorSettings {
                miss_rate: 0.0,
                false_positive_rate: 0.0,
                label_confusion_rate: 0.0,
                min_mask_px: 1,
                max_range_m: 6.0,
                crops: false,
                seed: 0,
            },
            categories: Vec::new(),
            instances: Vec::new(),
            width,
            height,
            label_runs: SimTruth::encode_labels(labels),
        }
    }

    #[test]
    fn labels_survive_run_length_coding() {
        let labels = [0, 0, 3, 3, 3, u32::MAX, 0, 7];
        let t = truth(4, 2, &labels);
        assert_eq!(
            t.label_runs,
            vec![(0, 2), (3, 3), (u32::MAX, 1), (0, 1), (7, 1)]
        );
        assert_eq!(t.labels().expect("covers"), labels);
    }

    #[test]
    fn runs_that_do_not_cover_the_frame_are_refused() {
        let t = truth(4, 3, &[1, 1, 2]);
        assert_eq!(
            t.labels(),
            Err(TruthError::RunsDoNotCover {
                covered: 3,
                pixels: 12,
                width: 4,
                height: 3
            })
        );
    }
}
