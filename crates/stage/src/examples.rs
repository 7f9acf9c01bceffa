//! The two stages of the example graph (`config/example.toml`) and of the process tests:
//! a synthetic RGB-D frame source and a consumer that checks every frame it gets.
//! They double as the smallest complete examples of the [`Stage`] shape.

use std::path::PathBuf;
use std::time::Duration;

use cgfm_wire::Channel;
use cgfm_wire::sensor::{MAX_HEIGHT, MAX_WIDTH, RGBD, RgbdFrame};
use serde::{Deserialize, Serialize};

use crate::{Input, Outbox, Stage, StageError};

/// Writes a deterministic test pattern for frame `seq` and seals its checksum.
pub fn fill_test_pattern(frame: &mut RgbdFrame, seq: u64, width: u32, height: u32) {
    frame.header.seq = seq;
    frame.header.width = width;
    frame.header.height = height;
    frame.header.t_world_camera_xyz_m = [0.0, 0.0, 1.25];
    frame.header.t_world_camera_quat_xyzw = [0.0, 0.0, 0.0, 1.0];
    let focal_px = f64::from(width) / 2.0;
    frame.header.intrinsics = cgfm_wire::sensor::Intrinsics {
        fx: focal_px,
        fy: focal_px,
        cx: f64::from(width) / 2.0,
        cy: f64::from(height) / 2.0,
    };
    let shift = seq.wrapping_mul(7) as usize;
    for (i, byte) in frame.rgb_used_mut().iter_mut().enumerate() {
        *byte = (i.wrapping_mul(31).wrapping_add(shift) & 0xff) as u8;
    }
    for (i, depth_m) in frame.depth_used_m_mut().iter_mut().enumerate() {
        *depth_m = 0.5 + ((i + shift) % 400) as f32 * 0.01;
    }
    frame.seal();
}

/// Publishes one synthetic frame per tick.
pub struct FrameSource {
    width: u32,
    height: u32,
    next_seq: u64,
}

impl FrameSource {
    pub fn new(width: u32, height: u32) -> Result<Self, StageError> {
        if width == 0 || height == 0 || width > MAX_WIDTH || height > MAX_HEIGHT {
            return Err(StageError::Option {
                key: "frame size",
                reason: format!("{width}x{height} outside 1..={MAX_WIDTH} x 1..={MAX_HEIGHT}"),
            });
        }
        Ok(Self {
            width,
            height,
            next_seq: 0,
        })
    }
}

impl Stage for FrameSource {
    fn outputs(&self) -> Vec<Channel> {
        vec![RGBD]
    }

    fn tick(&mut self, _now: Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        let (seq, width, height) = (self.next_seq, self.width, self.height);
        out.frame(&mut |frame| {
            fill_test_pattern(frame, seq, width, height);
            // A real capture time, so readers' heartbeats show the frame's age.
            frame.header.stamp_ns = cgfm_bus::monotonic_now_ns();
        })?;
        self.next_seq += 1;
        Ok(())
    }
}

/// What a [`FrameSink`] has seen; written as JSON to its report file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SinkReport {
    pub pid: u32,
    /// Frames handed to the sink.
    pub received: u64,
    /// Frames whose size, pose and pixel checksum were valid.
    pub intact: u64,
    /// Frames that failed validation.
    pub corrupt: u64,
    /// Sequence numbers skipped (latest-only drops or a restarted source).
    pub skipped: u64,
    pub last_seq: Option<u64>,
    /// `PeerRestarted` events received, by stage name.
    pub peer_restarts: Vec<String>,
}

/// Deliberate misbehaviour for the supervision tests.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FaultInjection {
    /// Stop responding (no ticks, no heartbeats) this long after start.
    pub hang_after: Option<Duration>,
    /// Exit with a failure this long after start.
    pub fail_after: Option<Duration>,
}

/// Validates every frame and keeps counts.
pub struct FrameSink {
    report: SinkReport,
    report_path: Option<PathBuf>,
    faults: FaultInjection,
}

impl FrameSink {
    pub fn new(report_path: Option<PathBuf>, faults: FaultInjection) -> Self {
        Self {
            report: SinkReport {
                pid: std::process::id(),
                ..SinkReport::default()
            },
            report_path,
            faults,
        }
    }

    pub fn report(&self) -> &SinkReport {
        &self.report
    }

