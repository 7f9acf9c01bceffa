//! Camera model shared by the map update (back-projection) and the simulator's renderer.
//!
//! Frames: the world is z-up with the floor at z = 0; a robot's base pose is (x, y, yaw)
//! on the floor, yaw counter-clockwise from +x. The camera frame is the optical
//! convention: x right, y down, z forward. `T_world_camera` maps camera points to world.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels for an image of `width` × `height`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PinholeIntrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: u32,
    pub height: u32,
}

impl PinholeIntrinsics {
    /// Square pixels, principal point at the image centre, horizontal field of view `hfov_rad`.
    pub fn from_hfov(width: u32, height: u32, hfov_rad: f64) -> Self {
        let fx = f64::from(width) / 2.0 / (hfov_rad / 2.0).tan();
        Self {
            fx,
            fy: fx,
            cx: f64::from(width) / 2.0,
            cy: f64::from(height) / 2.0,
            width,
            height,
        }
    }

    /// Direction (not normalised, z = 1) in the camera frame through the centre of pixel (u, v).
    pub fn ray_camera(&self, u: u32, v: u32) -> Vector3<f64> {
        Vector3::new(
            (f64::from(u) + 0.5 - self.cx) / self.fx,
            (f64::from(v) + 0.5 - self.cy) / self.fy,
            1.0,
        )
    }

    /// Camera-frame point at depth `depth_m` (along the optical axis) through pixel (u, v).
    pub fn back_project(&self, u: u32, v: u32, depth_m: f64) -> Point3<f64> {
        Point3::from(self.ray_camera(u, v) * depth_m)
    }
}

/// `T_world_camera` for a camera `height_m` above the floor on a base at (x, y, yaw),
/// looking horizontally along the base's heading.
pub fn t_world_camera(x_m: f64, y_m: f64, yaw_rad: f64, height_m: f64) -> Isometry3<f64> {
    CameraMount::level(height_m).t_world_camera(x_m, y_m, yaw_rad)
}

/// Where the camera sits on the base: the static camera-to-base transform (the base
/// frame as REP 103's `base_link`: x forward, y left, z up, origin on the floor under
/// the rotation centre).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraMount {
    /// Optical centre ahead of the rotation centre.
    pub forward_m: f64,
    /// … to its left.
    pub left_m: f64,
    /// … above the floor.
    pub height_m: f64,
    /// Tilt of the optical axis below the horizontal (positive looks down).
    pub pitch_rad: f64,
    /// Pan of the optical axis from the base's heading (positive looks left).
    pub yaw_rad: f64,
}

impl CameraMount {
    /// A level camera on the rotation axis, `height_m` above the floor.
    pub fn level(height_m: f64) -> Self {
        Self {
            forward_m: 0.0,
            left_m: 0.0,
            height_m,
            pitch_rad: 0.0,
            yaw_rad: 0.0,
        }
    }

    /// `T_base_camera`: camera points (optical frame) to the base frame.
    pub fn t_base_camera(&self) -> Isometry3<f64> {
        // Optical axes expressed in a base frame that has x forward, y left, z up.
        let optical_in_base = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            0.0, 0.0, 1.0, //
            -1.0, 0.0, 0.0, //
            0.0, -1.0, 0.0,
        ));
        // Pan about the base's z, then tilt about the camera's left (base y): a positive
        // pitch turns forward (+x) toward down (−z).
        let pan = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw_rad);
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), self.pitch_rad);
        Isometry3::from_parts(
            Translation3::new(self.forward_m, self.left_m, self.height_m),
            pan * tilt * UnitQuaternion::from_rotation_matrix(&optical_in_base),
        )
    }

    /// `T_world_camera` for the base at (x, y, yaw) on the floor.
    pub fn t_world_camera(&self, x_m: f64, y_m: f64, yaw_rad: f64) -> Isometry3<f64> {
        let base = Isometry3::from_parts(
            Translation3::new(x_m, y_m, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad),
        );
        base * self.t_base_camera()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mounted_camera_sits_ahead_and_looks_down_by_its_pitch() {
        let mount = CameraMount {
            forward_m: 0.2,
            left_m: -0.05,
            height_m: 1.0,
            pitch_rad: 30f64.to_radians(),
            yaw_rad: 0.0,
        };
        // Base at (1, 2) facing +y: the camera is 0.2 m further along +y, 0.05 m to the
        // right (+x), 1 m up.
        let pose = mount.t_world_camera(1.0, 2.0, std::f64::consts::FRAC_PI_2);
        let centre = pose * Point3::origin();
        assert!(
            (centre - Point3::new(1.05, 2.2, 1.0)).norm() < 1e-9,
            "{centre}"
        );
        // Two metres along the optical axis: 2 cos 30° ahead, 2 sin 30° = 1 m lower.
        let ahead = pose * Point3::new(0.0, 0.0, 2.0);
        let expect = Point3::new(1.05, 2.2 + 2.0 * 30f64.to_radians().cos(), 0.0);
        assert!((ahead - expect).norm() < 1e-9, "{ahead}");
        // Image x still points to the camera's right, level.
        let right = pose * Point3::new(1.0, 0.0, 0.0);
        assert!(
            (right - Point3::new(2.05, 2.2, 1.0)).norm() < 1e-9,
            "{right}"
        );
        // A level mount on the axis is the plain function.
        let level = CameraMount::level(1.25).t_world_camera(1.0, 2.0, 0.3);
        assert!(
            (level.to_homogeneous() - t_world_camera(1.0, 2.0, 0.3, 1.25).to_homogeneous()).norm()
                < 1e-12
        );
    }

    #[test]
    fn optical_axis_points_along_heading() {
        let pose = t_world_camera(1.0, 2.0, std::f64::consts::FRAC_PI_2, 1.25);
        let ahead = pose * Point3::new(0.0, 0.0, 2.0);
        assert!(
            (ahead - Point3::new(1.0, 4.0, 1.25)).norm() < 1e-9,
            "{ahead}"
        );
        let below = pose * Point3::new(0.0, 1.0, 0.0);
        assert!(
            (below.z - 0.25).abs() < 1e-9,
            "image y points down: {below}"
        );
        let right = pose * Point3::new(1.0, 0.0, 0.0);
        assert!(
            (right - Point3::new(2.0, 2.0, 1.25)).norm() < 1e-9,
            "image x points right: {right}"
        );
    }

    #[test]
    fn centre_pixel_back_projects_on_axis() {
        let k = PinholeIntrinsics::from_hfov(320, 240, 90f64.to_radians());
        assert!((k.fx - 160.0).abs() < 1e-9);
        let p = k.back_project(160, 120, 3.0);
        assert!(p.x.abs() < 0.02 && p.y.abs() < 0.02 && (p.z - 3.0).abs() < 1e-12);
    }
}
