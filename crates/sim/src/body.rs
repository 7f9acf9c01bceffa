//! The agent's body: a 0.17 m-radius cylinder on the floor with GOAT-Bench's discrete
//! actions. `move_forward` advances 0.25 m in small sub-steps; on contact the body is
//! pushed out of the obstacle along the contact normal, which keeps the tangential part
//! of the motion (it slides along walls, like Habitat) and stops it dead only when
//! pushing out is impossible (a corner). [`AgentBody::drive`] moves it continuously
//! instead, at a commanded velocity over a time step, with the same sliding collision
//! (the robot-like simulator mode, docs/robot.md).

use std::f64::consts::PI;

use crate::mesh::{FootprintIndex, MeshGeometry};
use crate::scene::{OrientedBox, Scene};

/// Sub-step length: well below the radius, so the centre never enters a footprint.
const SUB_STEP_M: f64 = 0.05;
const PUSH_OUT_ITERATIONS: usize = 4;
/// Driving sub-steps move the centre at most this fraction of the radius (contact then
/// never starts deeper than that) …
const DRIVE_SUB_STEP_RADIUS_FRACTION: f64 = 0.25;
/// … and turn at most this much (the arc stays close to its chords).
const DRIVE_SUB_STEP_RAD: f64 = 0.05;

/// GOAT-Bench's action space (maps one to one onto the planner's `nav/action`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Action {
    MoveForward,
    TurnLeft,
    TurnRight,
    /// `subtask_stop`: the agent declares the current goal found here.
    Stop,
}

/// Body dimensions and action sizes.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyConfig {
    pub radius_m: f64,
    pub forward_step_m: f64,
    pub turn_step_rad: f64,
    /// Solids whose bottom is above this do not collide (a shelf over the robot's head).
    pub body_height_m: f64,
    /// Solids whose top is below this do not collide (a rug).
    pub max_step_height_m: f64,
}

impl Default for BodyConfig {
    fn default() -> Self {
        Self {
            radius_m: 0.17,
            forward_step_m: 0.25,
            turn_step_rad: 30f64.to_radians(),
            body_height_m: 1.5,
            max_step_height_m: 0.05,
        }
    }
}

impl BodyConfig {
    /// Whether a solid blocks the body.
    pub fn blocks(&self, shape: &OrientedBox) -> bool {
        shape.z_min_m() < self.body_height_m && shape.z_max_m() > self.max_step_height_m
    }
}

/// Position and heading on the floor.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AgentPose {
    pub x_m: f64,
    pub y_m: f64,
    /// Counter-clockwise from +x, kept in (−π, π].
    pub yaw_rad: f64,
}

/// Wraps an angle into (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a.rem_euclid(2.0 * PI);
    if a > PI {
        a -= 2.0 * PI;
    }
    a
}

/// What one action did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    pub pose: AgentPose,
    /// Distance actually travelled by the centre (0 for turns and stop).
    pub travelled_m: f64,
    /// Whether the body touched an obstacle during a move.
    pub collided: bool,
}

/// A velocity command in the body frame: forward speed and counter-clockwise turn rate.
/// Limits (speed, acceleration) are the caller's business: the body applies what it is
/// given.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BodyVelocity {
    pub linear_m_s: f64,
    pub angular_rad_s: f64,
}

/// What driving for one time step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveOutcome {
    pub pose: AgentPose,
    /// Distance actually travelled by the centre.
    pub travelled_m: f64,
    /// Heading change actually made (signed, radians).
    pub turned_rad: f64,
    /// Whether the body touched an obstacle.
    pub collided: bool,
}

/// Footprints the body collides with, and its configuration.
#[derive(Clone, Debug)]
pub struct AgentBody {
    config: BodyConfig,
    obstacles: Vec<OrientedBox>,
    /// Mesh triangles sliced to the body's height band (`MeshGeometry::footprints`).
    mesh_obstacles: FootprintIndex,
}