    fn write_report(&self) -> Result<(), StageError> {
        let Some(path) = &self.report_path else {
            return Ok(());
        };
        let io = |what: &str, source| StageError::Io {
            what: format!("{what} {}", path.display()),
            source,
        };
        // Write then rename, so a reader never sees half a report.
        let partial = path.with_extension("partial");
        let json = serde_json::to_vec(&self.report).map_err(|e| StageError::Failed {
            stage: "frame sink".into(),
            reason: e.to_string(),
        })?;
        std::fs::write(&partial, json).map_err(|e| io("writing", e))?;
        std::fs::rename(&partial, path).map_err(|e| io("renaming onto", e))
    }
}

impl Stage for FrameSink {
    fn inputs(&self) -> Vec<Channel> {
        vec![RGBD]
    }

    fn handle(&mut self, input: Input<'_>, _out: &mut dyn Outbox) -> Result<(), StageError> {
        let Input::Frame(frame) = input else {
            return Ok(());
        };
        self.report.received += 1;
        match frame.validate() {
            Ok(()) => self.report.intact += 1,
            Err(error) => {
                self.report.corrupt += 1;
                tracing::warn!(seq = frame.header.seq, "corrupt frame: {error}");
            }
        }
        let seq = frame.header.seq;
        if let Some(last) = self.report.last_seq
            && seq > last + 1
        {
            self.report.skipped += seq - last - 1;
        }
        self.report.last_seq = Some(seq);
        Ok(())
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("frames_intact", self.report.intact as f64),
            ("frames_corrupt", self.report.corrupt as f64),
        ]
    }

    fn tick(&mut self, now: Duration, _out: &mut dyn Outbox) -> Result<(), StageError> {
        if self.faults.hang_after.is_some_and(|after| now >= after) {
            tracing::warn!("fault injection: hanging (no more ticks or heartbeats)");
            loop {
                std::thread::sleep(Duration::from_secs(3600));
            }
        }
        if self.faults.fail_after.is_some_and(|after| now >= after) {
            return Err(StageError::Failed {
                stage: "frame sink".into(),
                reason: "fault injection: failing on purpose".into(),
            });
        }
        self.write_report()
    }

    fn peer_restarted(&mut self, peer: &str, _out: &mut dyn Outbox) -> Result<(), StageError> {
        // A restarted source counts from 0 again.
        self.report.last_seq = None;
        self.report.peer_restarts.push(peer.to_owned());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cgfm_wire::map::OccupancyGrid;

    /// An outbox that only records what was published (no bus).
    #[derive(Default)]
    struct Recorder {
        frames: usize,
    }

    impl Outbox for Recorder {
        fn frame(&mut self, _write: &mut dyn FnMut(&mut RgbdFrame)) -> Result<(), StageError> {
            self.frames += 1;
            Ok(())
        }
        fn grid(&mut self, _write: &mut dyn FnMut(&mut OccupancyGrid)) -> Result<(), StageError> {
            Ok(())
        }
        fn bytes(&mut self, _channel: Channel, _bytes: &[u8]) -> Result<(), StageError> {
            Ok(())
        }
    }

    #[test]
    fn source_publishes_once_per_tick_and_refuses_bad_sizes() {
        let mut source = FrameSource::new(32, 24).expect("valid size");
        let mut out = Recorder::default();
        for _ in 0..3 {
            source.tick(Duration::ZERO, &mut out).expect("tick");
        }
        assert_eq!(out.frames, 3);
        assert!(FrameSource::new(641, 10).is_err());
        assert!(FrameSource::new(0, 10).is_err());
    }

    #[test]
    fn sink_fails_on_purpose_only_after_the_configured_time() {
        let faults = FaultInjection {
            fail_after: Some(Duration::from_millis(500)),
            ..FaultInjection::default()
        };
        let mut sink = FrameSink::new(None, faults);
        let mut out = Recorder::default();
        assert!(sink.tick(Duration::from_millis(100), &mut out).is_ok());
        assert!(sink.tick(Duration::from_millis(600), &mut out).is_err());
    }

    #[test]
    fn a_restarted_peer_resets_the_sequence() {
        let mut sink = FrameSink::new(None, FaultInjection::default());
        let mut out = Recorder::default();
        sink.report.last_seq = Some(40);
        sink.peer_restarted("source", &mut out)
            .expect("peer restart");
        assert_eq!(sink.report().last_seq, None);
        assert_eq!(sink.report().peer_restarts, vec!["source".to_owned()]);
    }
}
