//! Which channels and services the bridge can carry, and what their bytes must look like
//! on arrival. Taken from the message types themselves, so a schema bump in `cgfm-wire`
//! is a schema bump here.

use cgfm_wire::control::{EStop, VelocityCommand};
use cgfm_wire::embed::{EmbedReply, EmbedRequest};
use cgfm_wire::field::FieldFrame;
use cgfm_wire::graph::{GraphDeltaBatch, GraphSnapshot, SnapshotRequest};
use cgfm_wire::map::OCCUPANCY;
use cgfm_wire::nav::{NavAction, NavDestination, NavStatus, RoutePath};
use cgfm_wire::perception::DetectionBatch;
use cgfm_wire::reason::{Decision, Verdict};
use cgfm_wire::sensor::{Odometry, RGBD};
use cgfm_wire::task::{Goal, GoalQueryMessage};
use cgfm_wire::{Channel, Delivery, Message};

/// What a channel's bytes are on the link.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Payload {
    /// A `cgfm-wire` envelope, carried unchanged; checked for this schema id and version.
    Envelope { schema_id: u16, version: u16 },
    /// `map/occupancy`, packed by [`crate::link::encode_grid`].
    Grid,
    /// `sensor/rgbd`, packed by [`crate::link::encode_frame`].
    Frame,
}

/// A channel the bridge carries and the shape of its bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Carried {
    pub channel: Channel,
    pub payload: Payload,
}

impl Carried {
    /// Lossless channels get Zenoh's blocking congestion control and gap reports.
    pub fn lossless(&self) -> bool {
        matches!(self.channel.delivery, Delivery::Lossless { .. })
    }
}

fn envelope<M: Message>() -> Carried {
    Carried {
        channel: M::CHANNEL,
        payload: Payload::Envelope {
            schema_id: M::SCHEMA_ID,
            version: M::VERSION,
        },
    }
}

/// Every carriable channel. Heartbeats and launcher events stay on their host: each
/// host's launcher supervises its own stages.
pub fn all() -> Vec<Carried> {
    vec![
        Carried {
            channel: RGBD,
            payload: Payload::Frame,
        },
        Carried {
            channel: OCCUPANCY,
            payload: Payload::Grid,
        },
        envelope::<Odometry>(),
        envelope::<DetectionBatch>(),
        envelope::<GraphDeltaBatch>(),
        envelope::<FieldFrame>(),
        envelope::<Goal>(),
        envelope::<GoalQueryMessage>(),
        envelope::<NavDestination>(),
        envelope::<NavAction>(),
        envelope::<NavStatus>(),
        envelope::<RoutePath>(),
        envelope::<Verdict>(),
        envelope::<Decision>(),
        envelope::<VelocityCommand>(),
        envelope::<EStop>(),
    ]
}

/// The carried channel named `name`.
pub fn carried(name: &str) -> Option<Carried> {
    all().into_iter().find(|c| c.channel.name == name)
}

/// Names of every carriable channel, for error messages.
pub fn names() -> Vec<&'static str> {
    all().into_iter().map(|c| c.channel.name).collect()
}

/// A request-response service the bridge carries: its name and the envelope (schema id,
/// version) of its requests and of its replies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CarriedService {
    pub name: &'static str,
    pub request: (u16, u16),
    pub reply: (u16, u16),
}

fn service_of<Request: Message, Reply: Message>() -> CarriedService {
    CarriedService {
        name: Request::CHANNEL.name,
        request: (Request::SCHEMA_ID, Request::VERSION),
        reply: (Reply::SCHEMA_ID, Reply::VERSION),
    }
}

/// Every carriable service: the graph snapshot, and the text embeddings (for a stage
/// that embeds through a host that holds the model).
pub fn services() -> Vec<CarriedService> {
    vec![
        service_of::<SnapshotRequest, GraphSnapshot>(),
        service_of::<EmbedRequest, EmbedReply>(),
    ]
}

/// The carriable service named `name`.
pub fn service(name: &str) -> Option<CarriedService> {
    services().into_iter().find(|s| s.name == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_channel_appears_once_and_heartbeats_stay_home() {
        let names = names();
        let mut unique = names.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), names.len());
        assert!(carried("status/heartbeat").is_none());
        assert!(carried("launcher/events").is_none());
        assert!(carried("graph/delta").unwrap().lossless());
        assert!(!carried("map/occupancy").unwrap().lossless());
    }
}
