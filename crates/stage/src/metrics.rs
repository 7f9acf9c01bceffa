//! What the runtime counts about a stage and how it turns the counts into a heartbeat:
//! totals, rates over a sliding window, the last handle's latency, per-channel activity.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use cgfm_wire::Channel;
use cgfm_wire::status::{ChannelActivity, Direction, Heartbeat, StageCounters};

/// Rates are messages per second over about this long.
pub const RATE_WINDOW: Duration = Duration::from_secs(2);
/// Frame stamps older than this are not CLOCK_MONOTONIC capture times (simulators in
/// lock-step stamp sequence numbers); their age is not reported.
const MAX_FRAME_AGE: Duration = Duration::from_secs(60);

/// A counter's rate over the last [`RATE_WINDOW`], from the totals seen at each heartbeat.
#[derive(Debug, Default)]
pub struct RateWindow {
    /// (time, total) samples; the oldest is at or just before the window's start.
    samples: VecDeque<(Instant, u64)>,
}

impl RateWindow {
    /// Records `total` at `now` and returns the rate since the window's start (0 until two
    /// samples exist).
    pub fn rate_hz(&mut self, now: Instant, total: u64) -> f64 {
        self.samples.push_back((now, total));
        let start = now.checked_sub(RATE_WINDOW);
        while let (Some(start), Some(&(second, _))) = (start, self.samples.get(1))
            && second <= start
        {
            self.samples.pop_front();
        }
        let Some(&(then, total_then)) = self.samples.front() else {
            return 0.0;
        };
        let elapsed_s = now.duration_since(then).as_secs_f64();
        if elapsed_s < 1e-3 {
            return 0.0;
        }
        total.saturating_sub(total_then) as f64 / elapsed_s
    }
}

/// Counters the runtime keeps for one stage process.
#[derive(Debug, Default)]
pub struct Counters {
    /// The totals every heartbeat reports (rejected inputs: `StageError::BadInput`).
    pub totals: StageCounters,
    pub last_latency: Option<Duration>,
    pub last_frame_age: Option<Duration>,
    /// Per input channel, in `Stage::inputs` order.
    pub inputs: Vec<(Channel, u64)>,
    /// Per output channel, in `Stage::outputs` order.
    pub outputs: Vec<(Channel, u64)>,
}

impl Counters {
    pub fn new(inputs: &[Channel], outputs: &[Channel]) -> Self {
        Counters {
            inputs: inputs.iter().map(|c| (*c, 0)).collect(),
            outputs: outputs.iter().map(|c| (*c, 0)).collect(),
            ..Counters::default()
        }
    }

    /// `count` messages were handed to the stage from input `index`.
    pub fn received(&mut self, index: usize, count: u64) {
        self.totals.messages_in += count;
        if let Some((_, n)) = self.inputs.get_mut(index) {
            *n += count;
        }
    }

    /// One message was published on `channel`.
    pub fn published(&mut self, channel: Channel) {
        self.totals.messages_out += 1;
        if let Some((_, n)) = self.outputs.iter_mut().find(|(c, _)| *c == channel) {
            *n += 1;
        }
    }

    /// Records the age of a frame stamped `stamp_ns` (CLOCK_MONOTONIC) handled at `now_ns`;
    /// stamps that are not recent monotonic times leave the age unknown.
    pub fn frame_stamped(&mut self, stamp_ns: u64, now_ns: u64) {
        self.last_frame_age = now_ns
            .checked_sub(stamp_ns)
            .filter(|_| stamp_ns > 0)
            .map(Duration::from_nanos)
            .filter(|age| *age < MAX_FRAME_AGE);
    }
}

/// Builds the heartbeats of one process: identity, sequence and the rate windows.
pub struct HeartbeatBuilder {
    stage: String,
    pid: u32,
    started: Instant,
    seq: u64,
    handled: RateWindow,
    /// Inputs then outputs, as in [`Counters`].
    channels: Vec<RateWindow>,
}

impl HeartbeatBuilder {
    pub fn new(stage: &str, started: Instant) -> Self {
        HeartbeatBuilder {
            stage: stage.to_owned(),
            pid: std::process::id(),
            started,
            seq: 0,
            handled: RateWindow::default(),
            channels: Vec::new(),
        }
    }

