//! The only crate that touches iceoryx2: nodes, typed publishers and subscribers with an
//! explicit delivery mode per channel, wake-up through a WaitSet, domain-prefixed service
//! names. It must not contain stage logic.
//!
//! A stage's `main` reads like an iceoryx2 example: [`Bus::open`] a node, open ports
//! ([`Bus::frame_publisher`], [`Bus::subscriber`], …), then [`event_loop`]. Every channel
//! `c` of domain `d` is two iceoryx2 services named `d/c`: a publish-subscribe service
//! for the data and an event service of the same name that wakes subscribers, so nothing
//! polls.
//!
//! Request-response services ([`Bus::request_server`], [`Bus::request_client`]) carry
//! bytes both ways (e.g. a graph snapshot); a client waits at most its timeout.
//!
//! Delivery modes (see [`cgfm_wire::Delivery`]):
//! - *LatestOnly*: subscriber buffer of one sample with safe overflow; the writer
//!   overwrites what a slow reader has not taken and never waits.
//! - *Lossless*: a queue of `queue_len` messages without overflow. When a reader's queue
//!   is full the writer retries for at most `max_block_ms`, then drops the message for that
//!   reader only and [`BusError::Undelivered`] is returned (the other readers got it). A
//!   reader given up on is not waited for again for [`STALL_HOLD`] (1 s): messages that
//!   find its queue full in that time are dropped for it at once (and reported
//!   undelivered). A stopped or SIGKILLed reader thus costs the writer at most
//!   `max_block_ms` per second, not per send, until it reads again or the launcher
//!   removes the dead node's resources.

pub mod bench;
mod cleanup;
mod clock;
mod fixed;
mod looping;
mod message;
mod permissions;
mod process;
mod request;

use std::sync::OnceLock;

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeBuilder, node_name::NodeName};
use iceoryx2::service::ipc;
use iceoryx2::service::service_name::ServiceName;

pub use cleanup::{NodeEntry, NodeLiveness, list_nodes, list_services, remove_stale_resources};
pub use clock::monotonic_now_ns;
pub use fixed::{FramePublisher, FrameSample, FrameSubscriber, Shm};
pub use looping::{LoopExit, Wake, Wakeable, event_loop};
pub use message::{
    BytesPublisher, BytesSubscriber, MessagePublisher, MessageSubscriber, STALL_HOLD,
};
pub use permissions::{Restricted, restrict_own_files};
pub use process::{
    HeapReserveError, HeapStats, MAX_HEAP_RESERVE_MIB, die_with_parent, die_with_parent_by,
    heap_stats, release_free_heap, reserve_heap,
};
pub use request::{MAX_REQUEST_RESPONSE_BYTES, RequestClient, RequestServer};

/// The default domain: the first element of every service and node name.
pub const DEFAULT_DOMAIN: &str = "cgfm";

/// How many processes may publish on one channel at once (two during `ctl replace`).
pub(crate) const MAX_PUBLISHERS: usize = 8;
/// How many processes may subscribe to one channel at once.
pub(crate) const MAX_SUBSCRIBERS: usize = 8;
/// Publishers of `status/heartbeat`: every stage, twice during a switch-over.
pub(crate) const MAX_HEARTBEAT_PUBLISHERS: usize = 64;
pub(crate) const MAX_NODES: usize = 80;

/// Why a bus operation failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BusError {
    #[error("invalid name `{name}`: {reason}")]
    InvalidName { name: String, reason: String },
    #[error("iceoryx2 {operation} failed for `{service}`: {detail}")]
    Iceoryx {
        operation: &'static str,
        service: String,
        detail: String,
    },
    #[error(
        "`{service}`: a reader's queue stayed full for {max_block_ms} ms; message dropped for it"
    )]
    Undelivered { service: String, max_block_ms: u64 },
    #[error("`{service}`: {len} bytes exceed the limit of {max}")]
    Oversized {
        service: String,
        len: usize,
        max: usize,
    },
}

impl BusError {
    pub(crate) fn iceoryx(
        operation: &'static str,
        service: &str,
        detail: impl std::fmt::Debug,
    ) -> Self {
        BusError::Iceoryx {
            operation,
            service: service.to_owned(),
            detail: format!("{detail:?}"),
        }
    }
}

