//! The clock stamps are taken from: CLOCK_MONOTONIC is one clock for every process of the
//! machine, so a stamp written by one stage can be compared with `now` in another.

use nix::time::{ClockId, clock_gettime};

/// Nanoseconds of CLOCK_MONOTONIC (system-wide, never jumps; counts from boot).
pub fn monotonic_now_ns() -> u64 {
    // CLOCK_MONOTONIC is always available on Linux; a failure would be a kernel bug, and
    // 0 ("no time") is the safe answer for age computations (they ignore it).
    clock_gettime(ClockId::CLOCK_MONOTONIC)
        .map(|t| (t.tv_sec() as u64).saturating_mul(1_000_000_000) + t.tv_nsec() as u64)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_stamps_advance_with_std_time() {
        let (a, started) = (monotonic_now_ns(), std::time::Instant::now());
        std::thread::sleep(std::time::Duration::from_millis(5));
        let (b, elapsed) = (monotonic_now_ns(), started.elapsed());
        assert!(a > 0 && b > a);
        let diff_ns = (b - a) as i128 - elapsed.as_nanos() as i128;
        assert!(diff_ns.abs() < 2_000_000, "{diff_ns} ns apart");
    }
}
