//! [`PerceptionStage`]: keeps the newest `sensor/rgbd` frame (latest-only), runs a
//! [`Detector`] on it at the stage's own rate, publishes `perception/detections`, and
//! keeps its status (per-frame latency, dropped frames) in a JSON file and the log.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use cgfm_core::detection::Detection;
use cgfm_perception::lift::DepthView;
use cgfm_perception::{Frame, PerceptionChain, RgbImage};
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::Channel;
use cgfm_wire::perception::{DETECTIONS, DetectionBatch};
use cgfm_wire::sensor::RGBD;
use serde::{Deserialize, Serialize};

use crate::frames::CapturedFrame;
use crate::latency::LatencyWindow;

/// What turns a frame into detections: the ONNX chain ([`OnnxDetector`]) on a robot, or
/// the simulator's detector (`cgfm-sim-stage`) when the frames come from the simulator.
pub trait Detector {
    /// Shown in the stage's status (`onnx`, `simulated`).
    fn name(&self) -> &'static str;
    /// Where it runs (`cpu`, `cuda`).
    fn provider(&self) -> &'static str;
    fn detect(&mut self, frame: &CapturedFrame) -> Result<Vec<Detection>, String>;

    /// Channels it reads besides the frames (the simulator's labels, `sim/truth`).
    fn inputs(&self) -> Vec<Channel> {
        Vec::new()
    }

    /// A message on one of [`Detector::inputs`]; an error is counted as a bad input.
    fn message(&mut self, _channel: Channel, _bytes: &[u8]) -> Result<(), String> {
        Ok(())
    }

    /// Frames are detected as they arrive, once [`Detector::ready`] says so (a detector
    /// the frames' source paces, as the simulator in lock-step), instead of at the
    /// stage's own rate (a camera's newest frame, as fast as the models allow).
    fn on_arrival(&self) -> bool {
        false
    }

    /// Whether everything frame `seq` needs has arrived.
    fn ready(&self, _seq: u64) -> bool {
        true
    }

    /// Its own heartbeat gauges (a detector that checkpoints reports its writes).
    fn gauges(&self) -> Vec<(&'static str, f64)> {
        Vec::new()
    }
}

/// The ONNX chain (CLIP / YOLO / SAM, lifted with the frame's depth) as a [`Detector`].
pub struct OnnxDetector(pub Box<PerceptionChain>);

impl Detector for OnnxDetector {
    fn name(&self) -> &'static str {
        "onnx"
    }

    fn provider(&self) -> &'static str {
        self.0.provider()
    }

    fn detect(&mut self, frame: &CapturedFrame) -> Result<Vec<Detection>, String> {
        let k = &frame.intrinsics;
        let image = RgbImage::new(k.width, k.height, &frame.rgb).map_err(|e| e.to_string())?;
        let view = Frame {
            seq: frame.seq,
            image,
            depth: DepthView {
                depth_m: &frame.depth_m,
                intrinsics: k,
                t_world_camera: &frame.t_world_camera,
            },
        };
        self.0.process(&view).map_err(|e| e.to_string())
    }
}

/// Latencies kept for the median.
const LATENCY_WINDOW: usize = 100;

/// What the stage reports about itself.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PerceptionStatus {
    pub pid: u32,
    pub chain: String,
    pub provider: String,
    /// Frames handed to the stage by the bus.
    pub frames_received: u64,
    pub frames_processed: u64,
    /// Frames the stage never saw (sequence gaps: the bus kept only the newest).
    pub dropped_unseen: u64,
    /// Frames replaced by a newer one before the chain got to them.
    pub dropped_stale: u64,
    /// Frames that failed validation (size, pose, checksum).
    pub frames_corrupt: u64,
    pub chain_errors: u64,
    pub detections_published: u64,
    pub last_seq: Option<u64>,
    /// Chain time of the last frame and the median over the last 100, milliseconds.
    pub latency_ms_last: f64,
    pub latency_ms_p50: f64,
    pub latency_ms_max: f64,
    pub last_error: Option<String>,
}

impl PerceptionStatus {
    pub fn dropped(&self) -> u64 {
        self.dropped_unseen + self.dropped_stale
    }
}

pub struct PerceptionStage {
    chain: Box<dyn Detector>,
    pending: Option<CapturedFrame>,
    /// The last batch published: a frame that comes again gets it again, not a second
    /// detection (the simulator re-sends a frame nobody acted on).
    last_batch: Option<DetectionBatch>,
    status: PerceptionStatus,
    latencies_ms: VecDeque<f64>,
    status_path: Option<PathBuf>,
    last_log: Option<Instant>,
    /// The camera restarted: its next sequence number is not a gap.
    source_restarted: bool,
    /// `perception/detections`, or `perception/raw_detections` for a stage in between.
    output: Channel,
    /// Frame → published batch, end to end (the heartbeat's latency gauges).
    latency: LatencyWindow,
}