impl AgentBody {
    pub fn new(scene: &Scene, config: BodyConfig) -> Self {
        Self::with_meshes(scene, &MeshGeometry::new(scene), config)
    }

    /// `new` with the scene's meshes already prepared (the simulator shares the
    /// renderer's).
    pub fn with_meshes(scene: &Scene, meshes: &MeshGeometry, config: BodyConfig) -> Self {
        let obstacles = scene
            .walls
            .iter()
            .map(|w| w.shape)
            .chain(
                scene
                    .objects
                    .iter()
                    .filter(|o| o.mesh.is_none())
                    .map(|o| o.shape),
            )
            .filter(|s| config.blocks(s))
            .collect();
        let mesh_obstacles = FootprintIndex::new(meshes.footprints(&config), config.radius_m);
        Self {
            config,
            obstacles,
            mesh_obstacles,
        }
    }

    pub fn config(&self) -> &BodyConfig {
        &self.config
    }

    /// Whether the body fits at `p` (no obstacle footprint within the radius).
    pub fn fits(&self, p: [f64; 2]) -> bool {
        self.deepest_contact(p).is_none()
    }

    /// The most penetrating contact at `p`: (penetration depth, outward unit normal).
    fn deepest_contact(&self, p: [f64; 2]) -> Option<(f64, [f64; 2])> {
        let r = self.config.radius_m;
        let mut deepest: Option<(f64, [f64; 2])> = None;
        for b in &self.obstacles {
            let (s, c) = b.yaw_rad.sin_cos();
            let dx = p[0] - b.centre_m[0];
            let dy = p[1] - b.centre_m[1];
            let lx = c * dx + s * dy;
            let ly = -s * dx + c * dy;
            let [hx, hy, _] = b.half_extents_m;
            if lx.abs() > hx + r || ly.abs() > hy + r {
                continue;
            }
            let qx = lx.clamp(-hx, hx);
            let qy = ly.clamp(-hy, hy);
            let (ex, ey) = (lx - qx, ly - qy);
            let dist = ex.hypot(ey);
            let (depth, local_normal) = if dist > 1e-12 {
                (r - dist, [ex / dist, ey / dist])
            } else {
                // Centre inside the footprint: leave through the nearest side.
                let (px, py) = (hx - lx.abs(), hy - ly.abs());
                if px < py {
                    (r + px, [lx.signum(), 0.0])
                } else {
                    (r + py, [0.0, ly.signum()])
                }
            };
            if depth <= 0.0 {
                continue;
            }
            let normal = [
                c * local_normal[0] - s * local_normal[1],
                s * local_normal[0] + c * local_normal[1],
            ];
            if deepest.is_none_or(|(d, _)| depth > d) {
                deepest = Some((depth, normal));
            }
        }
        for footprint in self.mesh_obstacles.near(p) {
            if let Some((depth, normal)) = footprint.contact(p, r)
                && deepest.is_none_or(|(d, _)| depth > d)
            {
                deepest = Some((depth, normal));
            }
        }
        deepest
    }

    /// Applies one action.
    pub fn step(&self, pose: AgentPose, action: Action) -> StepOutcome {
        match action {
            Action::TurnLeft => StepOutcome {
                pose: AgentPose {
                    yaw_rad: wrap_angle(pose.yaw_rad + self.config.turn_step_rad),
                    ..pose
                },
                travelled_m: 0.0,
                collided: false,
            },
            Action::TurnRight => StepOutcome {
                pose: AgentPose {
                    yaw_rad: wrap_angle(pose.yaw_rad - self.config.turn_step_rad),
                    ..pose
                },
                travelled_m: 0.0,
                collided: false,
            },
            Action::Stop => StepOutcome {
                pose,
                travelled_m: 0.0,
                collided: false,
            },
            Action::MoveForward => {
                let (s, c) = pose.yaw_rad.sin_cos();
                let d = self.config.forward_step_m;
                let (p, travelled_m, collided) = self.slide([pose.x_m, pose.y_m], [c * d, s * d]);
                StepOutcome {
                    pose: AgentPose {
                        x_m: p[0],
                        y_m: p[1],
                        ..pose
                    },
                    travelled_m,
                    collided,
                }
            }
        }
    }

