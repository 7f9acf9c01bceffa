//! Continuous base control: a regulated pure-pursuit controller (Macenski et al., "Regulated
//! Pure Pursuit for Robot Path Tracking", 2023, as Nav2's `RegulatedPurePursuitController`)
//! and the clearance ahead of the robot in a depth image.
//!
//! Pure pursuit steers along the arc through a carrot point one lookahead ahead on the
//! path (curvature κ = 2·y / L², y the carrot's lateral offset in the robot frame). The
//! regulations scale the linear speed down in tight turns (turning radius below
//! `regulated_min_radius_m`), near obstacles (clearance below `slow_clearance_m`) and when
//! approaching the end of the path; a large heading error to the carrot turns the robot in
//! place first. Speeds are limited and so are their changes per control period.

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::PinholeIntrinsics;
use crate::planner::{BasePose, wrap_angle};

/// Parameters of [`pursue`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PursuitConfig {
    pub max_linear_m_s: f64,
    pub max_angular_rad_s: f64,
    /// Largest change of the linear speed, both ways.
    pub max_linear_accel_m_s2: f64,
    pub max_angular_accel_rad_s2: f64,
    /// Lookahead = linear speed × this, clamped to [min, max].
    pub lookahead_time_s: f64,
    pub min_lookahead_m: f64,
    pub max_lookahead_m: f64,
    /// Below this turning radius the speed scales with radius / this.
    pub regulated_min_radius_m: f64,
    /// Below this clearance ahead the speed scales with clearance / this.
    pub slow_clearance_m: f64,
    /// Within this path length of the end the speed scales with the remaining length.
    pub approach_m: f64,
    /// The slowest the regulations make the robot drive.
    pub min_linear_m_s: f64,
    /// Turn in place when the heading error to the carrot exceeds this.
    pub rotate_to_heading_rad: f64,
    pub rotate_speed_rad_s: f64,
    /// The path's end counts as reached this close.
    pub goal_tolerance_m: f64,
    /// Extra distance kept beyond the braking distance v² / (2 a).
    pub stop_margin_m: f64,
}

impl Default for PursuitConfig {
    fn default() -> Self {
        Self {
            max_linear_m_s: 0.5,
            max_angular_rad_s: 1.5,
            max_linear_accel_m_s2: 1.0,
            max_angular_accel_rad_s2: 4.0,
            lookahead_time_s: 1.2,
            min_lookahead_m: 0.3,
            max_lookahead_m: 0.9,
            regulated_min_radius_m: 0.9,
            slow_clearance_m: 0.8,
            approach_m: 0.6,
            min_linear_m_s: 0.05,
            rotate_to_heading_rad: 0.8,
            rotate_speed_rad_s: 1.2,
            goal_tolerance_m: 0.2,
            stop_margin_m: 0.2,
        }
    }
}

impl PursuitConfig {
    /// Distance the base needs to stop from `linear_m_s` at full deceleration, plus the
    /// margin.
    pub fn stopping_distance_m(&self, linear_m_s: f64) -> f64 {
        linear_m_s * linear_m_s / (2.0 * self.max_linear_accel_m_s2) + self.stop_margin_m
    }

    /// Why the parameters cannot drive a base, naming the first bad one.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("max_linear_m_s", self.max_linear_m_s),
            ("max_angular_rad_s", self.max_angular_rad_s),
            ("max_linear_accel_m_s2", self.max_linear_accel_m_s2),
            ("max_angular_accel_rad_s2", self.max_angular_accel_rad_s2),
            ("min_lookahead_m", self.min_lookahead_m),
            ("max_lookahead_m", self.max_lookahead_m),
            ("rotate_speed_rad_s", self.rotate_speed_rad_s),
            ("goal_tolerance_m", self.goal_tolerance_m),
        ];
        let non_negative = [
            ("lookahead_time_s", self.lookahead_time_s),
            ("regulated_min_radius_m", self.regulated_min_radius_m),
            ("slow_clearance_m", self.slow_clearance_m),
            ("approach_m", self.approach_m),
            ("min_linear_m_s", self.min_linear_m_s),
            ("rotate_to_heading_rad", self.rotate_to_heading_rad),
            ("stop_margin_m", self.stop_margin_m),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(format!("{name} = {value}: must be a positive number"));
            }
        }
        for (name, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(format!("{name} = {value}: must be a number ≥ 0"));
            }
        }
        if self.min_linear_m_s > self.max_linear_m_s {
            return Err(format!(
                "min_linear_m_s = {} exceeds max_linear_m_s = {}",
                self.min_linear_m_s, self.max_linear_m_s
            ));
        }
        if self.min_lookahead_m > self.max_lookahead_m {
            return Err(format!(
                "min_lookahead_m = {} exceeds max_lookahead_m = {}",
                self.min_lookahead_m, self.max_lookahead_m
            ));
        }
        Ok(())
    }
}

