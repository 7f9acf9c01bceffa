//! The bridge's section of a graph file, checked before anything opens.
//!
//! ```toml
//! [[stage]]
//! name = "bridge"
//! command = "cgfm-bridge"
//! rate_hz = 500                     # how often arrivals from Zenoh are published here
//!
//! [stage.bridge]
//! robot = "robot1"                  # default keys are cgfm/<robot>/<channel>
//! listen = ["tcp/127.0.0.1:7447"]   # explicit endpoints; no multicast scouting
//! connect = []
//!
//! [[stage.bridge.out]]              # leaves this host
//! channel = "graph/delta"
//! key = "cgfm/robot1/graph/delta"   # optional; `{robot}` is replaced
//!
//! [[stage.bridge.in]]               # comes in from Zenoh and is published here
//! channel = "nav/action"
//!
//! [[stage.bridge.service_out]]      # this host's service, offered as a Zenoh queryable
//! service = "graph/snapshot"
//!
//! [[stage.bridge.service_in]]       # a remote service, answered here by a Zenoh query
//! service = "graph/snapshot"
//! ```
//!
//! The launcher hands the `[stage.bridge]` table to the process as TOML text in
//! `CGFM_BRIDGE_CONFIG`.

use cgfm_core::camera::CameraMount;
use std::net::{IpAddr, Ipv4Addr};
use std::path::PathBuf;

use serde::Deserialize;

use crate::channels::{self, Carried};
use crate::rmw;

/// Where the launcher puts the stage's `bridge` table.
pub const CONFIG_ENV: &str = "CGFM_BRIDGE_CONFIG";

/// Why a bridge configuration was refused; every message names the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("bridge config: invalid TOML or unknown key: {0}")]
    Syntax(String),
    #[error("bridge config: `{key}`: {reason}")]
    BadValue { key: String, reason: String },
}