    /// Drives at `velocity` for `dt_s` seconds from `pose`: midpoint integration over
    /// sub-steps no longer than a quarter of the radius and 0.05 rad, each sliding along
    /// obstacles like a discrete move. A non-finite velocity or time step does nothing.
    pub fn drive(&self, pose: AgentPose, velocity: BodyVelocity, dt_s: f64) -> DriveOutcome {
        let BodyVelocity {
            linear_m_s: v,
            angular_rad_s: w,
        } = velocity;
        let still = DriveOutcome {
            pose,
            travelled_m: 0.0,
            turned_rad: 0.0,
            collided: false,
        };
        if !(v.is_finite() && w.is_finite() && dt_s.is_finite()) || dt_s <= 0.0 {
            return still;
        }
        let max_step_m = self.config.radius_m * DRIVE_SUB_STEP_RADIUS_FRACTION;
        let n = ((v.abs() * dt_s / max_step_m).max(w.abs() * dt_s / DRIVE_SUB_STEP_RAD))
            .ceil()
            .clamp(1.0, 1e6) as usize;
        let h = dt_s / n as f64;
        let mut out = still;
        let mut yaw = pose.yaw_rad;
        for _ in 0..n {
            let heading = yaw + 0.5 * w * h;
            let (s, c) = heading.sin_cos();
            let d = v * h;
            let (p, travelled, collided) = self.slide([out.pose.x_m, out.pose.y_m], [c * d, s * d]);
            yaw += w * h;
            out.pose.x_m = p[0];
            out.pose.y_m = p[1];
            out.travelled_m += travelled;
            out.turned_rad += w * h;
            out.collided |= collided;
        }
        out.pose.yaw_rad = wrap_angle(yaw);
        out
    }

    /// Moves the centre by `delta`, sliding along obstacles. Returns the end point, the
    /// distance travelled and whether there was contact.
    pub fn slide(&self, start: [f64; 2], delta: [f64; 2]) -> ([f64; 2], f64, bool) {
        let length = delta[0].hypot(delta[1]);
        let n = ((length / SUB_STEP_M).ceil() as usize).max(1);
        let step = [delta[0] / n as f64, delta[1] / n as f64];
        let mut p = start;
        let mut travelled = 0.0;
        let mut collided = false;
        for _ in 0..n {
            let mut candidate = [p[0] + step[0], p[1] + step[1]];
            let mut ok = false;
            for _ in 0..PUSH_OUT_ITERATIONS {
                match self.deepest_contact(candidate) {
                    None => {
                        ok = true;
                        break;
                    }
                    Some((depth, normal)) => {
                        collided = true;
                        candidate = [
                            candidate[0] + normal[0] * (depth + 1e-9),
                            candidate[1] + normal[1] * (depth + 1e-9),
                        ];
                    }
                }
            }
            if !ok {
                ok = self.fits(candidate);
            }
            if !ok {
                break;
            }
            let moved = (candidate[0] - p[0]).hypot(candidate[1] - p[1]);
            if moved < 1e-9 {
                break;
            }
            travelled += moved;
            p = candidate;
        }
        (p, travelled, collided)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Room, SCENE_FORMAT_VERSION, Wall};

