//! [`ControllerStage`]: continuous base control (docs/robot.md, controller).
//!
//! In: `nav/path`, `sensor/odometry`, `sensor/rgbd` (depth only), `control/estop`,
//! `task/status`. Out: `control/cmd_vel`, once per tick (20 Hz by default). It follows the
//! planner's route with [`cgfm_core::pursuit::pursue`] and turns in place for reasoning's
//! turn orders. Safety comes first, in this order: zero velocity while an e-stop is
//! engaged, while odometry or the route is older than `max_input_age` (ages count from
//! reception, to the tick), and no forward motion while the newest depth shows an
//! obstacle inside the stopping distance (turning in place stays allowed, so the robot
//! can turn away). With `require_goal` the base only moves while an operator goal is
//! active.

use std::collections::BTreeMap;
use std::time::Duration;

use cgfm_core::camera::PinholeIntrinsics;
use cgfm_core::planner::{BasePose, wrap_angle};
use cgfm_core::pursuit::{
    ClearanceConfig, PursuitConfig, PursuitMode, Twist, approach, depth_clearance_m, pursue,
};
use cgfm_stage::{Input, Outbox, Stage, StageError};
use cgfm_wire::Channel;
use cgfm_wire::control::{CMD_VEL, ControlMode, ESTOP, EStop, VelocityCommand};
use cgfm_wire::nav::{PATH, RoutePath};
use cgfm_wire::sensor::{ODOMETRY, Odometry, RGBD};
use cgfm_wire::task::{GoalState, GoalStatus, STATUS as GOAL_STATUS};

use crate::frames::decode_input;

/// One turn order of reasoning (GOAT's 30° turn).
const TURN_STEP_RAD: f64 = std::f64::consts::PI / 6.0;
/// A turn order is done this close to its target heading.
const TURN_TOLERANCE_RAD: f64 = 0.05;

/// How the controller runs.
#[derive(Clone, Debug)]
pub struct ControllerStageConfig {
    pub pursuit: PursuitConfig,
    pub clearance: ClearanceConfig,
    /// Odometry or a route older than this stops the base.
    pub max_input_age: Duration,
    /// A depth frame older than this is not used for the obstacle check.
    pub max_depth_age: Duration,
    /// Move only while an operator goal is active (`task/status`).
    pub require_goal: bool,
}

impl Default for ControllerStageConfig {
    fn default() -> Self {
        Self {
            pursuit: PursuitConfig::default(),
            clearance: ClearanceConfig::default(),
            max_input_age: Duration::from_millis(500),
            max_depth_age: Duration::from_millis(500),
            require_goal: true,
        }
    }
}

/// The controller stage.
pub struct ControllerStage {
    config: ControllerStageConfig,
    /// Time of the last tick; inputs are stamped with it on reception.
    now: Duration,
    last_tick: Option<Duration>,
    odometry: Option<(Odometry, Duration)>,
    path: Option<(RoutePath, Duration)>,
    clearance: Option<(Option<f64>, Duration)>,
    /// Engaged state per e-stop source.
    estops: BTreeMap<String, bool>,
    /// The operator goal being pursued, if any.
    active_goal: Option<u64>,
    /// Target heading of the turn order of frame `.0`.
    turn: Option<(u64, f64)>,
    last: Twist,
    seq: u64,
    stops: BTreeMap<&'static str, u64>,
}

impl ControllerStage {
    pub fn new(config: ControllerStageConfig) -> Result<Self, String> {
        config.pursuit.validate()?;
        Ok(Self {
            config,
            now: Duration::ZERO,
            last_tick: None,
            odometry: None,
            path: None,
            clearance: None,
            estops: BTreeMap::new(),
            active_goal: None,
            turn: None,
            last: Twist::ZERO,
            seq: 0,
            stops: BTreeMap::new(),
        })
    }

    fn estopped(&self) -> bool {
        self.estops.values().any(|engaged| *engaged)
    }

    fn fresh<T>(&self, input: &Option<(T, Duration)>, max_age: Duration) -> bool {
        input
            .as_ref()
            .is_some_and(|(_, at)| self.now.saturating_sub(*at) <= max_age)
    }