fn bad(key: impl Into<String>, reason: impl Into<String>) -> ConfigError {
    ConfigError::BadValue {
        key: key.into(),
        reason: reason.into(),
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    robot: String,
    #[serde(default)]
    listen: Vec<String>,
    #[serde(default)]
    connect: Vec<String>,
    /// Plain TCP to a non-loopback address; off unless said (docs/multi-host.md).
    #[serde(default)]
    allow_remote_tcp: bool,
    /// Certificates for `tls/` endpoints (mutual authentication).
    tls: Option<RawTls>,
    #[serde(default)]
    out: Vec<RawRoute>,
    #[serde(default, rename = "in")]
    in_: Vec<RawRoute>,
    #[serde(default)]
    service_out: Vec<RawService>,
    #[serde(default)]
    service_in: Vec<RawService>,
    /// Namespace of the ROS 2 topics (and of the bridge's node); none by default.
    ros2_namespace: Option<String>,
    /// `ros2dds` (what `zenoh-bridge-ros2dds` maps: the topic without its leading
    /// slash) or `rmw_zenoh` (ROS 2's Zenoh middleware: domain, topic, type, type hash,
    /// plus liveliness tokens).
    ros2_key_format: Option<String>,
    /// ROS domain id of the `rmw_zenoh` keys (`ROS_DOMAIN_ID`), 0 by default.
    ros2_domain_id: Option<u32>,
    /// The bridge's node name in the ROS graph (`rmw_zenoh`), `cgfm_bridge` by default.
    ros2_node: Option<String>,
    /// Seconds one discrete action takes when sent as a `Twist` (velocity = step / period).
    ros2_action_period_s: Option<f64>,
    /// Largest stamp difference of a colour and a depth image paired into one frame.
    ros2_pair_tolerance_s: Option<f64>,
    /// Height of the camera's optical centre above the floor, metres: with the
    /// odometry's planar pose it gives each frame's `T_world_camera`.
    ros2_camera_height_m: Option<f64>,
    /// Where the camera sits on the base besides its height (the static camera-to-base
    /// transform; level and on the rotation axis by default).
    ros2_camera_mount: Option<RawMount>,
    #[serde(default)]
    ros2_out: Vec<RawRos>,
    #[serde(default)]
    ros2_in: Vec<RawRos>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRos {
    channel: String,
    topic: String,
    /// The ROS 2 type (`sensor_msgs/msg/Image`); the channel's default when absent.
    #[serde(rename = "type")]
    type_name: Option<String>,
}

/// `ros2_camera_mount = { forward_m, left_m, pitch_deg, yaw_deg }` (base frame as REP
/// 103's `base_link`: x forward, y left; pitch positive looks down, yaw positive left).
#[derive(Clone, Copy, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMount {
    #[serde(default)]
    forward_m: f64,
    #[serde(default)]
    left_m: f64,
    #[serde(default)]
    pitch_deg: f64,
    #[serde(default)]
    yaw_deg: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTls {
    /// PEM of the CA that signed every host's certificate (the peers' are checked
    /// against it, both ways).
    ca_certificate: PathBuf,
    /// PEM of this host's certificate, presented when listening and when connecting.
    certificate: PathBuf,
    /// PEM of this host's private key.
    private_key: PathBuf,
}

/// Mutual TLS: every host presents a certificate signed by the CA and checks its peer's.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TlsFiles {
    pub ca_certificate: PathBuf,
    pub certificate: PathBuf,
    pub private_key: PathBuf,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRoute {
    channel: String,
    key: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawService {
    service: String,
    key: Option<String>,
}

/// One channel crossing the link, one way.
#[derive(Clone, Debug, PartialEq)]
pub struct Route {
    pub carried: Carried,
    /// The Zenoh key expression (no wildcards).
    pub key: String,
}

/// One request-response service crossing the link.
#[derive(Clone, Debug, PartialEq)]
pub struct ServiceRoute {
    pub service: &'static str,
    /// The envelopes its requests and replies must have.
    pub shape: channels::CarriedService,
    pub key: String,
}

/// A translation between a cgfm channel and a ROS 2 message type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RosMessage {
    /// `nav/action` → `geometry_msgs/msg/Twist`.
    Twist,
    /// `control/cmd_vel` (the controller's velocity) → `geometry_msgs/msg/Twist`.
    CmdVel,
    /// `map/occupancy` → `nav_msgs/msg/OccupancyGrid`.
    OccupancyGrid,
    /// `std_msgs/msg/String` → `task/goal` (a language goal).
    GoalString,
    /// `sensor_msgs/msg/Image` (rgb8/bgr8) → `task/goal` (an image goal).
    GoalImage,
    /// `sensor_msgs/msg/Image` → `sensor/rgbd`: colour (rgb8/bgr8) or depth (16UC1 mm,
    /// 32FC1 m), told apart by the encoding and paired by stamp.
    CameraImage,
    /// `sensor_msgs/msg/CameraInfo` → the intrinsics of `sensor/rgbd` frames.
    CameraInfo,
    /// `nav_msgs/msg/Odometry` → `sensor/odometry` (one per frame) and the frames' pose.
    Odometry,
    /// `nav/path` → `nav_msgs/msg/Path` (the planner's route).
    Path,
    /// `graph/delta` → `visualization_msgs/msg/MarkerArray`: a labelled cube per node.
    SceneMarkers,
    /// `field/frontiers` → `visualization_msgs/msg/MarkerArray`: the field and its peak.
    FieldMarkers,
    /// `map/occupancy` → `visualization_msgs/msg/MarkerArray`: the frontier cells.
    FrontierMarkers,
    /// `nav/status` → `std_msgs/msg/String`: one line per planner answer.
    Status,
}

/// Every translation: direction (true = out to ROS 2), cgfm channel, message. The first
/// one of a channel is its default when the entry names no `type`.
const TRANSLATIONS: &[(bool, &str, RosMessage)] = &[
    (true, "nav/action", RosMessage::Twist),
    (true, "control/cmd_vel", RosMessage::CmdVel),
    (true, "map/occupancy", RosMessage::OccupancyGrid),
    (true, "map/occupancy", RosMessage::FrontierMarkers),
    (true, "nav/path", RosMessage::Path),
    (true, "graph/delta", RosMessage::SceneMarkers),
    (true, "field/frontiers", RosMessage::FieldMarkers),
    (true, "nav/status", RosMessage::Status),
    (false, "task/goal", RosMessage::GoalString),
    (false, "task/goal", RosMessage::GoalImage),
    (false, "sensor/rgbd", RosMessage::CameraImage),
    (false, "sensor/rgbd", RosMessage::CameraInfo),
    (false, "sensor/odometry", RosMessage::Odometry),
];

impl RosMessage {
    pub fn type_name(&self) -> &'static str {
        match self {
            RosMessage::Twist | RosMessage::CmdVel => "geometry_msgs/msg/Twist",
            RosMessage::OccupancyGrid => "nav_msgs/msg/OccupancyGrid",
            RosMessage::GoalString | RosMessage::Status => "std_msgs/msg/String",
            RosMessage::GoalImage | RosMessage::CameraImage => "sensor_msgs/msg/Image",
            RosMessage::CameraInfo => "sensor_msgs/msg/CameraInfo",
            RosMessage::Odometry => "nav_msgs/msg/Odometry",
            RosMessage::Path => "nav_msgs/msg/Path",
            RosMessage::SceneMarkers | RosMessage::FieldMarkers | RosMessage::FrontierMarkers => {
                "visualization_msgs/msg/MarkerArray"
            }
        }
    }

    /// The cgfm channel of the translation.
    pub fn channel_name(&self) -> &'static str {
        TRANSLATIONS
            .iter()
            .find(|(_, _, message)| message == self)
            .map_or("", |(_, channel, _)| channel)
    }

    /// The translation of `channel` in this direction, of ROS type `type_name` (or the
    /// channel's default).
    fn find(outbound: bool, channel: &str, type_name: Option<&str>) -> Option<Self> {
        TRANSLATIONS
            .iter()
            .filter(|(out, name, _)| *out == outbound && *name == channel)
            .map(|(_, _, message)| *message)
            .find(|message| type_name.is_none_or(|t| t == message.type_name()))
    }

    /// What [`Self::find`] accepts in one direction, for error messages.
    fn supported(outbound: bool) -> String {
        TRANSLATIONS
            .iter()
            .filter(|(out, _, _)| *out == outbound)
            .map(|(_, channel, message)| format!("{channel} ({})", message.type_name()))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// How ROS 2 topics are named on Zenoh.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RosKeyFormat {
    /// `zenoh-bridge-ros2dds`: the topic without its leading slash.
    Ros2Dds,
    /// `rmw_zenoh`: `<domain>/<topic>/<DDS type>/<RIHS01 hash>`, and liveliness tokens of
    /// the bridge's node, so `ros2 topic list` sees it.
    RmwZenoh { domain_id: u32, node: String },
}

/// One ROS 2 topic and its Zenoh key.
#[derive(Clone, Debug, PartialEq)]
pub struct RosRoute {
    pub carried: Carried,
    pub message: RosMessage,
    /// Fully qualified: `/<namespace>/<topic>`.
    pub topic: String,
    pub key: String,
}

/// A checked bridge configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct BridgeConfig {
    pub robot: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub tls: Option<TlsFiles>,
    pub out: Vec<Route>,
    pub in_: Vec<Route>,
    pub service_out: Vec<ServiceRoute>,
    pub service_in: Vec<ServiceRoute>,
    pub ros2_out: Vec<RosRoute>,
    pub ros2_in: Vec<RosRoute>,
    pub ros2_key_format: RosKeyFormat,
    /// Fully qualified (`/` or `/robot1`).
    pub ros2_namespace: String,
    pub ros2_action_period_s: f64,
    pub ros2_pair_tolerance_s: f64,
    /// Set whenever a `sensor/rgbd` route comes in from ROS 2.
    pub ros2_camera_height_m: Option<f64>,
    /// The camera on the base: `ros2_camera_height_m` and `ros2_camera_mount` together.
    pub ros2_camera_mount: CameraMount,
}