    /// A 4 m × 4 m room, walls 0.1 m thick centred on x = 0, x = 4, y = 0, y = 4.
    fn room() -> Scene {
        let wall = |x: f64, y: f64, sx: f64, sy: f64| Wall {
            shape: OrientedBox::resting(x, y, 0.0, [sx, sy, 2.5], 0.0),
            colour: "white".into(),
        };
        Scene {
            format_version: SCENE_FORMAT_VERSION,
            scene_id: "room".into(),
            source: "test".into(),
            wall_height_m: 2.5,
            rooms: vec![Room {
                name: "room".into(),
                kind: "bedroom".into(),
                min_m: [0.0, 0.0],
                max_m: [4.0, 4.0],
                floor_colour: "beige".into(),
            }],
            walls: vec![
                wall(2.0, 0.0, 4.1, 0.1),
                wall(2.0, 4.0, 4.1, 0.1),
                wall(0.0, 2.0, 0.1, 4.1),
                wall(4.0, 2.0, 0.1, 4.1),
            ],
            doors: vec![],
            objects: vec![],
            structure_meshes: vec![],
        }
    }

    #[test]
    fn free_move_and_turns() {
        let body = AgentBody::new(&room(), BodyConfig::default());
        let start = AgentPose {
            x_m: 2.0,
            y_m: 2.0,
            yaw_rad: 0.0,
        };
        let out = body.step(start, Action::MoveForward);
        assert!((out.pose.x_m - 2.25).abs() < 1e-12 && !out.collided);
        assert!((out.travelled_m - 0.25).abs() < 1e-12);
        let left = body.step(start, Action::TurnLeft);
        assert!((left.pose.yaw_rad - 30f64.to_radians()).abs() < 1e-12);
        let mut pose = start;
        for _ in 0..12 {
            pose = body.step(pose, Action::TurnRight).pose;
        }
        assert!(pose.yaw_rad.abs() < 1e-9, "{}", pose.yaw_rad);
    }

    #[test]
    fn head_on_into_a_wall_stops_at_the_radius() {
        let body = AgentBody::new(&room(), BodyConfig::default());
        // Wall face at x = 3.95; body centre can reach 3.95 − 0.17 = 3.78.
        let mut pose = AgentPose {
            x_m: 3.6,
            y_m: 2.0,
            yaw_rad: 0.0,
        };
        let first = body.step(pose, Action::MoveForward);
        assert!(first.collided);
        assert!((first.pose.x_m - 3.78).abs() < 1e-6, "{}", first.pose.x_m);
        assert!(
            (first.travelled_m - 0.18).abs() < 1e-6,
            "{}",
            first.travelled_m
        );
        pose = first.pose;
        let again = body.step(pose, Action::MoveForward);
        assert!(
            again.travelled_m < 1e-6,
            "pressed against the wall it cannot move: {}",
            again.travelled_m
        );
        assert!((again.pose.x_m - 3.78).abs() < 1e-6);
    }

    #[test]
    fn oblique_move_slides_along_the_wall() {
        let body = AgentBody::new(&room(), BodyConfig::default());
        // Touching the east wall, heading 45° into it: the normal part is removed, the
        // tangential part (0.25 · sin 45°) remains.
        let pose = AgentPose {
            x_m: 3.78,
            y_m: 2.0,
            yaw_rad: 45f64.to_radians(),
        };
        let out = body.step(pose, Action::MoveForward);
        assert!(out.collided);
        assert!((out.pose.x_m - 3.78).abs() < 1e-6, "{}", out.pose.x_m);
        let expected = 0.25 * 45f64.to_radians().sin();
        assert!(
            (out.pose.y_m - 2.0 - expected).abs() < 1e-6,
            "{}",
            out.pose.y_m
        );
        assert!((out.travelled_m - expected).abs() < 1e-6);
    }

    fn drive_for(
        body: &AgentBody,
        mut pose: AgentPose,
        v: BodyVelocity,
        t_s: f64,
    ) -> (AgentPose, f64, bool) {
        let (mut travelled, mut collided) = (0.0, false);
        let dt = 0.02;
        for _ in 0..(t_s / dt).round() as usize {
            let out = body.drive(pose, v, dt);
            pose = out.pose;
            travelled += out.travelled_m;
            collided |= out.collided;
        }
        (pose, travelled, collided)
    }

