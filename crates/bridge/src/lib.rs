//! `cgfm-bridge`: carries chosen channels and the graph snapshot service between cgfm
//! domains over Zenoh, so that the stages of one robot can run on two hosts (or several
//! robots share one Zenoh network under their robot name prefixes). It is a stage like
//! any other — local channels in, local channels out — and the only crate that uses
//! `zenoh`. Envelope bytes cross unchanged and are checked on arrival (schema id and
//! version); the bridge's own sequence numbers make losses visible. It also translates
//! chosen channels to and from standard ROS 2 messages (CDR). It must not decode the
//! bodies it carries between cgfm hosts, nor contain any stage's logic
//! (docs/multi-host.md).

mod bridge;
pub mod camera;
pub mod channels;
pub mod config;
pub mod inbound;
pub mod link;
pub mod outbound;
pub mod rmw;
pub mod ros2;

pub use bridge::{BridgeCounters, BridgeStage};
pub use config::{BridgeConfig, CONFIG_ENV, ConfigError, RosMessage};