impl BridgeConfig {
    /// Parses and checks the `[stage.bridge]` table given as TOML text.
    pub fn parse(text: &str) -> Result<Self, ConfigError> {
        let raw: RawConfig =
            toml::from_str(text).map_err(|e| ConfigError::Syntax(e.to_string().trim().into()))?;
        if raw.robot.is_empty()
            || !raw
                .robot
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
        {
            return Err(bad(
                "robot",
                format!(
                    "`{}` must be non-empty ASCII letters, digits, '-' or '_'",
                    raw.robot
                ),
            ));
        }
        if raw.listen.is_empty() && raw.connect.is_empty() {
            return Err(bad(
                "listen",
                "give at least one `listen` or `connect` endpoint (scouting is off)",
            ));
        }
        let tls = raw.tls.as_ref().map(check_tls).transpose()?;
        for (key, endpoints) in [("listen", &raw.listen), ("connect", &raw.connect)] {
            for endpoint in endpoints {
                check_endpoint(endpoint, raw.allow_remote_tcp, tls.is_some())
                    .map_err(|reason| bad(key, format!("`{endpoint}`: {reason}")))?;
            }
        }
        let out = routes(&raw.robot, "out", &raw.out)?;
        let in_ = routes(&raw.robot, "in", &raw.in_)?;
        if let Some(route) = out.iter().find(|o| in_.iter().any(|i| i.key == o.key)) {
            return Err(bad(
                "in",
                format!(
                    "key `{}` is both sent and received: the bridge would echo it",
                    route.key
                ),
            ));
        }
        let service_out = services(&raw.robot, "service_out", &raw.service_out)?;
        let service_in = services(&raw.robot, "service_in", &raw.service_in)?;
        let namespace = raw.ros2_namespace.as_deref().unwrap_or("");
        let format = key_format(&raw)?;
        let ros2_out = ros_routes(namespace, &format, "ros2_out", &raw.ros2_out)?;
        let ros2_in = ros_routes(namespace, &format, "ros2_in", &raw.ros2_in)?;
        let ros2_action_period_s = raw.ros2_action_period_s.unwrap_or(1.0);
        if !(ros2_action_period_s.is_finite() && ros2_action_period_s > 0.0) {
            return Err(bad(
                "ros2_action_period_s",
                format!("{ros2_action_period_s} must be a positive number of seconds"),
            ));
        }
        let ros2_pair_tolerance_s = raw.ros2_pair_tolerance_s.unwrap_or(0.02);
        if !(ros2_pair_tolerance_s.is_finite() && (0.0..=1.0).contains(&ros2_pair_tolerance_s)) {
            return Err(bad(
                "ros2_pair_tolerance_s",
                format!("{ros2_pair_tolerance_s} must be 0..=1 seconds"),
            ));
        }
        check_camera_routes(&ros2_in, raw.ros2_camera_height_m)?;
        let ros2_camera_mount =
            camera_mount(raw.ros2_camera_height_m, raw.ros2_camera_mount.as_ref())?;
        if out.is_empty()
            && in_.is_empty()
            && service_out.is_empty()
            && service_in.is_empty()
            && ros2_out.is_empty()
            && ros2_in.is_empty()
        {
            return Err(bad(
                "out",
                "the bridge carries nothing: add `out` or `in` entries",
            ));
        }
        Ok(Self {
            robot: raw.robot,
            listen: raw.listen,
            connect: raw.connect,
            tls,
            out,
            in_,
            service_out,
            service_in,
            ros2_out,
            ros2_in,
            ros2_key_format: format,
            ros2_namespace: rmw::qualified_namespace(namespace),
            ros2_action_period_s,
            ros2_pair_tolerance_s,
            ros2_camera_height_m: raw.ros2_camera_height_m,
            ros2_camera_mount,
        })
    }

