//! Node bookkeeping for the launcher and tests: list a domain's nodes and remove the
//! stale resources of dead ones.

use iceoryx2::node::{Node, NodeState, NodeView};
use iceoryx2::prelude::CallbackProgression;
use iceoryx2::service::ipc;

use crate::{BusError, config};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NodeLiveness {
    Alive,
    /// The process died without cleaning up; its resources are stale.
    Dead,
}

/// A node of one domain as seen in iceoryx2's node registry.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeEntry {
    /// Full node name, `<domain>/<stage>`.
    pub name: String,
    pub pid: i32,
    pub liveness: NodeLiveness,
}

fn in_domain(name: &str, domain: &str) -> bool {
    name.strip_prefix(domain)
        .is_some_and(|rest| rest.starts_with('/'))
}

/// Every alive or dead node whose name starts with `<domain>/`.
pub fn list_nodes(domain: &str) -> Result<Vec<NodeEntry>, BusError> {
    let mut nodes = Vec::new();
    Node::<ipc::Service>::list(config(), |state| {
        let (view, liveness) = match &state {
            NodeState::Alive(view) => (view.details().clone(), NodeLiveness::Alive),
            NodeState::Dead(view) => (view.details().clone(), NodeLiveness::Dead),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {
                return CallbackProgression::Continue;
            }
        };
        if let Some(details) = view
            && in_domain(details.name().as_str(), domain)
        {
            nodes.push(NodeEntry {
                name: details.name().as_str().to_owned(),
                pid: details.process_id().value(),
                liveness,
            });
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::iceoryx("node list", domain, e))?;
    Ok(nodes)
}

/// Removes the stale resources (shared memory, ports in services) of every dead node of
/// `domain`; returns how many nodes were cleaned. Another process cleaning the same node
/// at the same time is not an error.
pub fn remove_stale_resources(domain: &str) -> Result<usize, BusError> {
    let mut dead = Vec::new();
    Node::<ipc::Service>::list(config(), |state| {
        if let NodeState::Dead(view) = state
            && view
                .details()
                .as_ref()
                .is_some_and(|d| in_domain(d.name().as_str(), domain))
        {
            dead.push(view);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::iceoryx("node list", domain, e))?;
    let mut cleaned = 0;
    for view in dead {
        match view.try_remove_stale_resources() {
            Ok(()) => cleaned += 1,
            Err(
                iceoryx2::node::NodeCleanupFailure::ResourcesAlreadyCleanedUp
                | iceoryx2::node::NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode,
            ) => {}
            Err(e) => return Err(BusError::iceoryx("stale resource cleanup", domain, e)),
        }
    }
    Ok(cleaned)
}

/// The names of every iceoryx2 service of `domain` that still exists (`<domain>/<channel>`,
/// one entry per publish-subscribe or event service). After a clean shutdown of every
/// process of the domain there are none; what is left is stale.
pub fn list_services(domain: &str) -> Result<Vec<String>, BusError> {
    use iceoryx2::service::Service;
    let mut services = Vec::new();
    ipc::Service::list(config(), |details| {
        let name = details.static_details.name().as_str();
        if in_domain(name, domain) {
            services.push(name.to_owned());
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::iceoryx("service list", domain, e))?;
    Ok(services)
}
