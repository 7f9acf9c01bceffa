//! Statistics over several evaluation seeds: mean ± standard deviation of a rate across
//! seeds, and paired differences between two policies with a bootstrap interval.
//!
//! Policies run on the same episodes, so their subtasks pair up by (seed, episode,
//! subtask). A paired difference removes the variation that comes from how hard the
//! episodes happened to be, which dominates the spread of SR between seeds; the bootstrap
//! resamples those pairs, so the interval needs no assumption about their distribution.
//! Pure functions of their inputs: the resampling RNG has a fixed seed, so the same data
//! always gives the same interval.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Bootstrap resamples behind every interval.
pub const BOOTSTRAP_RESAMPLES: usize = 2000;
/// Seed of the resampling RNG (any fixed value: it only makes the output reproducible).
pub const BOOTSTRAP_SEED: u64 = 0x5EED_B007_57A9_0001;
/// Two-sided coverage of the interval.
pub const CONFIDENCE: f64 = 0.95;

/// Mean and sample standard deviation (n − 1 in the denominator, 0 for a single value)
/// of `n` values.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeanSd {
    pub mean: f64,
    pub sd: f64,
    pub n: usize,
}

impl MeanSd {
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        if n == 0 {
            return Self::default();
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let sd = if n > 1 {
            let ss: f64 = values.iter().map(|v| (v - mean) * (v - mean)).sum();
            (ss / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        Self { mean, sd, n }
    }
}

/// A paired difference: the mean of per-pair differences with its percentile bootstrap
/// interval [lo, hi] over `n` pairs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PairedDiff {
    pub diff: f64,
    pub lo: f64,
    pub hi: f64,
    pub n: usize,
}

impl PairedDiff {
    /// The mean of `diffs` and its [`CONFIDENCE`] percentile bootstrap interval from
    /// [`BOOTSTRAP_RESAMPLES`] resamples (pairs drawn with replacement).
    pub fn of(diffs: &[f64]) -> Self {
        Self::with(diffs, BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED)
    }

    /// [`PairedDiff::of`] with a given number of resamples and RNG seed.
    pub fn with(diffs: &[f64], resamples: usize, seed: u64) -> Self {
        let n = diffs.len();
        if n == 0 {
            return Self::default();
        }
        let diff = diffs.iter().sum::<f64>() / n as f64;
        if resamples == 0 {
            return Self {
                diff,
                lo: diff,
                hi: diff,
                n,
            };
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut means: Vec<f64> = (0..resamples)
            .map(|_| (0..n).map(|_| diffs[rng.random_range(0..n)]).sum::<f64>() / n as f64)
            .collect();
        means.sort_by(f64::total_cmp);
        let tail = (1.0 - CONFIDENCE) / 2.0;
        Self {
            diff,
            lo: quantile(&means, tail),
            hi: quantile(&means, 1.0 - tail),
            n,
        }
    }
}

/// The `q` quantile of sorted values, interpolating linearly between order statistics;
/// NaN for no values.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    cgfm_core::quantile::linear(sorted, q).unwrap_or(f64::NAN)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sd_over_seeds_matches_a_hand_computation() {
        // Mean 50; squared deviations 100, 0, 100 → variance 200 / 2 = 100 → sd 10.
        let s = MeanSd::of(&[40.0, 50.0, 60.0]);
        assert_eq!(s.n, 3);
        assert!((s.mean - 50.0).abs() < 1e-12);
        assert!((s.sd - 10.0).abs() < 1e-12, "{}", s.sd);
        // Mean 2.5; deviations ±1.5, ±0.5 → (2.25·2 + 0.25·2) / 3 = 5/3.
        let s = MeanSd::of(&[1.0, 2.0, 3.0, 4.0]);
        assert!((s.sd - (5.0f64 / 3.0).sqrt()).abs() < 1e-12, "{}", s.sd);
        assert_eq!(
            MeanSd::of(&[33.0]),
            MeanSd {
                mean: 33.0,
                sd: 0.0,
                n: 1
            }
        );
        assert_eq!(MeanSd::of(&[]), MeanSd::default());
    }

    #[test]
    fn a_constant_difference_gives_a_zero_width_interval_at_that_value() {
        let d = PairedDiff::of(&[12.5; 40]);
        assert_eq!(d.n, 40);
        for v in [d.diff, d.lo, d.hi] {
            assert!((v - 12.5).abs() < 1e-9, "{d:?}");
        }
    }

    #[test]
    fn the_interval_brackets_the_mean_and_is_reproducible() {
        // Half the pairs +100 (the first policy succeeded alone), half 0: mean 50, and a
        // bootstrap SE of 50/√n = 5 puts the 95 % interval near 50 ± 10.
        let diffs: Vec<f64> = (0..100)
            .map(|i| if i % 2 == 0 { 100.0 } else { 0.0 })
            .collect();
        let d = PairedDiff::of(&diffs);
        assert!((d.diff - 50.0).abs() < 1e-9);
        assert!(d.lo < d.diff && d.diff < d.hi, "{d:?}");
        assert!(
            (d.lo - 40.0).abs() < 3.0 && (d.hi - 60.0).abs() < 3.0,
            "{d:?}"
        );
        assert_eq!(PairedDiff::of(&diffs), d);
        // Another RNG seed moves the percentiles a little, never the point estimate.
        let other = PairedDiff::with(&diffs, BOOTSTRAP_RESAMPLES, 7);
        assert_eq!(other.diff, d.diff);
        assert_ne!((other.lo, other.hi), (d.lo, d.hi));
    }

    #[test]
    fn quantiles_interpolate_between_order_statistics() {
        let v = [0.0, 10.0, 20.0, 30.0, 40.0];
        assert_eq!(quantile(&v, 0.0), 0.0);
        assert_eq!(quantile(&v, 1.0), 40.0);
        assert!((quantile(&v, 0.5) - 20.0).abs() < 1e-12);
        assert!((quantile(&v, 0.1) - 4.0).abs() < 1e-12);
        assert!(PairedDiff::of(&[]).n == 0);
    }
}