    /// The Zenoh configuration: peer mode, the explicit endpoints, multicast scouting off,
    /// and with certificates mutual TLS (each side checks the other's certificate against
    /// the CA and the name it connects to).
    pub fn zenoh_json5(&self) -> String {
        let list = |items: &[String]| {
            items
                .iter()
                .map(|e| format!("{e:?}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let transport = match &self.tls {
            None => String::new(),
            Some(tls) => {
                let (ca, cert, key) = (&tls.ca_certificate, &tls.certificate, &tls.private_key);
                format!(
                    r#",
  transport: {{ link: {{ tls: {{
    root_ca_certificate: {ca:?},
    listen_certificate: {cert:?}, listen_private_key: {key:?},
    connect_certificate: {cert:?}, connect_private_key: {key:?},
    enable_mtls: true, verify_name_on_connect: true }} }} }}"#
                )
            }
        };
        format!(
            r#"{{ mode: "peer",
  listen: {{ endpoints: [{}] }},
  connect: {{ endpoints: [{}] }},
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }}{transport} }}"#,
            list(&self.listen),
            list(&self.connect)
        )
    }
}

fn key_for(robot: &str, key: Option<&str>, name: &str) -> String {
    match key {
        Some(key) => key.replace("{robot}", robot),
        None => format!("cgfm/{robot}/{name}"),
    }
}

fn check_key(section: &str, key: &str) -> Result<(), ConfigError> {
    let ok = !key.is_empty()
        && !key.starts_with('/')
        && !key.ends_with('/')
        && !key.contains("//")
        && !key.contains(['*', '$', '?', '#', ' '])
        && key.is_ascii();
    if ok {
        Ok(())
    } else {
        Err(bad(
            if section.contains('.') {
                section.to_owned()
            } else {
                format!("{section}.key")
            },
            format!(
                "`{key}` is not a plain Zenoh key (no wildcards, no leading/trailing '/', ASCII)"
            ),
        ))
    }
}

fn routes(robot: &str, section: &str, raw: &[RawRoute]) -> Result<Vec<Route>, ConfigError> {
    let mut routes: Vec<Route> = Vec::new();
    for entry in raw {
        let carried = channels::carried(&entry.channel).ok_or_else(|| {
            bad(
                format!("{section}.channel"),
                format!(
                    "`{}` is not a channel the bridge can carry (one of: {})",
                    entry.channel,
                    channels::names().join(", ")
                ),
            )
        })?;
        let key = key_for(robot, entry.key.as_deref(), &entry.channel);
        check_key(section, &key)?;
        if routes.iter().any(|r| r.carried.channel == carried.channel) {
            return Err(bad(
                format!("{section}.channel"),
                format!("`{}` is listed twice", entry.channel),
            ));
        }
        routes.push(Route { carried, key });
    }
    Ok(routes)
}

