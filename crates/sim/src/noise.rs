//! Sensor noise of the robot-like simulator mode (docs/robot.md): odometry that drifts
//! and depth with range-proportional noise. Both are seeded, so a seed gives the same
//! noise, and both are off by default — off, the reported pose is the true one and the
//! depth is the rendered one, bit for bit.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::body::{AgentPose, DriveOutcome, wrap_angle};

/// How the reported pose drifts from the true one: every increment the body makes is
/// corrupted with zero-mean Gaussian noise whose variance grows with its size, and the
/// reported pose integrates the corrupted increments (a random walk, as wheel odometry).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OdometryNoiseConfig {
    /// Standard deviation of the distance error after 1 m travelled, metres (grows with
    /// the square root of the distance).
    #[serde(default)]
    pub translation_sigma_per_m: f64,
    /// Standard deviation of the heading error after 1 rad turned, radians.
    #[serde(default)]
    pub rotation_sigma_per_rad: f64,
    /// Standard deviation of the heading error after 1 m travelled, radians (a wheel
    /// slightly larger than the other).
    #[serde(default)]
    pub heading_sigma_per_m: f64,
    #[serde(default)]
    pub seed: u64,
}

impl OdometryNoiseConfig {
    /// Whether any noise is configured.
    pub fn enabled(&self) -> bool {
        self.translation_sigma_per_m > 0.0
            || self.rotation_sigma_per_rad > 0.0
            || self.heading_sigma_per_m > 0.0
    }

    /// Checks that every standard deviation is finite and not negative.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("translation_sigma_per_m", self.translation_sigma_per_m),
            ("rotation_sigma_per_rad", self.rotation_sigma_per_rad),
            ("heading_sigma_per_m", self.heading_sigma_per_m),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(format!(
                    "odometry noise {name} = {v}: must be finite and >= 0"
                ));
            }
        }
        Ok(())
    }
}

/// The pose the robot reports, integrated from noisy increments.
#[derive(Clone, Debug)]
pub struct DriftingOdometry {
    config: OdometryNoiseConfig,
    rng: ChaCha8Rng,
    reported: AgentPose,
}

impl DriftingOdometry {
    /// Starts reporting `start` (the robot knows where it starts).
    pub fn new(config: OdometryNoiseConfig, start: AgentPose) -> Self {
        Self {
            config,
            rng: ChaCha8Rng::seed_from_u64(config.seed),
            reported: start,
        }
    }

    /// The pose reported now.
    pub fn reported(&self) -> AgentPose {
        self.reported
    }

    /// Follows one drive step from `before` (the true pose before it) to `after.pose`.
    /// Without noise the reported pose is the true one, exactly.
    pub fn update(&mut self, before: AgentPose, after: &DriveOutcome) {
        if !self.config.enabled() {
            self.reported = after.pose;
            return;
        }
        // The true increment in the body frame of `before`.
        let (dx, dy) = (after.pose.x_m - before.x_m, after.pose.y_m - before.y_m);
        let (s, c) = before.yaw_rad.sin_cos();
        let forward = c * dx + s * dy;
        let sideways = -s * dx + c * dy;
        let distance = after.travelled_m;
        let turned = after.turned_rad;
        let forward = forward
            + gaussian(&mut self.rng) * self.config.translation_sigma_per_m * distance.sqrt();
        let turned = turned
            + gaussian(&mut self.rng) * self.config.rotation_sigma_per_rad * turned.abs().sqrt()
            + gaussian(&mut self.rng) * self.config.heading_sigma_per_m * distance.sqrt();
        let (s, c) = self.reported.yaw_rad.sin_cos();
        self.reported = AgentPose {
            x_m: self.reported.x_m + c * forward - s * sideways,
            y_m: self.reported.y_m + s * forward + c * sideways,
            yaw_rad: wrap_angle(self.reported.yaw_rad + turned),
        };
    }
}

/// Depth noise: each return gets zero-mean Gaussian noise with σ = `sigma_per_m` · depth
/// (structured-light and stereo cameras get worse with range).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthNoiseConfig {
    #[serde(default)]
    pub sigma_per_m: f64,
    #[serde(default)]
    pub seed: u64,
}

/// Applies [`DepthNoiseConfig`] frame after frame (one seeded stream).
#[derive(Clone, Debug)]
pub struct DepthNoise {
    config: DepthNoiseConfig,
    rng: ChaCha8Rng,
}

