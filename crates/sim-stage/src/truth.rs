//! The simulated detector as its own process: the simulator publishes each frame's
//! instance labels on `sim/truth` ([`truth_of`]) instead of running its detector, and the
//! perception stage runs that detector on them ([`TruthDetector`], `cgfm-perception
//! --sim-truth`). The labels travel exactly as rendered and the frame's pose, intrinsics,
//! colour and depth travel bit for bit, so the detections are exactly those of the
//! in-process run — the demo graph has the design's perception process and still agrees
//! with `cgfm eval` (tests/lockstep.rs).
//!
//! The detector's random stream belongs to the episode: one detector per episode, fed
//! every frame in order. Its position is checkpointed after each frame, so a restarted
//! perception stage continues the stream where it stood, and a frame that comes again is
//! detected again from the position it was first detected from.

use std::path::PathBuf;

use cgfm_core::detection::Detection;
use cgfm_sim::Simulator;
use cgfm_sim::perception::{
    DetectorConfig, DetectorInput, InstanceInfo, InstanceTable, SimulatedDetector,
};
use cgfm_sim::render::{LabelImage, RgbdImage};
use cgfm_stages::frames::{CapturedFrame, FrameQueue};
use cgfm_stages::perception_stage::Detector;
use cgfm_stages::{Checkpointed, read_checkpoint, write_checkpoint};
use cgfm_wire::sim::{DetectorSettings, SimTruth, TRUTH, TruthInstance};
use cgfm_wire::{Channel, decode};
use serde::{Deserialize, Serialize};

/// Where a frame's truth comes from: the simulator process (see [`new_source_id`]), the
/// episode, and the frame number the episode started at.
#[derive(Clone, Copy, Debug)]
pub struct TruthSource<'a> {
    pub source_id: u64,
    pub episode_id: &'a str,
    pub episode_first_seq: u64,
}

/// A value that differs between two starts of a simulator process (wall clock and pid).
pub fn new_source_id() -> u64 {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    nanos ^ (u64::from(std::process::id()) << 40)
}

/// The ground truth of the frame `sim` rendered last, published as frame `frame_seq`.
pub fn truth_of(sim: &Simulator, source: TruthSource<'_>, frame_seq: u64) -> SimTruth {
    let detector = sim.detector();
    let table = detector.table();
    let labels = sim.labels();
    SimTruth {
        frame_seq,
        source_id: source.source_id,
        episode_id: source.episode_id.to_owned(),
        episode_first_seq: source.episode_first_seq,
        scene_frame_seq: sim.frame_seq(),
        detector: settings_of(detector.config()),
        categories: table.categories.clone(),
        instances: table
            .instances
            .iter()
            .map(|i| TruthInstance {
                category: i.category.clone(),
                attributes: i.attributes.clone(),
            })
            .collect(),
        width: labels.width,
        height: labels.height,
        label_runs: SimTruth::encode_labels(&labels.labels),
    }
}

fn settings_of(c: &DetectorConfig) -> DetectorSettings {
    DetectorSettings {
        miss_rate: c.miss_rate,
        false_positive_rate: c.false_positive_rate,
        label_confusion_rate: c.label_confusion_rate,
        min_mask_px: u32::try_from(c.min_mask_px).unwrap_or(u32::MAX),
        max_range_m: c.max_range_m,
        crops: c.crops,
        seed: c.seed,
    }
}

fn config_of(s: &DetectorSettings) -> DetectorConfig {
    DetectorConfig {
        miss_rate: s.miss_rate,
        false_positive_rate: s.false_positive_rate,
        label_confusion_rate: s.label_confusion_rate,
        min_mask_px: s.min_mask_px as usize,
        max_range_m: s.max_range_m,
        crops: s.crops,
        seed: s.seed,
    }
}