/// The iceoryx2 configuration every cgfm process uses, built in code (no config file).
///
/// iceoryx2's own dead-node cleanup on node creation/destruction is off: it sweeps every
/// dead node on the machine, so parallel graphs (tests, two domains) raced each other
/// cleaning the same nodes. Instead each domain cleans only its own dead nodes — the
/// launcher before every (re)start, and [`Bus::open`].
pub(crate) fn config() -> &'static Config {
    static CONFIG: OnceLock<Config> = OnceLock::new();
    CONFIG.get_or_init(|| {
        let mut config = Config::default();
        config.global.node.cleanup_dead_nodes_on_creation = false;
        config.global.node.cleanup_dead_nodes_on_destruction = false;
        config
    })
}

/// Checks a domain or stage name: ASCII letters, digits, `-` and `_`, 1..=64 characters.
pub fn validate_name(name: &str) -> Result<(), BusError> {
    let valid_chars = name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if name.is_empty() || name.len() > 64 || !valid_chars {
        return Err(BusError::InvalidName {
            name: name.to_owned(),
            reason: "use 1 to 64 ASCII letters, digits, '-' or '_'".to_owned(),
        });
    }
    Ok(())
}

/// One process's handle on the bus: an iceoryx2 node named `<domain>/<node_name>`.
pub struct Bus {
    node: Node<ipc::Service>,
    domain: String,
}

impl Bus {
    /// Opens the node, after removing the stale resources of the domain's dead nodes, so
    /// a restarted stage never trips over its predecessor's leftovers.
    pub fn open(domain: &str, node_name: &str) -> Result<Self, BusError> {
        validate_name(domain)?;
        validate_name(node_name)?;
        remove_stale_resources(domain)?;
        let full_name = format!("{domain}/{node_name}");
        let name = NodeName::new(&full_name).map_err(|e| BusError::InvalidName {
            name: full_name.clone(),
            reason: format!("{e:?}"),
        })?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(config())
            .create::<ipc::Service>()
            .map_err(|e| BusError::iceoryx("node creation", &full_name, e))?;
        restrict_files_after_open();
        Ok(Self {
            node,
            domain: domain.to_owned(),
        })
    }

    pub fn domain(&self) -> &str {
        &self.domain
    }

    /// `<domain>/<channel>`, the name `iox2 service list` shows.
    pub fn service_name(&self, channel: &str) -> String {
        format!("{}/{channel}", self.domain)
    }

    pub(crate) fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    pub(crate) fn iceoryx_service_name(&self, channel: &str) -> Result<ServiceName, BusError> {
        let full = self.service_name(channel);
        ServiceName::new(&full).map_err(|e| BusError::InvalidName {
            name: full.clone(),
            reason: format!("{e:?}"),
        })
    }

    /// The wake-up event service of a channel, shared by all its publishers/subscribers.
    pub(crate) fn wakeup_service(
        &self,
        channel: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, BusError> {
        let name = self.iceoryx_service_name(channel)?;
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(MAX_HEARTBEAT_PUBLISHERS)
            .max_listeners(MAX_SUBSCRIBERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| BusError::iceoryx("event service", name.as_str(), e))
    }
}

/// [`restrict_own_files`] after a node opened (which creates its folder and, on the first
/// node of the machine, the global management segment); warns once per process about
/// iceoryx2 files of other users that stay open to others.
fn restrict_files_after_open() {
    static WARNED: OnceLock<()> = OnceLock::new();
    let restricted = restrict_own_files();
    if !restricted.narrowed.is_empty() {
        tracing::debug!(files = ?restricted.narrowed, "made iceoryx2 files owner-only");
    }
    if !restricted.foreign_open.is_empty() && WARNED.set(()).is_ok() {
        tracing::warn!(
            files = ?restricted.foreign_open,
            "iceoryx2 files of another user are open to others (only their owner can change that)"
        );
    }
}

/// `status/heartbeat` has one publisher per stage process, far more than other channels.
pub(crate) fn status_channel(channel: cgfm_wire::Channel) -> bool {
    channel.name == cgfm_wire::status::HEARTBEAT.name
}