    /// The next heartbeat from `counters` at `now`, with the stage's `gauges`.
    pub fn beat(
        &mut self,
        counters: &Counters,
        gauges: Vec<(&'static str, f64)>,
        now: Instant,
    ) -> Heartbeat {
        self.seq += 1;
        let directed = counters
            .inputs
            .iter()
            .map(|c| (Direction::In, c))
            .chain(counters.outputs.iter().map(|c| (Direction::Out, c)));
        self.channels.resize_with(
            counters.inputs.len() + counters.outputs.len(),
            Default::default,
        );
        let channels = directed
            .zip(self.channels.iter_mut())
            .map(
                |((direction, (channel, messages)), window)| ChannelActivity {
                    channel: channel.name.to_owned(),
                    direction,
                    lossless: channel.delivery != cgfm_wire::Delivery::LatestOnly,
                    messages: *messages,
                    rate_hz: window.rate_hz(now, *messages),
                },
            )
            .collect();
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        Heartbeat {
            stage: self.stage.clone(),
            pid: self.pid,
            seq: self.seq,
            uptime_ms: now.duration_since(self.started).as_millis() as u64,
            counters: counters.totals,
            rate_hz: self.handled.rate_hz(now, counters.totals.messages_in),
            last_latency_ms: counters.last_latency.map(ms),
            last_frame_age_ms: counters.last_frame_age.map(ms),
            channels,
            gauges: gauges
                .into_iter()
                .map(|(name, value)| (name.to_owned(), value))
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_window_forgets_what_is_older_than_the_window() {
        let t0 = Instant::now();
        let mut window = RateWindow::default();
        assert_eq!(window.rate_hz(t0, 0), 0.0);
        // 10 Hz for 3 s, sampled every 100 ms.
        for step in 1..=30u64 {
            let rate = window.rate_hz(t0 + Duration::from_millis(100 * step), step);
            assert!((rate - 10.0).abs() < 1e-9, "step {step}: {rate}");
        }
        // Then silence: after a full window the rate is 0, not the lifetime average.
        let mut rate = f64::NAN;
        for step in 31..=55u64 {
            rate = window.rate_hz(t0 + Duration::from_millis(100 * step), 30);
        }
        assert_eq!(rate, 0.0);
    }

    #[test]
    fn frame_age_only_for_recent_monotonic_stamps() {
        let mut counters = Counters::default();
        let now_ns = 5_000_000_000_000;
        counters.frame_stamped(now_ns - 3_000_000, now_ns);
        assert_eq!(counters.last_frame_age, Some(Duration::from_millis(3)));
        counters.frame_stamped(17, now_ns); // a sequence number, not a time
        assert_eq!(counters.last_frame_age, None);
        counters.frame_stamped(now_ns + 1, now_ns); // from the future: unknown
        assert_eq!(counters.last_frame_age, None);
    }

    #[test]
    fn heartbeat_reports_channels_in_then_out_with_rates_and_gauges() {
        let a = Channel {
            name: "a",
            delivery: cgfm_wire::Delivery::LatestOnly,
        };
        let b = Channel { name: "b", ..a };
        let t0 = Instant::now();
        let mut counters = Counters::new(&[a], &[b]);
        let mut builder = HeartbeatBuilder::new("s", t0);
        builder.beat(&counters, vec![], t0);
        counters.received(0, 20);
        for _ in 0..5 {
            counters.published(b);
        }
        let beat = builder.beat(&counters, vec![("graph_nodes", 7.0)], t0 + RATE_WINDOW);
        assert_eq!(
            (
                beat.counters.messages_in,
                beat.counters.messages_out,
                beat.seq
            ),
            (20, 5, 2)
        );
        assert!((beat.rate_hz - 10.0).abs() < 1e-9);
        let summary: Vec<_> = beat
            .channels
            .iter()
            .map(|c| (c.channel.as_str(), c.direction, c.messages, c.rate_hz))
            .collect();
        assert_eq!(
            summary,
            vec![
                ("a", Direction::In, 20, 10.0),
                ("b", Direction::Out, 5, 2.5)
            ]
        );
        assert_eq!(beat.gauge("graph_nodes"), Some(7.0));
    }
}