    /// The command for this tick and why.
    fn command(&mut self, dt_s: f64) -> (Twist, ControlMode) {
        if self.estopped() {
            return (Twist::ZERO, ControlMode::EStop);
        }
        let Some((odometry, _)) = self
            .odometry
            .filter(|_| self.fresh(&self.odometry, self.config.max_input_age))
        else {
            return (Twist::ZERO, ControlMode::StaleOdometry);
        };
        if self.config.require_goal && self.active_goal.is_none() {
            return (Twist::ZERO, ControlMode::Idle);
        }
        if !self.fresh(&self.path, self.config.max_input_age) {
            return (Twist::ZERO, ControlMode::StaleRoute);
        }
        let Some((path, _)) = &self.path else {
            return (Twist::ZERO, ControlMode::StaleRoute);
        };
        let pose = BasePose {
            x_m: odometry.x_m,
            y_m: odometry.y_m,
            yaw_rad: odometry.yaw_rad,
        };
        if path.turn != 0 && self.turn.is_none_or(|(frame, _)| frame != path.frame_seq) {
            // Each turn order turns 30° from where the robot is now.
            let target = wrap_angle(pose.yaw_rad + f64::from(path.turn.signum()) * TURN_STEP_RAD);
            self.turn = Some((path.frame_seq, target));
        }
        let clearance = self
            .clearance
            .filter(|_| self.fresh(&self.clearance, self.config.max_depth_age))
            .and_then(|(c, _)| c);
        let pursuit = &self.config.pursuit;
        let max_dw = pursuit.max_angular_accel_rad_s2 * dt_s;
        let max_dv = pursuit.max_linear_accel_m_s2 * dt_s;
        let (mut twist, mode) = match self.turn {
            Some((frame, target)) if path.waypoints_m.is_empty() && frame == path.frame_seq => {
                let error = wrap_angle(target - pose.yaw_rad);
                let w = if error.abs() <= TURN_TOLERANCE_RAD {
                    0.0
                } else {
                    // Slow down into the target: ω ≤ √(2 α |error|).
                    let brake = (2.0 * pursuit.max_angular_accel_rad_s2 * error.abs()).sqrt();
                    pursuit.rotate_speed_rad_s.min(brake).copysign(error)
                };
                let twist = Twist {
                    linear_m_s: approach(self.last.linear_m_s, 0.0, max_dv),
                    angular_rad_s: approach(self.last.angular_rad_s, w, max_dw),
                };
                let mode = if w == 0.0 {
                    ControlMode::Idle
                } else {
                    ControlMode::Rotating
                };
                (twist, mode)
            }
            _ => {
                let waypoints: Vec<(f64, f64)> =
                    path.waypoints_m.iter().map(|p| (p[0], p[1])).collect();
                let (twist, mode) = pursue(pursuit, pose, &waypoints, clearance, self.last, dt_s);
                let mode = match mode {
                    PursuitMode::Tracking => ControlMode::Tracking,
                    PursuitMode::Rotating => ControlMode::Rotating,
                    PursuitMode::Arrived => ControlMode::Idle,
                };
                (twist, mode)
            }
        };
        if twist.linear_m_s > 0.0
            && clearance.is_some_and(|c| c < pursuit.stopping_distance_m(twist.linear_m_s))
        {
            twist.linear_m_s = 0.0;
            return (twist, ControlMode::Obstacle);
        }
        (twist, mode)
    }

    fn on_depth(&mut self, frame: &cgfm_wire::sensor::RgbdFrame) {
        let header = &frame.header;
        let clearance = match (frame.validate(), header.t_world_camera()) {
            (Ok(()), Ok(pose)) => {
                let k: PinholeIntrinsics = header.pinhole_intrinsics();
                depth_clearance_m(&self.config.clearance, frame.depth_used_m(), &k, &pose)
            }
            // An unusable frame tells nothing: the last clearance ages out instead.
            _ => return,
        };
        self.clearance = Some((clearance, self.now));
    }
}

fn mode_name(mode: ControlMode) -> &'static str {
    match mode {
        ControlMode::Tracking => "tracking",
        ControlMode::Rotating => "rotating",
        ControlMode::Idle => "idle",
        ControlMode::EStop => "stops_estop",
        ControlMode::StaleOdometry => "stops_stale_odometry",
        ControlMode::StaleRoute => "stops_stale_route",
        ControlMode::Obstacle => "stops_obstacle",
    }
}

impl Stage for ControllerStage {
    fn inputs(&self) -> Vec<Channel> {
        vec![ESTOP, ODOMETRY, PATH, GOAL_STATUS, RGBD]
    }

    fn outputs(&self) -> Vec<Channel> {
        vec![CMD_VEL]
    }

