//! What a stage process learns from the launcher: its domain, name and rate, passed as
//! environment variables so stage command lines stay the stage's own.

use std::time::Duration;

use crate::StageError;

/// Environment variable names the launcher sets for every stage.
pub const ENV_DOMAIN: &str = "CGFM_DOMAIN";
pub const ENV_STAGE: &str = "CGFM_STAGE";
pub const ENV_RATE_HZ: &str = "CGFM_RATE_HZ";
pub const ENV_HEARTBEAT_MS: &str = "CGFM_HEARTBEAT_MS";
/// The stage's heap reservation in MiB (a graph file's `heap_reserve_mib`).
pub const ENV_HEAP_RESERVE_MIB: &str = "CGFM_HEAP_RESERVE_MIB";

/// The largest heap reservation a stage may ask for (16 GiB).
pub use cgfm_bus::MAX_HEAP_RESERVE_MIB;

/// Runtime settings of one stage process.
#[derive(Clone, Debug, PartialEq)]
pub struct StageOptions {
    pub domain: String,
    /// Stage name from the graph file; also the iceoryx2 node name below the domain.
    pub name: String,
    /// `tick` calls per second.
    pub rate_hz: f64,
    /// Time between heartbeats, independent of the rate.
    pub heartbeat_interval: Duration,
    /// How long building the stage took (models loaded, checkpoint read), when
    /// [`crate::run_main`] built it; the heartbeat reports it as `startup_ms`.
    pub startup_ms: Option<f64>,
    /// Prefault the heap to this many bytes at start and keep it
    /// ([`cgfm_bus::reserve_heap`]); `None`: hand free heap pages back every 10 s
    /// instead ([`cgfm_bus::release_free_heap`]).
    pub heap_reserve_bytes: Option<u64>,
}

impl StageOptions {
    pub const DEFAULT_HEARTBEAT_INTERVAL: Duration = Duration::from_millis(100);

    /// Reads `CGFM_DOMAIN` (default `cgfm`), `CGFM_STAGE` (default `default_name`),
    /// `CGFM_RATE_HZ` (default `default_rate_hz`) and `CGFM_HEARTBEAT_MS` (default 100).
    pub fn from_env(default_name: &str, default_rate_hz: f64) -> Result<Self, StageError> {
        Self::from_lookup(default_name, default_rate_hz, |key| std::env::var(key).ok())
    }

    /// As [`Self::from_env`] with an explicit variable lookup (for tests).
    pub fn from_lookup(
        default_name: &str,
        default_rate_hz: f64,
        lookup: impl Fn(&str) -> Option<String>,
    ) -> Result<Self, StageError> {
        let domain = lookup(ENV_DOMAIN).unwrap_or_else(|| cgfm_bus::DEFAULT_DOMAIN.to_owned());
        let name = lookup(ENV_STAGE).unwrap_or_else(|| default_name.to_owned());
        for (key, value) in [(ENV_DOMAIN, &domain), (ENV_STAGE, &name)] {
            cgfm_bus::validate_name(value).map_err(|e| StageError::Option {
                key,
                reason: e.to_string(),
            })?;
        }
        let rate_hz = match lookup(ENV_RATE_HZ) {
            None => default_rate_hz,
            Some(text) => text.trim().parse::<f64>().map_err(|e| StageError::Option {
                key: ENV_RATE_HZ,
                reason: format!("`{text}` is not a number ({e})"),
            })?,
        };
        if !(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 10_000.0) {
            return Err(StageError::Option {
                key: ENV_RATE_HZ,
                reason: format!("{rate_hz} must be in (0, 10000]"),
            });
        }
        // A whole number in `range` (`what` names its unit in the error), if set.
        let whole = |key: &'static str, range: std::ops::RangeInclusive<u64>, what: &str| {
            lookup(key)
                .map(|text| match text.trim().parse::<u64>() {
                    Ok(n) if range.contains(&n) => Ok(n),
                    _ => Err(StageError::Option {
                        key,
                        reason: format!(
                            "`{text}` must be {what} in {}..={}",
                            range.start(),
                            range.end()
                        ),
                    }),
                })
                .transpose()
        };
        let heartbeat_interval = whole(ENV_HEARTBEAT_MS, 1..=60_000, "an integer")?
            .map_or(Self::DEFAULT_HEARTBEAT_INTERVAL, Duration::from_millis);
        let heap_reserve_bytes = whole(
            ENV_HEAP_RESERVE_MIB,
            1..=MAX_HEAP_RESERVE_MIB,
            "a whole number of MiB",
        )?
        .map(|mib| mib << 20);
        Ok(Self {
            domain,
            name,
            rate_hz,
            heartbeat_interval,
            startup_ms: None,
            heap_reserve_bytes,
        })
    }

    pub fn tick_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.rate_hz)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_overrides() {
        let options = StageOptions::from_lookup("sink", 10.0, |_| None).expect("defaults");
        assert_eq!(options.domain, "cgfm");
        assert_eq!(options.name, "sink");
        assert_eq!(options.tick_period(), Duration::from_millis(100));
        assert_eq!(options.heap_reserve_bytes, None);
        let options = StageOptions::from_lookup("sink", 10.0, |key| match key {
            ENV_DOMAIN => Some("test-1".into()),
            ENV_RATE_HZ => Some("50".into()),
            ENV_HEAP_RESERVE_MIB => Some("48".into()),
            _ => None,
        })
        .expect("overrides");
        assert_eq!((options.domain.as_str(), options.rate_hz), ("test-1", 50.0));
        assert_eq!(options.heap_reserve_bytes, Some(48 << 20));
    }

    #[test]
    fn bad_values_name_the_variable() {
        for (key, value) in [
            (ENV_RATE_HZ, "fast"),
            (ENV_RATE_HZ, "0"),
            (ENV_STAGE, "a/b"),
            (ENV_HEARTBEAT_MS, "0"),
            (ENV_HEAP_RESERVE_MIB, "0"),
            (ENV_HEAP_RESERVE_MIB, "-4"),
            (ENV_HEAP_RESERVE_MIB, "64.5"),
            (ENV_HEAP_RESERVE_MIB, "99999999"),
        ] {
            let error =
                StageOptions::from_lookup("x", 1.0, |k| (k == key).then(|| value.to_owned()))
                    .expect_err("must be refused");
            assert!(error.to_string().contains(key), "{error}");
        }
    }
}