    #[test]
    fn driving_straight_covers_v_times_t_and_turning_integrates_the_rate() {
        let body = AgentBody::new(&room(), BodyConfig::default());
        let start = AgentPose {
            x_m: 1.0,
            y_m: 2.0,
            yaw_rad: 0.0,
        };
        let forward = BodyVelocity {
            linear_m_s: 0.5,
            angular_rad_s: 0.0,
        };
        let (pose, travelled, collided) = drive_for(&body, start, forward, 4.0);
        assert!(!collided);
        assert!(
            (pose.x_m - 3.0).abs() < 1e-9 && (pose.y_m - 2.0).abs() < 1e-9,
            "{pose:?}"
        );
        assert!((travelled - 2.0).abs() < 1e-9, "{travelled}");
        // One large step equals many small ones (sub-stepping), and a half circle of
        // radius v/ω = 0.5 m ends 1 m to the left, heading back.
        let arc = BodyVelocity {
            linear_m_s: 0.5,
            angular_rad_s: 1.0,
        };
        let one = body.drive(start, arc, std::f64::consts::PI);
        let (many, _, _) = drive_for(&body, start, arc, std::f64::consts::PI);
        assert!(
            (one.pose.x_m - 1.0).abs() < 1e-3 && (one.pose.y_m - 3.0).abs() < 1e-3,
            "{one:?}"
        );
        assert!((one.pose.yaw_rad.abs() - std::f64::consts::PI).abs() < 1e-9);
        assert!((many.x_m - one.pose.x_m).abs() < 1e-3 && (many.y_m - one.pose.y_m).abs() < 1e-3);
        // Bad input does nothing.
        let nan = BodyVelocity {
            linear_m_s: f64::NAN,
            angular_rad_s: 0.0,
        };
        assert_eq!(body.drive(start, nan, 0.1).pose, start);
        assert_eq!(body.drive(start, forward, -1.0).pose, start);
    }

    #[test]
    fn driving_into_a_wall_stops_at_it_and_slides_along_it() {
        let body = AgentBody::new(&room(), BodyConfig::default());
        let head_on = AgentPose {
            x_m: 3.0,
            y_m: 2.0,
            yaw_rad: 0.0,
        };
        let v = BodyVelocity {
            linear_m_s: 0.5,
            angular_rad_s: 0.0,
        };
        let (pose, travelled, collided) = drive_for(&body, head_on, v, 4.0);
        assert!(collided);
        assert!((pose.x_m - 3.78).abs() < 1e-6, "{pose:?}");
        assert!((travelled - 0.78).abs() < 1e-6, "{travelled}");
        // 45° into the east wall: it keeps the tangential part, v · sin 45° · t.
        let oblique = AgentPose {
            x_m: 3.78,
            y_m: 1.0,
            yaw_rad: 45f64.to_radians(),
        };
        let (pose, travelled, collided) = drive_for(&body, oblique, v, 2.0);
        assert!(collided);
        assert!((pose.x_m - 3.78).abs() < 1e-6, "{pose:?}");
        let expected = 0.5 * 45f64.to_radians().sin() * 2.0;
        assert!((pose.y_m - 1.0 - expected).abs() < 1e-6, "{pose:?}");
        assert!((travelled - expected).abs() < 1e-6);
        assert!(body.fits([pose.x_m, pose.y_m]));
    }

    #[test]
    fn corner_stops_the_body() {
        let body = AgentBody::new(&room(), BodyConfig::default());
        let pose = AgentPose {
            x_m: 3.78,
            y_m: 3.78,
            yaw_rad: 45f64.to_radians(),
        };
        let out = body.step(pose, Action::MoveForward);
        assert!(out.travelled_m < 1e-6);
        assert!(body.fits([out.pose.x_m, out.pose.y_m]));
    }
}
