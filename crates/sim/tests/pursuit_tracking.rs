//! The controller's regulated pure pursuit (`cgfm_core::pursuit`, docs/robot.md) driving
//! the simulated body (`AgentBody::drive`, with its collision) along an L-shaped route in
//! a walled room: commands at the controller's 20 Hz, the body integrated at 50 Hz, the
//! pose read back at 15 Hz as the camera's odometry comes. Cross-track error is measured
//! on the true pose against the route.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

use cgfm_core::planner::BasePose;
use cgfm_core::pursuit::{PursuitConfig, PursuitMode, Twist, project_on_path, pursue};
use cgfm_sim::body::{AgentBody, AgentPose, BodyConfig, BodyVelocity};
use cgfm_sim::noise::{DriftingOdometry, OdometryNoiseConfig};
use cgfm_sim::scene::{OrientedBox, Room, SCENE_FORMAT_VERSION, Scene, Wall};

/// An 8 m × 6 m room.
fn room() -> Scene {
    let wall = |x: f64, y: f64, sx: f64, sy: f64| Wall {
        shape: OrientedBox::resting(x, y, 0.0, [sx, sy, 2.5], 0.0),
        colour: "white".into(),
    };
    Scene {
        format_version: SCENE_FORMAT_VERSION,
        scene_id: "tracking-room".into(),
        source: "test".into(),
        wall_height_m: 2.5,
        rooms: vec![Room {
            name: "room".into(),
            kind: "living room".into(),
            min_m: [0.0, 0.0],
            max_m: [8.0, 6.0],
            floor_colour: "beige".into(),
        }],
        walls: vec![
            wall(4.0, 0.0, 8.1, 0.1),
            wall(4.0, 6.0, 8.1, 0.1),
            wall(0.0, 3.0, 0.1, 6.1),
            wall(8.0, 3.0, 0.1, 6.1),
        ],
        doors: vec![],
        objects: vec![],
        structure_meshes: vec![],
    }
}

/// The L: 5 m east, a right-angle left turn, 4 m north.
const ROUTE: [(f64, f64); 3] = [(1.0, 1.0), (6.0, 1.0), (6.0, 5.0)];

const CONTROL_HZ: f64 = 20.0;
const PHYSICS_HZ: f64 = 50.0;
const ODOMETRY_HZ: f64 = 15.0;

struct Run {
    errors: Vec<f64>,
    arrived_s: Option<f64>,
    collided: bool,
}

impl Run {
    fn max(&self) -> f64 {
        self.errors.iter().copied().fold(0.0, f64::max)
    }
    fn rms(&self) -> f64 {
        (self.errors.iter().map(|e| e * e).sum::<f64>() / self.errors.len() as f64).sqrt()
    }
}

/// Drives the route on a shared clock of 1 ms ticks: physics every 20 ms, odometry
/// sampled every 66.7 ms, a command computed every 50 ms from the newest odometry.
fn drive(noise: OdometryNoiseConfig) -> Run {
    let body = AgentBody::new(&room(), BodyConfig::default());
    let config = PursuitConfig::default();
    let mut pose = AgentPose {
        x_m: ROUTE[0].0,
        y_m: ROUTE[0].1,
        yaw_rad: 0.0,
    };
    let mut odometry = DriftingOdometry::new(noise, pose);
    let mut sampled = odometry.reported();
    let mut command = Twist::ZERO;
    let mut run = Run {
        errors: Vec::new(),
        arrived_s: None,
        collided: false,
    };
    let every = |hz: f64| (1000.0 / hz).round() as u64;
    for ms in 0..60_000u64 {
        if ms % every(ODOMETRY_HZ) == 0 {
            sampled = odometry.reported();
        }
        if ms % every(CONTROL_HZ) == 0 {
            let seen = BasePose {
                x_m: sampled.x_m,
                y_m: sampled.y_m,
                yaw_rad: sampled.yaw_rad,
            };
            let (twist, mode) = pursue(&config, seen, &ROUTE, None, command, 1.0 / CONTROL_HZ);
            if mode == PursuitMode::Arrived {
                run.arrived_s = Some(ms as f64 / 1000.0);
                return run;
            }
            command = twist;
        }
        if ms % every(PHYSICS_HZ) == 0 {
            let velocity = BodyVelocity {
                linear_m_s: command.linear_m_s,
                angular_rad_s: command.angular_rad_s,
            };
            let before = pose;
            let out = body.drive(pose, velocity, 1.0 / PHYSICS_HZ);
            odometry.update(before, &out);
            pose = out.pose;
            run.collided |= out.collided;
            let p = project_on_path(&ROUTE, pose.x_m, pose.y_m).expect("a route");
            run.errors.push(p.cross_track_m);
        }
    }
    run
}

#[test]
fn pure_pursuit_tracks_an_l_route_through_the_simulated_body() {
    let run = drive(OdometryNoiseConfig::default());
    let arrived = run.arrived_s.expect("the end of the route is reached");
    let (max, rms) = (run.max(), run.rms());
    println!(
        "L route (5 m + 4 m) through the body: arrived after {arrived:.1} s, cross-track max {max:.3} m, RMS {rms:.3} m"
    );
    assert!(!run.collided, "the route keeps 1 m from every wall");
    // 9 m at up to 0.5 m/s with a slow-down into the corner and the end.
    assert!(arrived < 30.0, "{arrived} s");
    // Pure pursuit cuts the corner by about the lookahead's sagitta; the 15 Hz odometry
    // adds up to 67 ms of lag.
    assert!(max < 0.2, "max cross-track error {max:.3} m");
    assert!(rms < 0.06, "RMS cross-track error {rms:.3} m");
}

#[test]
fn with_odometry_drift_the_true_path_strays_but_stays_near() {
    let noisy = OdometryNoiseConfig {
        translation_sigma_per_m: 0.02,
        rotation_sigma_per_rad: 0.02,
        heading_sigma_per_m: 0.01,
        seed: 5,
    };
    let run = drive(noisy);
    let again = drive(noisy);
    assert_eq!(run.errors, again.errors, "seeded: the same run twice");
    assert!(
        run.arrived_s.is_some(),
        "arrives by its own (drifting) reckoning"
    );
    let (max, rms) = (run.max(), run.rms());
    println!(
        "with odometry drift (2 cm/√m, 0.02 rad/√rad, 0.01 rad/√m): cross-track max {max:.3} m, RMS {rms:.3} m"
    );
    assert!(max < 0.5, "max cross-track error {max:.3} m");
}