impl DepthNoise {
    pub fn new(config: DepthNoiseConfig) -> Self {
        Self {
            config,
            rng: ChaCha8Rng::seed_from_u64(config.seed),
        }
    }

    /// Adds noise to every return of `depth_m` (0 = no return stays 0; a noisy return is
    /// kept positive). Without noise nothing changes.
    pub fn apply(&mut self, depth_m: &mut [f32]) {
        let k = self.config.sigma_per_m;
        if !(k.is_finite() && k > 0.0) {
            return;
        }
        for d in depth_m.iter_mut().filter(|d| **d > 0.0) {
            let noisy = f64::from(*d) * (1.0 + k * gaussian(&mut self.rng));
            *d = noisy.max(1e-3) as f32;
        }
    }
}

/// One standard normal sample (Box–Muller).
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]: the log stays finite
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(before: AgentPose, forward_m: f64, turn_rad: f64) -> DriveOutcome {
        let (s, c) = before.yaw_rad.sin_cos();
        DriveOutcome {
            pose: AgentPose {
                x_m: before.x_m + c * forward_m,
                y_m: before.y_m + s * forward_m,
                yaw_rad: wrap_angle(before.yaw_rad + turn_rad),
            },
            travelled_m: forward_m.abs(),
            turned_rad: turn_rad,
            collided: false,
        }
    }

    /// Drives a square loop twice, returning the true and reported end poses.
    fn square(config: OdometryNoiseConfig) -> (AgentPose, AgentPose) {
        let mut pose = AgentPose {
            x_m: 1.0,
            y_m: 1.0,
            yaw_rad: 0.3,
        };
        let mut odometry = DriftingOdometry::new(config, pose);
        for i in 0..800 {
            let out = if i % 100 < 80 {
                step(pose, 0.01, 0.0)
            } else {
                step(pose, 0.0, std::f64::consts::FRAC_PI_2 / 20.0)
            };
            odometry.update(pose, &out);
            pose = out.pose;
        }
        (pose, odometry.reported())
    }

    const NOISY: OdometryNoiseConfig = OdometryNoiseConfig {
        translation_sigma_per_m: 0.02,
        rotation_sigma_per_rad: 0.02,
        heading_sigma_per_m: 0.01,
        seed: 7,
    };

    #[test]
    fn without_drift_the_reported_pose_is_the_true_one() {
        let (truth, reported) = square(OdometryNoiseConfig::default());
        assert_eq!(truth, reported);
    }

    #[test]
    fn drift_is_seeded_and_grows_with_the_path() {
        let (truth, a) = square(NOISY);
        let (_, b) = square(NOISY);
        assert_eq!(a, b, "the same seed gives the same drift");
        let (_, other) = square(OdometryNoiseConfig { seed: 8, ..NOISY });
        assert_ne!(a, other, "another seed another drift");
        let error = (a.x_m - truth.x_m).hypot(a.y_m - truth.y_m);
        // 6.4 m travelled, 4π turned: an error of centimetres, not of metres.
        assert!(error > 1e-4 && error < 0.5, "drift {error} m");
        assert!(NOISY.validate().is_ok());
        assert!(
            OdometryNoiseConfig {
                translation_sigma_per_m: -1.0,
                ..NOISY
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn depth_noise_scales_with_depth_keeps_holes_and_is_seeded() {
        let config = DepthNoiseConfig {
            sigma_per_m: 0.01,
            seed: 3,
        };
        let clean: Vec<f32> = (0..20_000)
            .map(|i| if i % 10 == 0 { 0.0 } else { 4.0 })
            .collect();
        let mut a = clean.clone();
        DepthNoise::new(config).apply(&mut a);
        let mut b = clean.clone();
        DepthNoise::new(config).apply(&mut b);
        assert_eq!(a, b);
        assert!(
            a.iter().step_by(10).all(|d| *d == 0.0),
            "no return stays no return"
        );
        let returns: Vec<f64> = a
            .iter()
            .filter(|d| **d > 0.0)
            .map(|d| f64::from(*d) - 4.0)
            .collect();
        let sigma = (returns.iter().map(|e| e * e).sum::<f64>() / returns.len() as f64).sqrt();
        assert!((sigma - 0.04).abs() < 0.004, "σ at 4 m: {sigma}");
        let mut off = clean.clone();
        DepthNoise::new(DepthNoiseConfig::default()).apply(&mut off);
        assert_eq!(off, clean);
    }
}
