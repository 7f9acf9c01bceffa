//! Quantiles of sorted samples, in the two conventions the project uses: [`linear`]
//! interpolation between order statistics (for statistics of results, and b(q)), and
//! the [`nearest_rank`] sample (for latencies: a reported p99 is a latency that
//! happened).

use std::ops::{Add, Mul, Sub};

/// The float types [`linear`] works in; the arithmetic stays in the type, so an `f32`
/// quantile is computed in `f32`.
pub trait Real: Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> {
    fn of_usize(n: usize) -> Self;
    fn clamp_unit(self) -> Self;
    fn floor_usize(self) -> usize;
}

impl Real for f32 {
    fn of_usize(n: usize) -> Self {
        n as f32
    }
    fn clamp_unit(self) -> Self {
        self.clamp(0.0, 1.0)
    }
    fn floor_usize(self) -> usize {
        self.floor() as usize
    }
}

impl Real for f64 {
    fn of_usize(n: usize) -> Self {
        n as f64
    }
    fn clamp_unit(self) -> Self {
        self.clamp(0.0, 1.0)
    }
    fn floor_usize(self) -> usize {
        self.floor() as usize
    }
}

/// The `q` quantile (`q` clamped to 0..=1) of ascending `sorted`, interpolating linearly
/// between the order statistics around position q · (n − 1) (numpy's default); `None`
/// for no samples.
pub fn linear<T: Real>(sorted: &[T], q: T) -> Option<T> {
    match sorted.len() {
        0 => None,
        // Not the general formula: with an infinite sample, inf − inf would give NaN.
        1 => Some(sorted[0]),
        len => {
            let h = q.clamp_unit() * T::of_usize(len - 1);
            let below = h.floor_usize();
            let above = (below + 1).min(len - 1);
            Some(sorted[below] + (h - T::of_usize(below)) * (sorted[above] - sorted[below]))
        }
    }
}

/// The `q` quantile (`q` clamped to 0..=1) of ascending `sorted` by nearest rank: the
/// ⌈q · n⌉-th sample (at least the first), always one of the samples; `None` for no
/// samples.
pub fn nearest_rank<T: Copy>(sorted: &[T], q: f64) -> Option<T> {
    if sorted.is_empty() {
        return None;
    }
    let rank = ((q.clamp(0.0, 1.0) * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    Some(sorted[rank - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linear_interpolates_between_order_statistics() {
        let v = [1.0, 2.0, 4.0, 8.0];
        assert_eq!(linear(&v, 0.0), Some(1.0));
        assert_eq!(linear(&v, 1.0), Some(8.0));
        assert_eq!(linear(&v, 0.5), Some(3.0));
        assert_eq!(linear(&v, 2.0), Some(8.0), "q is clamped");
        assert_eq!(linear(&[7.5f32], 0.3), Some(7.5));
        assert_eq!(linear(&[f64::INFINITY], 0.5), Some(f64::INFINITY));
        assert_eq!(linear::<f64>(&[], 0.5), None);
        // In f32 throughout: 0.75 · 3 = 2.25 → 4 + 0.25 · 4.
        assert_eq!(linear(&[1.0f32, 2.0, 4.0, 8.0], 0.75), Some(5.0f32));
    }

    #[test]
    fn nearest_rank_is_always_a_sample() {
        let v = [10u64, 20, 30, 40];
        assert_eq!(nearest_rank(&v, 0.5), Some(20));
        assert_eq!(nearest_rank(&v, 0.51), Some(30));
        assert_eq!(nearest_rank(&v, 0.0), Some(10), "at least the first");
        assert_eq!(nearest_rank(&v, 1.0), Some(40));
        assert_eq!(nearest_rank(&v, 7.0), Some(40), "q is clamped");
        assert_eq!(nearest_rank::<u64>(&[], 0.5), None);
    }
}