    fn gauges(&self) -> Vec<(&'static str, f64)> {
        let mut gauges = vec![
            ("linear_m_s", self.last.linear_m_s),
            ("angular_rad_s", self.last.angular_rad_s),
            ("estop", f64::from(u8::from(self.estopped()))),
        ];
        gauges.extend(self.stops.iter().map(|(k, v)| (*k, *v as f64)));
        gauges
    }

    fn handle(&mut self, input: Input<'_>, out: &mut dyn Outbox) -> Result<(), StageError> {
        match input {
            Input::Frame(frame) => self.on_depth(frame),
            Input::Grid(_) => {}
            Input::Message { channel, bytes } if channel == ESTOP => {
                let estop = decode_input::<EStop>(ESTOP, bytes)?;
                let engaged = estop.engaged;
                self.estops.insert(estop.source, engaged);
                if engaged {
                    // Within this very wake-up, not at the next tick.
                    self.last = Twist::ZERO;
                    self.publish(Twist::ZERO, ControlMode::EStop, out)?;
                }
            }
            Input::Message { channel, bytes } if channel == ODOMETRY => {
                let odometry = decode_input::<Odometry>(ODOMETRY, bytes)?;
                if ![odometry.x_m, odometry.y_m, odometry.yaw_rad]
                    .iter()
                    .all(|v| v.is_finite())
                {
                    return Err(StageError::bad_input(ODOMETRY.name, "pose is not finite"));
                }
                self.odometry = Some((odometry, self.now));
            }
            Input::Message { channel, bytes } if channel == PATH => {
                let path = decode_input::<RoutePath>(PATH, bytes)?;
                if !path.waypoints_m.iter().flatten().all(|v| v.is_finite()) {
                    return Err(StageError::bad_input(PATH.name, "a waypoint is not finite"));
                }
                self.path = Some((path, self.now));
            }
            Input::Message { channel, bytes } if channel == GOAL_STATUS => {
                let status = decode_input::<GoalStatus>(GOAL_STATUS, bytes)?;
                match status.state {
                    GoalState::Active => self.active_goal = Some(status.goal_id),
                    state if state.is_terminal() && self.active_goal == Some(status.goal_id) => {
                        self.active_goal = None;
                    }
                    _ => {}
                }
            }
            Input::Message { .. } => {}
        }
        Ok(())
    }

    fn tick(&mut self, now: Duration, out: &mut dyn Outbox) -> Result<(), StageError> {
        let dt_s = self
            .last_tick
            .map_or(0.05, |last| now.saturating_sub(last).as_secs_f64())
            .clamp(1e-3, 0.2);
        self.now = now;
        self.last_tick = Some(now);
        let (twist, mode) = self.command(dt_s);
        self.last = twist;
        self.publish(twist, mode, out)
    }
}

impl ControllerStage {
    fn publish(
        &mut self,
        twist: Twist,
        mode: ControlMode,
        out: &mut dyn Outbox,
    ) -> Result<(), StageError> {
        self.seq += 1;
        *self.stops.entry(mode_name(mode)).or_default() += 1;
        out.message(&VelocityCommand {
            seq: self.seq,
            stamp_ns: cgfm_stage::monotonic_now_ns(),
            linear_m_s: twist.linear_m_s,
            angular_rad_s: twist.angular_rad_s,
            mode,
        })
    }
}

#[cfg(test)]
mod tests {
    use cgfm_wire::task::GoalStatus;

    use super::*;
    use crate::recorder::Recorder;

    const PERIOD: Duration = Duration::from_millis(50);

    fn message<M: cgfm_wire::Message>(m: &M) -> Vec<u8> {
        cgfm_wire::encode(m).unwrap()
    }

    /// A controller with an active goal, a fresh pose at the origin and a straight route.
    fn driving() -> (ControllerStage, Recorder, Duration) {
        let mut stage = ControllerStage::new(ControllerStageConfig::default()).unwrap();
        let mut out = Recorder::default();
        let mut now = Duration::ZERO;
        let status = GoalStatus {
            state: GoalState::Active,
            goal_id: 1,
            subtask_index: 0,
            detail: String::new(),
        };
        let input = message(&status);
        stage
            .handle(
                Input::Message {
                    channel: GOAL_STATUS,
                    bytes: &input,
                },
                &mut out,
            )
            .unwrap();
        for _ in 0..20 {
            now += PERIOD;
            feed_pose(&mut stage, &mut out);
            feed_path(&mut stage, &mut out);
            stage.tick(now, &mut out).unwrap();
        }
        (stage, out, now)
    }