impl PerceptionStage {
    pub fn new(chain: Box<dyn Detector>, status_path: Option<PathBuf>) -> Self {
        let status = PerceptionStatus {
            pid: std::process::id(),
            chain: chain.name().to_owned(),
            provider: chain.provider().to_owned(),
            ..PerceptionStatus::default()
        };
        Self {
            chain,
            pending: None,
            last_batch: None,
            status,
            latencies_ms: VecDeque::with_capacity(LATENCY_WINDOW),
            status_path,
            last_log: None,
            source_restarted: false,
            output: DETECTIONS,
            latency: LatencyWindow::default(),
        }
    }

    /// Publishes on `output` instead of `perception/detections` (`perception/
    /// raw_detections`: a stage in between, e.g. a Python filter, forwards them).
    pub fn with_output(mut self, output: Channel) -> Self {
        self.output = output;
        self
    }

    fn publish(&mut self, batch: &DetectionBatch, out: &mut dyn Outbox) -> Result<(), StageError> {
        if self.output == DETECTIONS {
            out.message(batch)?;
        } else {
            let bytes = cgfm_wire::encode(batch).map_err(|e| StageError::Failed {
                stage: "perception".into(),
                reason: format!("encoding for {}: {e}", self.output.name),
            })?;
            out.bytes(self.output, &bytes)?;
        }
        self.latency.record(batch.stamp_ns);
        Ok(())
    }

    pub fn status(&self) -> &PerceptionStatus {
        &self.status
    }

    /// Takes a new frame: the newest wins; a still pending older one counts as dropped.
    pub fn accept(&mut self, frame: CapturedFrame) {
        self.status.frames_received += 1;
        let previous = self
            .pending
            .as_ref()
            .map(|f| f.seq)
            .or(self.status.last_seq);
        if let Some(last) = previous
            && frame.seq > last + 1
            && !std::mem::take(&mut self.source_restarted)
        {
            self.status.dropped_unseen += frame.seq - last - 1;
        }
        if self.pending.replace(frame).is_some() {
            self.status.dropped_stale += 1;
        }
    }

    /// Runs the chain on the pending frame, if any; returns its detection batch.
    pub fn process_pending(&mut self) -> Option<DetectionBatch> {
        let frame = self.pending.take()?;
        if let Some(last) = &self.last_batch
            && last.frame_seq == frame.seq
        {
            return Some(last.clone());
        }
        let started = Instant::now();
        let result = self.chain.detect(&frame);
        let latency_ms = started.elapsed().as_secs_f64() * 1e3;
        self.status.last_seq = Some(frame.seq);
        match result {
            Ok(detections) => {
                self.status.frames_processed += 1;
                self.record_latency(latency_ms);
                self.status.detections_published += detections.len() as u64;
                let batch = DetectionBatch {
                    frame_seq: frame.seq,
                    stamp_ns: frame.stamp_ns,
                    detections,
                };
                self.last_batch = Some(batch.clone());
                Some(batch)
            }
            Err(error) => {
                self.status.chain_errors += 1;
                tracing::warn!(seq = frame.seq, "perception chain failed: {error}");
                self.status.last_error = Some(error);
                None
            }
        }
    }

    /// On-arrival detectors: detects the pending frame once the detector has all it
    /// needs for it.
    fn detect_when_ready(&mut self, out: &mut dyn Outbox) -> Result<(), StageError> {
        let ready = self
            .pending
            .as_ref()
            .is_some_and(|f| self.chain.ready(f.seq));
        if ready && let Some(batch) = self.process_pending() {
            self.publish(&batch, out)?;
        }
        Ok(())
    }

    fn record_latency(&mut self, latency_ms: f64) {
        if self.latencies_ms.len() == LATENCY_WINDOW {
            self.latencies_ms.pop_front();
        }
        self.latencies_ms.push_back(latency_ms);
        let mut sorted: Vec<f64> = self.latencies_ms.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        self.status.latency_ms_last = latency_ms;
        self.status.latency_ms_p50 =
            cgfm_core::quantile::nearest_rank(&sorted, 0.5).unwrap_or(latency_ms);
        self.status.latency_ms_max = self.status.latency_ms_max.max(latency_ms);
    }

