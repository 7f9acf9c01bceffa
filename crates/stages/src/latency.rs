//! [`LatencyWindow`]: end-to-end latency of a stage's outputs, from the frame's stamp
//! (CLOCK_MONOTONIC, the same clock in every process) to the moment the output left,
//! over the last few thousand outputs; reported as heartbeat gauges. The outputs of the
//! first [`WARMUP_NS`] after the first one (the first field build, caches filling) are
//! also kept apart, so that a benchmark can report the steady state without them.

use std::collections::VecDeque;

/// Outputs kept for the percentiles.
const WINDOW: usize = 4096;

/// The warm-up: outputs this soon after the stage's first output.
pub const WARMUP_NS: u64 = 3_000_000_000;

/// Recent latencies of one stage's outputs, milliseconds.
#[derive(Clone, Debug, Default)]
pub struct LatencyWindow {
    samples_ms: VecDeque<f64>,
    total: u64,
    /// When the first output left.
    first_ns: Option<u64>,
    /// The warm-up's largest latency and its output count.
    warmup_max_ms: f64,
    warmup_samples: u64,
    /// The outputs after the warm-up (the last [`WINDOW`]).
    steady_ms: VecDeque<f64>,
}

fn push_bounded(window: &mut VecDeque<f64>, ms: f64) {
    if window.len() == WINDOW {
        window.pop_front();
    }
    window.push_back(ms);
}

/// Nearest-rank `q` quantile of `window`.
fn quantile(window: &VecDeque<f64>, q: f64) -> Option<f64> {
    if window.is_empty() {
        return None;
    }
    let mut sorted: Vec<f64> = window.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    cgfm_core::quantile::nearest_rank(&sorted, q)
}

impl LatencyWindow {
    /// Records an output of the frame stamped `stamp_ns`, leaving now. A zero stamp (no
    /// time) or one in the future is ignored.
    pub fn record(&mut self, stamp_ns: u64) {
        self.record_at(stamp_ns, cgfm_stage::monotonic_now_ns());
    }

    /// [`Self::record`] of an output that left at `now_ns`.
    fn record_at(&mut self, stamp_ns: u64, now_ns: u64) {
        if stamp_ns == 0 || now_ns < stamp_ns {
            return;
        }
        let ms = (now_ns - stamp_ns) as f64 / 1e6;
        push_bounded(&mut self.samples_ms, ms);
        self.total += 1;
        let first = *self.first_ns.get_or_insert(now_ns);
        if now_ns - first < WARMUP_NS {
            self.warmup_max_ms = self.warmup_max_ms.max(ms);
            self.warmup_samples += 1;
        } else {
            push_bounded(&mut self.steady_ms, ms);
        }
    }

    /// The `q` quantile (0..=1) of the window, nearest rank.
    pub fn quantile_ms(&self, q: f64) -> Option<f64> {
        quantile(&self.samples_ms, q)
    }

    /// `e2e_p50_ms`, `e2e_p90_ms`, `e2e_p99_ms`, `e2e_max_ms`, `e2e_samples` (every recent
    /// output); `warmup_max_ms`, `warmup_samples`; `steady_p50_ms`, `steady_p99_ms`,
    /// `steady_max_ms` (after the warm-up).
    pub fn gauges(&self) -> Vec<(&'static str, f64)> {
        let mut out = Vec::new();
        for (name, q) in [
            ("e2e_p50_ms", 0.5),
            ("e2e_p90_ms", 0.9),
            ("e2e_p99_ms", 0.99),
            ("e2e_max_ms", 1.0),
        ] {
            if let Some(v) = self.quantile_ms(q) {
                out.push((name, v));
            }
        }
        out.push(("e2e_samples", self.total as f64));
        if self.warmup_samples > 0 {
            out.push(("warmup_max_ms", self.warmup_max_ms));
            out.push(("warmup_samples", self.warmup_samples as f64));
        }
        for (name, q) in [
            ("steady_p50_ms", 0.5),
            ("steady_p99_ms", 0.99),
            ("steady_max_ms", 1.0),
        ] {
            if let Some(v) = quantile(&self.steady_ms, q) {
                out.push((name, v));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_by_nearest_rank_and_bad_stamps_ignored() {
        let mut w = LatencyWindow::default();
        assert_eq!(w.quantile_ms(0.5), None);
        w.record(0);
        w.record(u64::MAX);
        assert_eq!(w.total, 0);
        for v in 1..=100 {
            w.samples_ms.push_back(f64::from(v));
        }
        assert_eq!(w.quantile_ms(0.5), Some(50.0));
        assert_eq!(w.quantile_ms(0.99), Some(99.0));
        assert_eq!(w.quantile_ms(1.0), Some(100.0));
        let now = cgfm_stage::monotonic_now_ns();
        w.record(now.saturating_sub(2_000_000));
        assert!(w.samples_ms.back().is_some_and(|ms| *ms >= 2.0));
    }

    #[test]
    fn the_warm_up_is_kept_apart_from_the_steady_state() {
        let mut w = LatencyWindow::default();
        let t0 = 10_000_000_000;
        let ms = 1_000_000;
        // A slow first output (a field build), then fast ones; 3 s later the steady state.
        w.record_at(t0 - 500 * ms, t0);
        w.record_at(t0 + 100 * ms - 5 * ms, t0 + 100 * ms);
        for i in 0..10 {
            let now = t0 + WARMUP_NS + i * 100 * ms;
            w.record_at(now - (7 + i) * ms, now);
        }
        let gauge = |name: &str| {
            w.gauges()
                .into_iter()
                .find(|(n, _)| *n == name)
                .map(|(_, v)| v)
        };
        assert_eq!(gauge("warmup_max_ms"), Some(500.0));
        assert_eq!(gauge("warmup_samples"), Some(2.0));
        assert_eq!(gauge("steady_max_ms"), Some(16.0));
        assert_eq!(gauge("steady_p50_ms"), Some(11.0));
        assert_eq!(gauge("e2e_max_ms"), Some(500.0), "e2e_* keep every output");
        assert_eq!(gauge("e2e_samples"), Some(12.0));
    }
}