    fn feed_pose(stage: &mut ControllerStage, out: &mut Recorder) {
        let odometry = Odometry {
            frame_seq: 1,
            subtask_index: 0,
            x_m: 0.0,
            y_m: 0.0,
            yaw_rad: 0.0,
        };
        let bytes = message(&odometry);
        stage
            .handle(
                Input::Message {
                    channel: ODOMETRY,
                    bytes: &bytes,
                },
                out,
            )
            .unwrap();
    }

    fn feed_path(stage: &mut ControllerStage, out: &mut Recorder) {
        let path = RoutePath {
            waypoints_m: vec![[0.0, 0.0], [5.0, 0.0]],
            route_id: 1,
            frame_seq: 1,
            turn: 0,
        };
        let bytes = message(&path);
        stage
            .handle(
                Input::Message {
                    channel: PATH,
                    bytes: &bytes,
                },
                out,
            )
            .unwrap();
    }

    fn last_command(out: &Recorder) -> VelocityCommand {
        *out.decoded::<VelocityCommand>().last().unwrap()
    }

    #[test]
    fn drives_along_a_fresh_route_at_the_control_rate() {
        let (_, out, _) = driving();
        let commands = out.decoded::<VelocityCommand>();
        assert_eq!(commands.len(), 20, "one command per tick");
        let last = commands[19];
        assert_eq!(last.mode, ControlMode::Tracking);
        assert!(last.linear_m_s > 0.3, "{last:?}");
    }

    #[test]
    fn an_estop_stops_the_base_at_once_and_holds_until_released() {
        let (mut stage, mut out, mut now) = driving();
        let before = out.decoded::<VelocityCommand>().len();
        let engage = message(&EStop {
            source: "operator".into(),
            engaged: true,
        });
        stage
            .handle(
                Input::Message {
                    channel: ESTOP,
                    bytes: &engage,
                },
                &mut out,
            )
            .unwrap();
        // Zero on the e-stop's own wake-up, before the next control period.
        let commands = out.decoded::<VelocityCommand>();
        assert_eq!(commands.len(), before + 1);
        assert_eq!(
            (commands[before].linear_m_s, commands[before].mode),
            (0.0, ControlMode::EStop)
        );
        for _ in 0..5 {
            now += PERIOD;
            feed_pose(&mut stage, &mut out);
            feed_path(&mut stage, &mut out);
            stage.tick(now, &mut out).unwrap();
            let c = last_command(&out);
            assert_eq!(
                (c.linear_m_s, c.angular_rad_s, c.mode),
                (0.0, 0.0, ControlMode::EStop)
            );
        }
        let release = message(&EStop {
            source: "operator".into(),
            engaged: false,
        });
        stage
            .handle(
                Input::Message {
                    channel: ESTOP,
                    bytes: &release,
                },
                &mut out,
            )
            .unwrap();
        now += PERIOD;
        stage.tick(now, &mut out).unwrap();
        assert_eq!(last_command(&out).mode, ControlMode::Tracking);
    }

    #[test]
    fn stale_odometry_or_route_gives_zero_velocity() {
        let (mut stage, mut out, mut now) = driving();
        // Route stays fresh, odometry stops coming: zero once it is older than 0.5 s.
        let mut modes = Vec::new();
        for _ in 0..12 {
            now += PERIOD;
            feed_path(&mut stage, &mut out);
            stage.tick(now, &mut out).unwrap();
            modes.push(last_command(&out));
        }
        assert!(
            modes[..9].iter().all(|c| c.mode == ControlMode::Tracking),
            "{modes:?}"
        );
        let stale = modes.last().unwrap();
        assert_eq!((stale.linear_m_s, stale.angular_rad_s), (0.0, 0.0));
        assert_eq!(stale.mode, ControlMode::StaleOdometry);

        let (mut stage, mut out, mut now) = driving();
        for _ in 0..12 {
            now += PERIOD;
            feed_pose(&mut stage, &mut out);
            stage.tick(now, &mut out).unwrap();
        }
        let stale = last_command(&out);
        assert_eq!(
            (stale.linear_m_s, stale.mode),
            (0.0, ControlMode::StaleRoute)
        );
    }

    #[test]
    fn no_motion_without_an_active_goal() {
        let mut stage = ControllerStage::new(ControllerStageConfig::default()).unwrap();
        let mut out = Recorder::default();
        feed_pose(&mut stage, &mut out);
        feed_path(&mut stage, &mut out);
        stage.tick(PERIOD, &mut out).unwrap();
        let c = last_command(&out);
        assert_eq!((c.linear_m_s, c.mode), (0.0, ControlMode::Idle));
    }
}