    fn write_status(&self) -> Result<(), StageError> {
        let Some(path) = &self.status_path else {
            return Ok(());
        };
        let io = |what: &str, source| StageError::Io {
            what: format!("{what} {}", path.display()),
            source,
        };
        let json = serde_json::to_vec_pretty(&self.status).map_err(|e| StageError::Failed {
            stage: "perception".into(),
            reason: e.to_string(),
        })?;
        // Write then rename: a reader never sees half a status.
        let partial = path.with_extension("partial");
        std::fs::write(&partial, json).map_err(|e| io("writing", e))?;
        std::fs::rename(&partial, path).map_err(|e| io("renaming onto", e))
    }

    fn log_now_and_then(&mut self) {
        let due = self
            .last_log
            .is_none_or(|t| t.elapsed() >= Duration::from_secs(5));
        if due && self.status.frames_processed > 0 {
            let s = self.status();
            tracing::info!(
                processed = s.frames_processed,
                dropped = s.dropped(),
                latency_ms_p50 = format!("{:.1}", s.latency_ms_p50),
                latency_ms_max = format!("{:.1}", s.latency_ms_max),
                detections = s.detections_published,
                "perception status"
            );
            self.last_log = Some(Instant::now());
        }
    }
}

impl Stage for PerceptionStage {
    fn inputs(&self) -> Vec<Channel> {
        let mut inputs = vec![RGBD];
        inputs.extend(self.chain.inputs());
        inputs
    }

    fn outputs(&self) -> Vec<Channel> {
        vec![self.output]
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        let mut gauges = self.latency.gauges();
        gauges.extend(self.chain.gauges());
        gauges
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        match input {
            Input::Frame(frame) => match CapturedFrame::copy_from(frame) {
                Ok(captured) => self.accept(captured),
                Err(error) => {
                    self.status.frames_corrupt += 1;
                    tracing::warn!(seq = frame.header.seq, "corrupt frame: {error}");
                }
            },
            Input::Message { channel, bytes } => {
                if let Err(reason) = self.chain.message(channel, bytes) {
                    return Err(StageError::BadInput {
                        channel: channel.name.to_owned(),
                        reason,
                    });
                }
            }
            _ => {}
        }
        if self.chain.on_arrival() {
            self.detect_when_ready(out)?;
        }
        Ok(())
    }

    fn tick(&mut self, _now: Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        if self.chain.on_arrival() {
            self.detect_when_ready(out)?;
        } else if let Some(batch) = self.process_pending() {
            self.publish(&batch, out)?;
        }
        self.log_now_and_then();
        self.write_status()
    }

    fn peer_restarted(&mut self, _peer: &str, _out: &mut dyn Outbox) -> Result<(), StageError> {
        // A restarted camera counts from 0 again: no gap to count, and its frame numbers
        // name other frames.
        self.source_restarted = true;
        self.last_batch = None;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgfm_core::camera::{PinholeIntrinsics, t_world_camera};

    /// Sees nothing, in no time.
    struct Blind;

    impl Detector for Blind {
        fn name(&self) -> &'static str {
            "blind"
        }
        fn provider(&self) -> &'static str {
            "cpu"
        }
        fn detect(&mut self, _frame: &CapturedFrame) -> Result<Vec<Detection>, String> {
            Ok(Vec::new())
        }
    }

    fn frame(seq: u64) -> CapturedFrame {
        let k = PinholeIntrinsics::from_hfov(8, 6, 1.2);
        CapturedFrame {
            seq,
            stamp_ns: seq * 1000,
            t_world_camera: t_world_camera(0.0, 0.0, 0.0, 1.0),
            intrinsics: k,
            rgb: vec![0; 3 * 48],
            depth_m: vec![1.0; 48],
        }
    }

    #[test]
    fn newest_frame_wins_and_drops_are_counted() {
        let mut stage = PerceptionStage::new(Box::new(Blind), None);
        assert_eq!(stage.status().chain, "blind");
        stage.accept(frame(0));
        let batch = stage.process_pending().expect("a batch");
        assert_eq!((batch.frame_seq, batch.stamp_ns), (0, 0));
        assert!(batch.detections.is_empty());
        // 1 and 2 arrive before the next tick; 3 and 4 never reach the stage.
        stage.accept(frame(1));
        stage.accept(frame(2));
        stage.accept(frame(5));
        let batch = stage.process_pending().expect("a batch");
        assert_eq!(batch.frame_seq, 5);
        assert!(stage.process_pending().is_none(), "nothing pending");
        let s = stage.status();
        assert_eq!((s.frames_received, s.frames_processed), (4, 2));
        assert_eq!((s.dropped_stale, s.dropped_unseen), (2, 2));
        assert_eq!(s.dropped(), 4);
        assert!(s.latency_ms_p50 >= 0.0 && s.latency_ms_max >= s.latency_ms_last);
    }
}