fn table_of(truth: &SimTruth) -> InstanceTable {
    InstanceTable {
        categories: truth.categories.clone(),
        instances: truth
            .instances
            .iter()
            .map(|i| InstanceInfo {
                category: i.category.clone(),
                attributes: i.attributes.clone(),
            })
            .collect(),
    }
}

/// Names one episode's detector stream.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamKey {
    pub source_id: u64,
    pub episode_id: String,
    pub episode_first_seq: u64,
}

impl StreamKey {
    fn of(truth: &SimTruth) -> Self {
        Self {
            source_id: truth.source_id,
            episode_id: truth.episode_id.clone(),
            episode_first_seq: truth.episode_first_seq,
        }
    }
}

/// Where the stream stood around the last frame detected.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthCheckpoint {
    pub stream: StreamKey,
    pub last_frame_seq: u64,
    /// Stream positions before and after that frame.
    pub position_before: u128,
    pub position_after: u128,
}

impl Checkpointed for TruthCheckpoint {
    const SCHEMA_ID: u16 = 0x8002;
    // Stream keys name the simulator process; a checkpoint of an earlier simulator run
    // (or an earlier graph run in the same folder) is never continued.
    const VERSION: u16 = 1;
}

/// The episode's detector and where it stands.
struct Stream {
    key: StreamKey,
    detector: SimulatedDetector,
    /// The last frame detected and the stream's position before it.
    last: Option<(u64, u128)>,
}

/// The stream frame `seq` of `truth`'s episode is detected with, positioned for it: the
/// current one, or a new one for a new episode (continuing `restored` when it is that
/// episode's).
fn stream_for<'a>(
    current: &'a mut Option<Stream>,
    restored: &mut Option<TruthCheckpoint>,
    truth: &SimTruth,
    seq: u64,
) -> &'a mut Stream {
    let key = StreamKey::of(truth);
    if current.as_ref().is_some_and(|s| s.key != key) {
        *current = None;
    }
    let stream = current.get_or_insert_with(|| {
        let mut detector =
            SimulatedDetector::with_table(table_of(truth), config_of(&truth.detector));
        let mut last = None;
        if let Some(c) = restored.take_if(|c| c.stream == key) {
            // Continue after the frame the checkpoint saw (that frame itself is set
            // back below).
            detector.set_stream_position(c.position_after);
            last = Some((c.last_frame_seq, c.position_before));
        }
        Stream {
            key,
            detector,
            last,
        }
    });
    if let Some((last_seq, before)) = stream.last
        && last_seq == seq
    {
        // The same frame again: detected again from where it was first.
        stream.detector.set_stream_position(before);
    }
    stream
}

/// Frames waiting for their labels, at most.
const TRUTHS_KEPT: usize = 8;

/// The simulator's detector on `sim/truth` labels, as a perception [`Detector`].
pub struct TruthDetector {
    truths: FrameQueue<SimTruth>,
    stream: Option<Stream>,
    /// Read at start: the stream to continue, once its episode's frames come.
    restored: Option<TruthCheckpoint>,
    checkpoint_path: Option<PathBuf>,
    image: RgbdImage,
    labels: LabelImage,
    /// Checkpoint writes that failed, and whether the last one did (the stage goes on; a
    /// restart would then lose the stream's position). Reported as mapping reports its
    /// own, so `ctl status` names a perception stage that cannot checkpoint.
    checkpoint_failures: u64,
    checkpoint_failing: bool,
}

impl TruthDetector {
    /// A detector that checkpoints its stream to `checkpoint_path` (and continues the
    /// one found there). An unreadable checkpoint is logged by name and ignored: the
    /// stream starts from the episode's seed.
    pub fn new(checkpoint_path: Option<PathBuf>) -> Self {
        let restored = checkpoint_path.as_deref().and_then(|path| {
            match read_checkpoint::<TruthCheckpoint>(path) {
                Ok(found) => found,
                Err(error) => {
                    tracing::warn!("{error}; the detector stream starts from its seed");
                    None
                }
            }
        });
        if let Some(c) = &restored {
            tracing::info!(
                episode = c.stream.episode_id,
                frame = c.last_frame_seq,
                "continuing the detector stream of the checkpoint"
            );
        }
        Self {
            truths: FrameQueue::new(TRUTHS_KEPT),
            stream: None,
            restored,
            checkpoint_path,
            image: RgbdImage::new(1, 1),
            labels: LabelImage::new(1, 1),
            checkpoint_failures: 0,
            checkpoint_failing: false,
        }
    }