/// Planar velocity in the base frame: x forward, counter-clockwise positive.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear_m_s: f64,
    pub angular_rad_s: f64,
}

impl Twist {
    pub const ZERO: Twist = Twist {
        linear_m_s: 0.0,
        angular_rad_s: 0.0,
    };
}

/// What the controller is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PursuitMode {
    Tracking,
    Rotating,
    /// The path is empty or its end is reached.
    Arrived,
}

/// Where the robot is relative to a polyline path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathProjection {
    /// Distance from the robot to the closest point of the path.
    pub cross_track_m: f64,
    /// Arc length of that point from the path's start.
    pub along_m: f64,
    /// The path's length.
    pub length_m: f64,
}

/// The closest point of `path` to `(x, y)`; `None` for an empty path.
pub fn project_on_path(path: &[(f64, f64)], x: f64, y: f64) -> Option<PathProjection> {
    let first = *path.first()?;
    let mut best = PathProjection {
        cross_track_m: (x - first.0).hypot(y - first.1),
        along_m: 0.0,
        length_m: 0.0,
    };
    let mut start_m = 0.0;
    for segment in path.windows(2) {
        let (a, b) = (segment[0], segment[1]);
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len = dx.hypot(dy);
        let t = if len > 0.0 {
            (((x - a.0) * dx + (y - a.1) * dy) / (len * len)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (px, py) = (a.0 + t * dx, a.1 + t * dy);
        let d = (x - px).hypot(y - py);
        if d < best.cross_track_m {
            best.cross_track_m = d;
            best.along_m = start_m + t * len;
        }
        start_m += len;
    }
    best.length_m = start_m;
    Some(best)
}

/// The point at arc length `s` along `path` (clamped to its ends).
fn point_at(path: &[(f64, f64)], s: f64) -> (f64, f64) {
    let mut remaining = s.max(0.0);
    for segment in path.windows(2) {
        let (a, b) = (segment[0], segment[1]);
        let len = (b.0 - a.0).hypot(b.1 - a.1);
        if remaining <= len && len > 0.0 {
            let t = remaining / len;
            return (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
        }
        remaining -= len;
    }
    path.last().copied().unwrap_or((0.0, 0.0))
}

/// Moves `value` toward `target` by at most `step` (an acceleration limit over one period).
pub fn approach(value: f64, target: f64, step: f64) -> f64 {
    value + (target - value).clamp(-step, step)
}

/// One control period: the command that follows `path` from `pose`, given the previous
/// command `last`, the period `dt_s` and the clearance ahead (metres; `None` = unknown,
/// no proximity regulation).
pub fn pursue(
    config: &PursuitConfig,
    pose: BasePose,
    path: &[(f64, f64)],
    clearance_m: Option<f64>,
    last: Twist,
    dt_s: f64,
) -> (Twist, PursuitMode) {
    let Some(projection) = project_on_path(path, pose.x_m, pose.y_m) else {
        return (Twist::ZERO, PursuitMode::Arrived);
    };
    let end = path[path.len() - 1];
    let to_end_m = (end.0 - pose.x_m).hypot(end.1 - pose.y_m);
    let remaining_m = (projection.length_m - projection.along_m).max(0.0);
    if to_end_m <= config.goal_tolerance_m {
        return (Twist::ZERO, PursuitMode::Arrived);
    }
    let lookahead_m = (last.linear_m_s.abs() * config.lookahead_time_s)
        .clamp(config.min_lookahead_m, config.max_lookahead_m);
    let carrot = point_at(path, projection.along_m + lookahead_m);
    let (dx, dy) = (carrot.0 - pose.x_m, carrot.1 - pose.y_m);
    let (sin, cos) = pose.yaw_rad.sin_cos();
    // The carrot in the robot frame.
    let (fx, fy) = (cos * dx + sin * dy, -sin * dx + cos * dy);
    let heading_error = wrap_angle(fy.atan2(fx));
    let max_dv = config.max_linear_accel_m_s2 * dt_s;
    let max_dw = config.max_angular_accel_rad_s2 * dt_s;
    if heading_error.abs() > config.rotate_to_heading_rad {
        let w = config.rotate_speed_rad_s.copysign(heading_error);
        let twist = Twist {
            linear_m_s: approach(last.linear_m_s, 0.0, max_dv),
            angular_rad_s: approach(last.angular_rad_s, w, max_dw),
        };
        return (twist, PursuitMode::Rotating);
    }
    let l2 = fx * fx + fy * fy;
    let curvature = if l2 > 0.0 { 2.0 * fy / l2 } else { 0.0 };
    let mut v = config.max_linear_m_s;
    if curvature.abs() > 0.0 {
        let radius = 1.0 / curvature.abs();
        if radius < config.regulated_min_radius_m {
            v *= radius / config.regulated_min_radius_m;
        }
    }
    if let Some(clearance) = clearance_m
        && clearance < config.slow_clearance_m
    {
        v *= (clearance / config.slow_clearance_m).max(0.0);
    }
    let along_end_m = remaining_m.max(to_end_m);
    if along_end_m < config.approach_m {
        v *= along_end_m / config.approach_m;
    }
    v = v.clamp(config.min_linear_m_s, config.max_linear_m_s);
    if let Some(clearance) = clearance_m {
        // Never faster than what can stop before the obstacle.
        let room = (clearance - config.stop_margin_m).max(0.0);
        v = v.min((2.0 * config.max_linear_accel_m_s2 * room).sqrt());
    }
    let mut w = v * curvature;
    if w.abs() > config.max_angular_rad_s {
        // Keep the arc: slow down rather than leave it.
        w = config.max_angular_rad_s.copysign(w);
        v = w / curvature;
    }
    let linear = approach(last.linear_m_s, v, max_dv);
    // The angular speed follows the arc at the speed actually reached.
    let angular = if v > 0.0 { w * linear / v } else { w };
    let twist = Twist {
        linear_m_s: linear,
        angular_rad_s: approach(last.angular_rad_s, angular, max_dw),
    };
    (twist, PursuitMode::Tracking)
}

/// The region ahead of the camera that must be clear to drive.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClearanceConfig {
    /// Half the robot's width plus a margin.
    pub half_width_m: f64,
    /// Points lower than this above the floor (z = 0) are floor.
    pub min_height_m: f64,
    /// Points higher than this pass over the robot.
    pub max_height_m: f64,
    /// Every `stride`-th pixel in each direction is looked at.
    pub stride: usize,
}

impl Default for ClearanceConfig {
    fn default() -> Self {
        Self {
            half_width_m: 0.25,
            min_height_m: 0.08,
            max_height_m: 1.3,
            stride: 4,
        }
    }
}

/// Distance ahead of the camera, along its heading on the floor, to the nearest depth
/// point inside the robot's corridor; `None` when nothing is there. `depth_m` is
/// row-major along the optical axis (0 or non-finite = no return); world z is up.
pub fn depth_clearance_m(
    config: &ClearanceConfig,
    depth_m: &[f32],
    intrinsics: &PinholeIntrinsics,
    t_world_camera: &Isometry3<f64>,
) -> Option<f64> {
    let forward = t_world_camera.rotation * Vector3::z();
    let heading = Vector3::new(forward.x, forward.y, 0.0).try_normalize(1e-9)?;
    let left = Vector3::new(-heading.y, heading.x, 0.0);
    let origin = t_world_camera.translation.vector;
    let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
    let stride = config.stride.max(1);
    let mut nearest: Option<f64> = None;
    for v in (0..h).step_by(stride) {
        for u in (0..w).step_by(stride) {
            let Some(&d) = depth_m.get(v * w + u) else {
                continue;
            };
            if !(d.is_finite() && d > 0.0) {
                continue;
            }
            let camera: Point3<f64> = intrinsics.back_project(u as u32, v as u32, f64::from(d));
            let world = t_world_camera * camera;
            if world.z < config.min_height_m || world.z > config.max_height_m {
                continue;
            }
            let rel = world.coords - origin;
            let ahead = rel.dot(&heading);
            if ahead > 0.0
                && rel.dot(&left).abs() <= config.half_width_m
                && nearest.is_none_or(|n| ahead < n)
            {
                nearest = Some(ahead);
            }
        }
    }
    nearest
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::t_world_camera;

    /// A unicycle driven by [`pursue`] at `control_hz`, integrated at 10× that; returns the
    /// cross-track error at every control period, and whether it reached the end.
    fn drive(path: &[(f64, f64)], start: BasePose, control_hz: f64) -> (Vec<f64>, bool) {
        let config = PursuitConfig::default();
        let dt = 1.0 / control_hz;
        let mut pose = start;
        let mut twist = Twist::ZERO;
        let mut errors = Vec::new();
        for _ in 0..(120.0 * control_hz) as usize {
            let (command, mode) = pursue(&config, pose, path, None, twist, dt);
            if mode == PursuitMode::Arrived {
                return (errors, true);
            }
            assert!(command.linear_m_s.abs() <= config.max_linear_m_s + 1e-9);
            assert!(command.angular_rad_s.abs() <= config.max_angular_rad_s + 1e-9);
            assert!(
                (command.linear_m_s - twist.linear_m_s).abs()
                    <= config.max_linear_accel_m_s2 * dt + 1e-9
            );
            twist = command;
            for _ in 0..10 {
                let h = dt / 10.0;
                pose.x_m += twist.linear_m_s * pose.yaw_rad.cos() * h;
                pose.y_m += twist.linear_m_s * pose.yaw_rad.sin() * h;
                pose.yaw_rad = wrap_angle(pose.yaw_rad + twist.angular_rad_s * h);
            }
            if let Some(p) = project_on_path(path, pose.x_m, pose.y_m) {
                errors.push(p.cross_track_m);
            }
        }
        (errors, false)
    }

    /// An L-shaped corridor route then a diagonal, as the planner's simplified paths look.
    fn test_route() -> Vec<(f64, f64)> {
        vec![(0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (1.0, 5.0)]
    }

    #[test]
    fn tracks_a_route_with_small_cross_track_error() {
        let start = BasePose {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let (errors, arrived) = drive(&test_route(), start, 20.0);
        assert!(arrived, "reached the end");
        let max = errors.iter().copied().fold(0.0, f64::max);
        let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
        println!("cross-track error on the test route at 20 Hz: max {max:.3} m, RMS {rms:.3} m");
        // Pure pursuit cuts corners by about the lookahead's sagitta; 90° corners at
        // 0.3..0.9 m lookahead stay within 0.15 m.
        assert!(max < 0.15, "max cross-track error {max:.3} m");
        assert!(rms < 0.05, "RMS cross-track error {rms:.3} m");
    }

    #[test]
    fn turns_in_place_to_the_path_heading_first() {
        let start = BasePose {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: std::f64::consts::PI,
        };
        let (twist, mode) = pursue(
            &PursuitConfig::default(),
            start,
            &test_route(),
            None,
            Twist::ZERO,
            0.05,
        );
        assert_eq!(mode, PursuitMode::Rotating);
        assert_eq!(twist.linear_m_s, 0.0);
        assert!(twist.angular_rad_s.abs() > 0.0);
        let (errors, arrived) = drive(&test_route(), start, 20.0);
        assert!(arrived && errors.iter().all(|e| *e < 0.3));
    }

    #[test]
    fn slows_near_obstacles_and_in_tight_turns() {
        let config = PursuitConfig::default();
        let pose = BasePose {
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let cruising = Twist {
            linear_m_s: config.max_linear_m_s,
            angular_rad_s: 0.0,
        };
        let straight = [(0.0, 0.0), (10.0, 0.0)];
        let free = pursue(&config, pose, &straight, None, cruising, 0.05).0;
        let near = pursue(&config, pose, &straight, Some(0.4), cruising, 0.05).0;
        assert!(near.linear_m_s < free.linear_m_s, "{near:?} vs {free:?}");
        let bend = [(0.0, 0.0), (0.2, 0.0), (0.2, 0.6)];
        let turning = pursue(&config, pose, &bend, None, cruising, 0.05).0;
        assert!(
            turning.linear_m_s < free.linear_m_s,
            "{turning:?} vs {free:?}"
        );
    }

    #[test]
    fn depth_clearance_sees_a_wall_ahead_and_not_the_floor() {
        let k = PinholeIntrinsics::from_hfov(64, 48, 1.2);
        let pose = t_world_camera(0.0, 0.0, 0.0, 0.8);
        // Every pixel 1.5 m away along the optical axis: a wall 1.5 m ahead.
        let wall = vec![1.5_f32; 64 * 48];
        let clearance = depth_clearance_m(&ClearanceConfig::default(), &wall, &k, &pose);
        assert!(
            clearance.is_some_and(|c| (c - 1.5).abs() < 1e-6),
            "{clearance:?}"
        );
        let nothing = vec![0.0_f32; 64 * 48];
        assert_eq!(
            depth_clearance_m(&ClearanceConfig::default(), &nothing, &k, &pose),
            None
        );
    }

    #[test]
    fn bad_parameters_are_named() {
        let config = PursuitConfig {
            max_angular_rad_s: -1.0,
            ..PursuitConfig::default()
        };
        assert!(config.validate().unwrap_err().contains("max_angular_rad_s"));
    }
}
