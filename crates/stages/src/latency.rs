//! [`LatencyWindow`]: end-to-end latency of a stage's outputs, from the frame's stamp
//! (CLOCK_MONOTONIC, the same clock in every process) to the moment the output left,
//! over the last few thousand outputs; reported as heartbeat gauges.

use std::collections::VecDeque;

/// Outputs kept for the percentiles.
const WINDOW: usize = 4096;

/// Recent latencies of one stage's outputs, milliseconds.
#[derive(Clone, Debug, Default)]
pub struct LatencyWindow {
    samples_ms: VecDeque<f64>,
    total: u64,
}

impl LatencyWindow {
    /// Records an output of the frame stamped `stamp_ns`, leaving now. A zero stamp (no
    /// time) or one in the future is ignored.
    pub fn record(&mut self, stamp_ns: u64) {
        let now = cgfm_stage::monotonic_now_ns();
        if stamp_ns == 0 || now < stamp_ns {
            return;
        }
        if self.samples_ms.len() == WINDOW {
            self.samples_ms.pop_front();
        }
        self.samples_ms.push_back((now - stamp_ns) as f64 / 1e6);
        self.total += 1;
    }

    /// The `q` quantile (0..=1) of the window, nearest rank.
    pub fn quantile_ms(&self, q: f64) -> Option<f64> {
        if self.samples_ms.is_empty() {
            return None;
        }
        let mut sorted: Vec<f64> = self.samples_ms.iter().copied().collect();
        sorted.sort_by(f64::total_cmp);
        cgfm_core::quantile::nearest_rank(&sorted, q)
    }

    /// `e2e_p50_ms`, `e2e_p90_ms`, `e2e_p99_ms`, `e2e_max_ms`, `e2e_samples`.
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
}