fn services(
    robot: &str,
    section: &str,
    raw: &[RawService],
) -> Result<Vec<ServiceRoute>, ConfigError> {
    let mut list: Vec<ServiceRoute> = Vec::new();
    for entry in raw {
        let shape = channels::service(&entry.service).ok_or_else(|| {
            bad(
                format!("{section}.service"),
                format!(
                    "`{}` is not a service the bridge can carry (only {})",
                    entry.service,
                    channels::services()
                        .iter()
                        .map(|s| s.name)
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )
        })?;
        let service = shape.name;
        let key = key_for(robot, entry.key.as_deref(), &entry.service);
        check_key(section, &key)?;
        if list.iter().any(|s| s.service == service) {
            return Err(bad(
                format!("{section}.service"),
                format!("`{service}` is listed twice"),
            ));
        }
        list.push(ServiceRoute {
            service,
            shape,
            key,
        });
    }
    Ok(list)
}

fn key_format(raw: &RawConfig) -> Result<RosKeyFormat, ConfigError> {
    match raw.ros2_key_format.as_deref().unwrap_or("ros2dds") {
        "ros2dds" => Ok(RosKeyFormat::Ros2Dds),
        "rmw_zenoh" => {
            let domain_id = raw.ros2_domain_id.unwrap_or(0);
            // ROS 2 allows 0..=232 (the DDS port arithmetic; rmw_zenoh keeps the range).
            if domain_id > 232 {
                return Err(bad(
                    "ros2_domain_id",
                    format!("{domain_id} is outside ROS 2's 0..=232"),
                ));
            }
            let node = raw
                .ros2_node
                .clone()
                .unwrap_or_else(|| "cgfm_bridge".into());
            let valid = node.chars().next().is_some_and(|c| c.is_ascii_alphabetic())
                && node.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
            if !valid {
                return Err(bad(
                    "ros2_node",
                    format!(
                        "`{node}` is not a ROS node name (a letter, then letters, digits, '_')"
                    ),
                ));
            }
            Ok(RosKeyFormat::RmwZenoh { domain_id, node })
        }
        other => Err(bad(
            "ros2_key_format",
            format!("`{other}` is not `ros2dds` or `rmw_zenoh`"),
        )),
    }
}

fn ros_routes(
    namespace: &str,
    format: &RosKeyFormat,
    section: &str,
    raw: &[RawRos],
) -> Result<Vec<RosRoute>, ConfigError> {
    let outbound = section == "ros2_out";
    let mut list: Vec<RosRoute> = Vec::new();
    for entry in raw {
        let message = RosMessage::find(outbound, &entry.channel, entry.type_name.as_deref())
            .ok_or_else(|| {
                let what = match &entry.type_name {
                    Some(t) => format!("`{}` as `{t}`", entry.channel),
                    None => format!("`{}`", entry.channel),
                };
                bad(
                    format!("{section}.channel"),
                    format!(
                        "{what} has no ROS 2 translation here (supported: {})",
                        RosMessage::supported(outbound)
                    ),
                )
            })?;
        let carried = channels::carried(&entry.channel)
            .ok_or_else(|| bad(format!("{section}.channel"), "unknown channel"))?;
        let topic = rmw::qualified_topic(namespace, &entry.topic);
        let key = match format {
            RosKeyFormat::Ros2Dds => topic.trim_start_matches('/').to_owned(),
            RosKeyFormat::RmwZenoh { domain_id, .. } => {
                rmw::topic_key(*domain_id, &topic, message.type_name()).ok_or_else(|| {
                    bad(
                        format!("{section}.type"),
                        format!("no type hash for `{}`", message.type_name()),
                    )
                })?
            }
        };
        check_key(&format!("{section}.topic"), &key)?;
        if list.iter().any(|r| r.key == key) {
            return Err(bad(
                format!("{section}.topic"),
                format!("`{key}` is listed twice"),
            ));
        }
        list.push(RosRoute {
            carried,
            message,
            topic,
            key,
        });
    }
    Ok(list)
}

/// Frames from ROS 2 need all three parts: images, the camera model, and a pose.
fn check_camera_routes(ros2_in: &[RosRoute], height_m: Option<f64>) -> Result<(), ConfigError> {
    let has = |m: RosMessage| ros2_in.iter().any(|r| r.message == m);
    if !has(RosMessage::CameraImage) {
        return Ok(());
    }
    for (needed, what) in [
        (
            RosMessage::CameraInfo,
            "a `sensor/rgbd` entry of type sensor_msgs/msg/CameraInfo",
        ),
        (
            RosMessage::Odometry,
            "a `sensor/odometry` entry (nav_msgs/msg/Odometry)",
        ),
    ] {
        if !has(needed) {
            return Err(bad(
                "ros2_in",
                format!("camera images come in from ROS 2, so {what} is needed too"),
            ));
        }
    }
    match height_m {
        Some(h) if h.is_finite() && h > 0.0 => Ok(()),
        Some(h) => Err(bad(
            "ros2_camera_height_m",
            format!("{h} must be a positive number of metres"),
        )),
        None => Err(bad(
            "ros2_camera_height_m",
            "camera images come in from ROS 2: give the camera's height above the floor \
             (a frame's pose is the odometry's, at that height)",
        )),
    }
}

/// The static camera-to-base transform from the height and the optional mount table.
fn camera_mount(height_m: Option<f64>, raw: Option<&RawMount>) -> Result<CameraMount, ConfigError> {
    let raw = raw.copied().unwrap_or_default();
    for (key, value, limit) in [
        ("forward_m", raw.forward_m, 2.0),
        ("left_m", raw.left_m, 2.0),
        ("pitch_deg", raw.pitch_deg, 60.0),
        ("yaw_deg", raw.yaw_deg, 180.0),
    ] {
        if !(value.is_finite() && value.abs() <= limit) {
            return Err(bad(
                format!("ros2_camera_mount.{key}"),
                format!("{value} must be a number within ±{limit}"),
            ));
        }
    }
    Ok(CameraMount {
        forward_m: raw.forward_m,
        left_m: raw.left_m,
        height_m: height_m.unwrap_or(0.0),
        pitch_rad: raw.pitch_deg.to_radians(),
        yaw_rad: raw.yaw_deg.to_radians(),
    })
}

/// The certificate files must be there before the session opens, so a typo is named
/// here and not as a TLS handshake failure.
fn check_tls(raw: &RawTls) -> Result<TlsFiles, ConfigError> {
    for (key, path) in [
        ("tls.ca_certificate", &raw.ca_certificate),
        ("tls.certificate", &raw.certificate),
        ("tls.private_key", &raw.private_key),
    ] {
        if !path.is_file() {
            return Err(bad(
                key,
                format!("{} is not a readable file", path.display()),
            ));
        }
    }
    Ok(TlsFiles {
        ca_certificate: raw.ca_certificate.clone(),
        certificate: raw.certificate.clone(),
        private_key: raw.private_key.clone(),
    })
}

/// `tcp/HOST:PORT` with an IP literal, loopback unless `allow_remote_tcp`; or
/// `tls/HOST:PORT` (any host: the certificate names it) when certificates are given.
fn check_endpoint(endpoint: &str, allow_remote_tcp: bool, tls: bool) -> Result<(), String> {
    if let Some(address) = endpoint.strip_prefix("tls/") {
        if !tls {
            return Err("a `tls/` endpoint needs the `[tls]` certificates".into());
        }
        let (host, port) = address
            .rsplit_once(':')
            .ok_or_else(|| "missing `:PORT`".to_owned())?;
        port.parse::<u16>()
            .map_err(|_| format!("port `{port}` is not a number in 0..=65535"))?;
        if host.is_empty() {
            return Err("missing host".into());
        }
        return Ok(());
    }
    let Some(address) = endpoint.strip_prefix("tcp/") else {
        return Err("only `tcp/HOST:PORT` and `tls/HOST:PORT` endpoints are supported".into());
    };
    let (host, port) = address
        .rsplit_once(':')
        .ok_or_else(|| "missing `:PORT`".to_owned())?;
    port.parse::<u16>()
        .map_err(|_| format!("port `{port}` is not a number in 0..=65535"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    let ip: IpAddr = if host == "localhost" {
        IpAddr::V4(Ipv4Addr::LOCALHOST)
    } else {
        host.parse()
            .map_err(|_| format!("host `{host}` is not an IP address or `localhost`"))?
    };
    if ip.is_loopback() || allow_remote_tcp {
        Ok(())
    } else {
        Err(format!(
            "{ip} is not a loopback address: plain TCP leaves this host unencrypted \
             (use `tls/` with certificates, or set `allow_remote_tcp = true` only on a \
             trusted network; docs/multi-host.md)"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
robot = "robot1"
listen = ["tcp/127.0.0.1:7447"]
[[out]]
channel = "graph/delta"
key = "cgfm/{robot}/graph/delta"
[[out]]
channel = "map/occupancy"
[[in]]
channel = "nav/action"
[[service_in]]
service = "graph/snapshot"
[[service_in]]
service = "embed/text"
"#;

    #[test]
    fn a_good_section_parses_with_default_and_templated_keys() {
        let config = BridgeConfig::parse(GOOD).unwrap();
        assert_eq!(config.robot, "robot1");
        assert_eq!(config.out[0].key, "cgfm/robot1/graph/delta");
        assert_eq!(config.out[1].key, "cgfm/robot1/map/occupancy");
        assert_eq!(config.in_[0].key, "cgfm/robot1/nav/action");
        assert_eq!(config.service_in[0].key, "cgfm/robot1/graph/snapshot");
        // Each service checks its own envelopes on the link.
        let embed = &config.service_in[1];
        assert_eq!(embed.key, "cgfm/robot1/embed/text");
        assert_eq!(
            (embed.shape.request.0, embed.shape.reply.0),
            (
                <cgfm_wire::embed::EmbedRequest as cgfm_wire::Message>::SCHEMA_ID,
                <cgfm_wire::embed::EmbedReply as cgfm_wire::Message>::SCHEMA_ID
            )
        );
        let json = config.zenoh_json5();
        assert!(json.contains("multicast: { enabled: false }"), "{json}");
        assert!(json.contains("\"tcp/127.0.0.1:7447\""), "{json}");
    }

    fn refusal(text: &str) -> String {
        BridgeConfig::parse(text).unwrap_err().to_string()
    }

    #[test]
    fn ros2_topics_use_the_ros2dds_key_format() {
        let config = BridgeConfig::parse(
            "robot = \"r\"\nlisten = [\"tcp/127.0.0.1:1\"]\nros2_namespace = \"/robot1\"\n\
             [[ros2_out]]\nchannel = \"nav/action\"\ntopic = \"/cmd_vel\"\n\
             [[ros2_in]]\nchannel = \"task/goal\"\ntopic = \"goal\"\n",
        )
        .unwrap();
        assert_eq!(config.ros2_out[0].key, "robot1/cmd_vel");
        assert_eq!(config.ros2_out[0].message, RosMessage::Twist);
        let controller = BridgeConfig::parse(
            "robot = \"r\"\nlisten = [\"tcp/127.0.0.1:1\"]\n\
             [[ros2_out]]\nchannel = \"control/cmd_vel\"\ntopic = \"/cmd_vel\"\n",
        )
        .unwrap();
        assert_eq!(controller.ros2_out[0].message, RosMessage::CmdVel);
        assert_eq!(
            controller.ros2_out[0].message.type_name(),
            "geometry_msgs/msg/Twist"
        );
        assert_eq!(config.ros2_in[0].key, "robot1/goal");
        let message = refusal(
            "robot = \"r\"\nlisten = [\"tcp/127.0.0.1:1\"]\n[[ros2_out]]\nchannel = \"task/goal\"\ntopic = \"g\"\n",
        );
        assert!(message.contains("ros2_out.channel"), "{message}");
    }

    #[test]
    fn camera_topics_need_camera_info_odometry_and_a_camera_height() {
        let base = "robot = \"r\"\nlisten = [\"tcp/127.0.0.1:1\"]\n";
        let colour = "[[ros2_in]]\nchannel = \"sensor/rgbd\"\ntopic = \"camera/color/image_raw\"\n";
        let depth = "[[ros2_in]]\nchannel = \"sensor/rgbd\"\ntopic = \"camera/depth/image_raw\"\n\
                     type = \"sensor_msgs/msg/Image\"\n";
        let info = "[[ros2_in]]\nchannel = \"sensor/rgbd\"\ntopic = \"camera/color/camera_info\"\n\
                    type = \"sensor_msgs/msg/CameraInfo\"\n";
        let odom = "[[ros2_in]]\nchannel = \"sensor/odometry\"\ntopic = \"odom\"\n";
        let full = format!(
            "{base}ros2_camera_height_m = 0.88\nros2_pair_tolerance_s = 0.01\n{colour}{depth}{info}{odom}"
        );
        let config = BridgeConfig::parse(&full).unwrap();
        let messages: Vec<RosMessage> = config.ros2_in.iter().map(|r| r.message).collect();
        assert_eq!(
            messages,
            [
                RosMessage::CameraImage,
                RosMessage::CameraImage,
                RosMessage::CameraInfo,
                RosMessage::Odometry
            ]
        );
        assert_eq!(config.ros2_pair_tolerance_s, 0.01);
        assert_eq!(config.ros2_camera_height_m, Some(0.88));
        assert_eq!(config.ros2_camera_mount, CameraMount::level(0.88));
        let mounted = format!(
            "{base}ros2_camera_height_m = 0.88\nros2_camera_mount = {{ forward_m = 0.2, pitch_deg = 15.0 }}\n{colour}{depth}{info}{odom}"
        );
        let mount = BridgeConfig::parse(&mounted).unwrap().ros2_camera_mount;
        assert_eq!(
            (mount.forward_m, mount.left_m, mount.height_m),
            (0.2, 0.0, 0.88)
        );
        assert!((mount.pitch_rad - 15f64.to_radians()).abs() < 1e-12);
        let tilted = format!(
            "{base}ros2_camera_height_m = 0.88\nros2_camera_mount = {{ pitch_deg = 95.0 }}\n{colour}{depth}{info}{odom}"
        );
        let message = refusal(&tilted);
        assert!(
            message.contains("ros2_camera_mount.pitch_deg") && message.contains("95"),
            "{message}"
        );
        let typo = format!(
            "{base}ros2_camera_height_m = 0.88\nros2_camera_mount = {{ pitch = 5.0 }}\n{colour}{depth}{info}{odom}"
        );
        assert!(refusal(&typo).contains("pitch"), "{}", refusal(&typo));

        let no_info = refusal(&format!(
            "{base}ros2_camera_height_m = 0.88\n{colour}{odom}"
        ));
        assert!(no_info.contains("CameraInfo"), "{no_info}");
        let no_odom = refusal(&format!(
            "{base}ros2_camera_height_m = 0.88\n{colour}{info}"
        ));
        assert!(no_odom.contains("sensor/odometry"), "{no_odom}");
        let no_height = refusal(&format!("{base}{colour}{info}{odom}"));
        assert!(no_height.contains("ros2_camera_height_m"), "{no_height}");
        let bad_tolerance = refusal(&full.replace("= 0.01", "= -1.0"));
        assert!(
            bad_tolerance.contains("ros2_pair_tolerance_s"),
            "{bad_tolerance}"
        );
        let wrong_type = refusal(&format!(
            "{base}[[ros2_in]]\nchannel = \"sensor/odometry\"\ntopic = \"odom\"\ntype = \"sensor_msgs/msg/Image\"\n"
        ));
        assert!(
            wrong_type.contains("as `sensor_msgs/msg/Image`"),
            "{wrong_type}"
        );
        let image_goal = BridgeConfig::parse(&format!(
            "{base}[[ros2_in]]\nchannel = \"task/goal\"\ntopic = \"goal_image\"\ntype = \"sensor_msgs/msg/Image\"\n"
        ))
        .unwrap();
        assert_eq!(image_goal.ros2_in[0].message, RosMessage::GoalImage);
    }

    #[test]
    fn the_rmw_zenoh_format_keys_domain_topic_type_and_hash() {
        let base = "robot = \"r\"\nlisten = [\"tcp/127.0.0.1:1\"]\n";
        let route = "[[ros2_out]]\nchannel = \"nav/path\"\ntopic = \"/plan\"\n";
        let config = BridgeConfig::parse(&format!(
            "{base}ros2_key_format = \"rmw_zenoh\"\nros2_domain_id = 42\n{route}"
        ))
        .unwrap();
        assert_eq!(
            config.ros2_out[0].key,
            "42/plan/nav_msgs::msg::dds_::Path_/\
             RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b"
        );
        assert_eq!(config.ros2_out[0].topic, "/plan");
        for (extra, key) in [
            ("ros2_key_format = \"dds\"\n", "ros2_key_format"),
            (
                "ros2_key_format = \"rmw_zenoh\"\nros2_domain_id = 233\n",
                "ros2_domain_id",
            ),
            (
                "ros2_key_format = \"rmw_zenoh\"\nros2_node = \"9lives\"\n",
                "ros2_node",
            ),
        ] {
            let message = refusal(&format!("{base}{extra}{route}"));
            assert!(message.contains(key), "{message:?} lacks {key:?}");
        }
    }

    #[test]
    fn refusals_name_the_key() {
        let base = "robot = \"r\"\nlisten = [\"tcp/127.0.0.1:7447\"]\n";
        let cases = [
            (format!("{base}[[out]]\nchannel = \"no/such\"\n"), "out.channel"),
            (format!("{base}[[out]]\nchannel = \"graph/delta\"\nkey = \"a/*\"\n"), "out.key"),
            (
                format!("{base}[[out]]\nchannel = \"graph/delta\"\n[[out]]\nchannel = \"graph/delta\"\n"),
                "listed twice",
            ),
            (
                format!("{base}[[out]]\nchannel = \"graph/delta\"\n[[in]]\nchannel = \"graph/delta\"\n"),
                "echo",
            ),
            (format!("{base}colour = 1\n"), "unknown field"),
            (format!("{base}[[service_in]]\nservice = \"x\"\n"), "service_in.service"),
            (base.to_owned(), "carries nothing"),
            (
                "robot = \"r\"\n[[out]]\nchannel = \"graph/delta\"\n".to_owned(),
                "at least one",
            ),
            (
                "robot = \"r/1\"\nlisten = [\"tcp/127.0.0.1:1\"]\n[[out]]\nchannel = \"graph/delta\"\n"
                    .to_owned(),
                "`robot`",
            ),
        ];
        for (text, expected) in cases {
            let message = refusal(&text);
            assert!(message.contains(expected), "{message:?} lacks {expected:?}");
        }
    }

    #[test]
    fn endpoints_are_loopback_tcp_unless_remote_tcp_is_allowed() {
        assert!(check_endpoint("tcp/127.0.0.1:7447", false, false).is_ok());
        assert!(check_endpoint("tcp/127.5.0.1:7447", false, false).is_ok());
        assert!(check_endpoint("tcp/[::1]:7447", false, false).is_ok());
        assert!(check_endpoint("tcp/localhost:7447", false, false).is_ok());
        assert!(
            check_endpoint("tcp/10.0.0.2:7447", false, false)
                .unwrap_err()
                .contains("loopback")
        );
        assert!(check_endpoint("tcp/10.0.0.2:7447", true, false).is_ok());
        assert!(check_endpoint("udp/127.0.0.1:7447", false, false).is_err());
        assert!(check_endpoint("tcp/127.0.0.1", false, false).is_err());
        assert!(check_endpoint("tcp/127.0.0.1:99999", false, false).is_err());
        assert!(check_endpoint("tcp/example.org:7447", false, false).is_err());
        let message = refusal(
            "robot = \"r\"\nconnect = [\"tcp/192.168.1.5:7447\"]\n[[out]]\nchannel = \"graph/delta\"\n",
        );
        assert!(message.contains("`connect`"), "{message}");
    }
}