    fn checkpoint(&mut self, checkpoint: &TruthCheckpoint) {
        let Some(path) = &self.checkpoint_path else {
            return;
        };
        match write_checkpoint(path, checkpoint) {
            Ok(_) => self.checkpoint_failing = false,
            Err(error) => {
                if !self.checkpoint_failing {
                    tracing::warn!("{error}; the detector goes on without a checkpoint");
                }
                self.checkpoint_failures += 1;
                self.checkpoint_failing = true;
            }
        }
    }
}

impl Detector for TruthDetector {
    fn name(&self) -> &'static str {
        "sim-truth"
    }

    fn provider(&self) -> &'static str {
        "cpu"
    }

    fn inputs(&self) -> Vec<Channel> {
        vec![TRUTH]
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        vec![
            (
                "checkpoint_failing",
                f64::from(u8::from(self.checkpoint_failing)),
            ),
            ("checkpoint_failures", self.checkpoint_failures as f64),
        ]
    }

    fn message(&mut self, channel: Channel, bytes: &[u8]) -> Result<(), String> {
        if channel != TRUTH {
            return Ok(());
        }
        let truth = decode::<SimTruth>(bytes).map_err(|e| e.to_string())?;
        self.truths.insert(truth.frame_seq, truth);
        Ok(())
    }

    fn on_arrival(&self) -> bool {
        true
    }

    fn ready(&self, seq: u64) -> bool {
        self.truths.get(seq).is_some()
    }

    fn detect(&mut self, frame: &CapturedFrame) -> Result<Vec<Detection>, String> {
        let seq = frame.seq;
        let truth = self
            .truths
            .take(seq)
            .ok_or_else(|| format!("frame {seq}: no sim/truth for it"))?;
        self.truths.drop_through(seq);
        let k = frame.intrinsics;
        if (truth.width, truth.height) != (k.width, k.height) {
            return Err(format!(
                "frame {seq}: sim/truth labels are {}x{}, the frame is {}x{}",
                truth.width, truth.height, k.width, k.height
            ));
        }
        let labels = truth
            .labels()
            .map_err(|e| format!("frame {seq}: sim/truth: {e}"))?;
        if self.image.width != k.width || self.image.height != k.height {
            self.image = RgbdImage::new(k.width, k.height);
        }
        self.image.rgb.copy_from_slice(&frame.rgb);
        self.image.depth_m.copy_from_slice(&frame.depth_m);
        self.labels = LabelImage {
            width: k.width,
            height: k.height,
            labels,
        };
        let stream = stream_for(&mut self.stream, &mut self.restored, &truth, seq);
        let before = stream.detector.stream_position();
        let detections = stream.detector.detect(&DetectorInput {
            frame_seq: truth.scene_frame_seq,
            t_world_camera: &frame.t_world_camera,
            intrinsics: &frame.intrinsics,
            image: &self.image,
            labels: &self.labels,
        });
        stream.last = Some((seq, before));
        let checkpoint = TruthCheckpoint {
            stream: stream.key.clone(),
            last_frame_seq: seq,
            position_before: before,
            position_after: stream.detector.stream_position(),
        };
        self.checkpoint(&checkpoint);
        Ok(detections)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgfm_sim::body::Action;
    use cgfm_sim::{Observation, SimConfig};
    use cgfm_wire::encode;

    /// Two simulators of the demo's first episode with a noisy detector (misses,
    /// confusions, false positives all drawn): one detecting itself, one publishing truth.
    fn pair() -> (Simulator, Simulator) {
        let demo = crate::demo_episode(3, (1, 1), 50).expect("episode");
        let mut config: SimConfig = demo.run.sim.clone();
        config.detector.false_positive_rate = 0.5;
        config.detector.label_confusion_rate = 0.3;
        let make = |detecting: bool| {
            let mut sim = Simulator::new(demo.scene.clone(), config.clone()).expect("sim");
            sim.start_episode(demo.episode.clone()).expect("episode");
            sim.set_detecting(detecting);
            sim
        };
        (make(true), make(false))
    }

    fn frame(obs: &Observation) -> CapturedFrame {
        CapturedFrame {
            seq: obs.frame_seq,
            stamp_ns: 0,
            t_world_camera: obs.t_world_camera,
            intrinsics: obs.intrinsics,
            rgb: obs.image.rgb.clone(),
            depth_m: obs.image.depth_m.clone(),
        }
    }

    const SOURCE: TruthSource<'static> = TruthSource {
        source_id: 1,
        episode_id: "ep",
        episode_first_seq: 100,
    };

    const ACTIONS: [Action; 4] = [
        Action::TurnLeft,
        Action::MoveForward,
        Action::TurnRight,
        Action::TurnLeft,
    ];

    /// Frame `i` of the truth-publishing simulator, with its truth delivered to
    /// `detector`; the simulator then acts.
    fn feed(sim: &mut Simulator, detector: &mut TruthDetector, i: usize) -> CapturedFrame {
        let obs = sim.observe();
        let truth = truth_of(sim, SOURCE, obs.frame_seq + 100);
        let bytes = encode(&truth).expect("encodes");
        detector.message(TRUTH, &bytes).expect("truth accepted");
        let mut f = frame(&obs);
        f.seq += 100;
        assert!(detector.ready(f.seq));
        sim.act(ACTIONS[i % ACTIONS.len()]).expect("act");
        f
    }

    #[test]
    fn detects_exactly_what_the_simulator_detects_itself() {
        let (mut own, mut published) = pair();
        let mut detector = TruthDetector::new(None);
        let mut seen = 0;
        for i in 0..24 {
            let expected = own.observe().detections;
            own.act(ACTIONS[i % ACTIONS.len()]).expect("act");
            let f = feed(&mut published, &mut detector, i);
            let got = detector.detect(&f).expect("detects");
            assert_eq!(got, expected, "frame {i}");
            seen += got.len();
        }
        assert!(seen > 10, "the frames showed objects ({seen} detections)");
    }

    /// Twelve frames of the truth-publishing simulator with their truth messages, and
    /// the detections the self-detecting one made of the same frames.
    fn recorded() -> Vec<(CapturedFrame, Vec<u8>, Vec<Detection>)> {
        let (mut own, mut published) = pair();
        (0..12)
            .map(|i| {
                let expected = own.observe().detections;
                own.act(ACTIONS[i % ACTIONS.len()]).expect("act");
                let obs = published.observe();
                let truth = truth_of(&published, SOURCE, obs.frame_seq + 100);
                published.act(ACTIONS[i % ACTIONS.len()]).expect("act");
                let mut f = frame(&obs);
                f.seq += 100;
                (f, encode(&truth).expect("encodes"), expected)
            })
            .collect()
    }

    fn detect(
        detector: &mut TruthDetector,
        (f, truth, _): &(CapturedFrame, Vec<u8>, Vec<Detection>),
    ) -> Vec<Detection> {
        detector.message(TRUTH, truth).expect("truth accepted");
        detector.detect(f).expect("detects")
    }

    #[test]
    fn a_restart_continues_the_stream_and_a_repeated_frame_is_detected_the_same() {
        let dir = std::env::temp_dir().join(format!("cgfm-truth-{}", std::process::id()));
        let path = dir.join("perception-checkpoint.bin");
        let _ = std::fs::remove_file(&path);
        let frames = recorded();
        let mut detector = TruthDetector::new(Some(path.clone()));
        for (i, frame) in frames.iter().enumerate().take(6) {
            assert_eq!(detect(&mut detector, frame), frame.2, "frame {i}");
        }
        // Killed after frame 5. The restarted detector first gets frame 5 again (the
        // simulator re-sends the frame nobody acted on), then the later ones; frame 7
        // comes twice.
        drop(detector);
        let mut restarted = TruthDetector::new(Some(path.clone()));
        for i in [5, 6, 7, 7, 8, 9, 10, 11] {
            assert_eq!(
                detect(&mut restarted, &frames[i]),
                frames[i].2,
                "frame {i} after the restart"
            );
        }
        // Without the checkpoint the stream would start from its seed: frame 6 differs.
        let mut fresh = TruthDetector::new(None);
        let differs = (6..12).any(|i| detect(&mut fresh, &frames[i]) != frames[i].2);
        assert!(differs, "the checkpoint is what kept the stream");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_checkpoint_that_cannot_be_written_is_reported_and_detection_goes_on() {
        // The checkpoint's folder would be a file: every write fails.
        let blocker = std::env::temp_dir().join(format!("cgfm-truth-file-{}", std::process::id()));
        std::fs::write(&blocker, b"not a folder").expect("write");
        let frames = recorded();
        let mut detector = TruthDetector::new(Some(blocker.join("perception-checkpoint.bin")));
        for (i, frame) in frames.iter().enumerate().take(3) {
            assert_eq!(detect(&mut detector, frame), frame.2, "frame {i}");
        }
        let gauges = detector.gauges();
        assert!(gauges.contains(&("checkpoint_failing", 1.0)), "{gauges:?}");
        assert!(gauges.contains(&("checkpoint_failures", 3.0)), "{gauges:?}");
        let _ = std::fs::remove_file(&blocker);
    }

    #[test]
    fn a_checkpoint_of_another_simulator_run_is_not_continued() {
        let dir = std::env::temp_dir().join(format!("cgfm-truth-other-{}", std::process::id()));
        let path = dir.join("perception-checkpoint.bin");
        let _ = std::fs::remove_file(&path);
        let frames = recorded();
        let mut earlier = TruthDetector::new(Some(path.clone()));
        for frame in &frames[..6] {
            detect(&mut earlier, frame);
        }
        drop(earlier);
        // The same episode from a new simulator process: its frames carry another source.
        let mut later = TruthDetector::new(Some(path.clone()));
        for (i, (f, truth, expected)) in frames.iter().enumerate() {
            let mut truth: SimTruth = cgfm_wire::decode(truth).expect("decodes");
            truth.source_id += 1;
            let bytes = encode(&truth).expect("encodes");
            let got = detect(&mut later, &(f.clone(), bytes, expected.clone()));
            assert_eq!(
                &got, expected,
                "frame {i}: the stream started from its seed"
            );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn truth_that_does_not_fit_the_frame_is_an_error_not_a_panic() {
        let (_, mut published) = pair();
        let mut detector = TruthDetector::new(None);
        let mut f = feed(&mut published, &mut detector, 0);
        f.seq += 1;
        assert!(!detector.ready(f.seq));
        let error = detector.detect(&f).expect_err("no truth for it");
        assert!(error.contains("no sim/truth"), "{error}");

        let obs = published.observe();
        let mut truth = truth_of(&published, SOURCE, 7);
        truth.label_runs.pop();
        detector
            .message(TRUTH, &encode(&truth).expect("encodes"))
            .expect("decodes");
        let mut f = frame(&obs);
        f.seq = 7;
        let error = detector.detect(&f).expect_err("runs do not cover");
        assert!(error.contains("label runs cover"), "{error}");

        let error = detector
            .message(TRUTH, &[1, 2, 3])
            .expect_err("garbage is refused");
        assert!(!error.is_empty());
    }
}
