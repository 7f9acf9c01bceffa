//! Request-response services: a client sends bytes, the servers of the service answer with
//! bytes (a graph snapshot can be a few MiB). Both directions are iceoryx2 `[u8]` slices
//! that grow by powers of two up to an envelope's maximum, so nothing is sized up front.
//!
//! A service `s` of domain `d` is three iceoryx2 services: the request-response service
//! `d/s`, an event service `d/s` that wakes the servers when a request arrives (so a
//! server joins its stage's WaitSet like any subscriber), and an event service
//! `d/s/responses` that wakes waiting clients when a response was sent. Nothing ever
//! blocks without a deadline: both directions overflow safely instead of retrying, and a
//! client gives up after its timeout (no server, a server that died mid-request, or one
//! that declined to answer).

use std::time::{Duration, Instant};

use cgfm_wire::envelope::{HEADER_BYTES, MAX_BODY_BYTES};
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::AllocationStrategy;
use iceoryx2::service::ipc;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::request_response::PortFactory;

use crate::{Bus, BusError, MAX_NODES, Wakeable};

/// The largest request or response: one enveloped message of the maximum body size.
pub const MAX_REQUEST_RESPONSE_BYTES: usize = HEADER_BYTES + MAX_BODY_BYTES;

/// Servers of one service at once: two during `ctl replace`, more while a restarted
/// server's predecessor is not yet cleaned up.
const MAX_SERVERS: usize = 4;
/// Clients of one service at once (every stage that resynchronises, plus tools).
const MAX_CLIENTS: usize = 16;
/// A client has one request in flight; one more slot lets it send the next request while
/// a server still holds the answer to a timed-out one.
const MAX_ACTIVE_REQUESTS_PER_CLIENT: usize = 2;
/// First slice allocation in either direction; grows by powers of two.
const INITIAL_SLICE_BYTES: usize = 4096;
/// A waiting client re-checks its request at least this often, even without a wake-up
/// (a server that dies between sending and notifying cannot leave it waiting longer).
const CLIENT_RECHECK: Duration = Duration::from_millis(10);

fn responses_event_name(service: &str) -> String {
    format!("{service}/responses")
}

/// Requests and responses are both plain byte slices without user headers.
type BytesService = PortFactory<ipc::Service, [u8], (), [u8], ()>;

fn open_service(bus: &Bus, service: &str) -> Result<BytesService, BusError> {
    let name = bus.iceoryx_service_name(service)?;
    bus.node()
        .service_builder(&name)
        .request_response::<[u8], [u8]>()
        // Overflow instead of the default RetryUntilDelivered: a dead peer's full buffer
        // must never block the other side (docs/bus.md, delivery modes: a SIGKILLed
        // reader's resources stay until cleanup, and RetryUntilDelivered waits for them).
        .enable_safe_overflow_for_requests(true)
        .enable_safe_overflow_for_responses(true)
        // A request whose client gave up (dropped its pending response) is not served.
        .enable_fire_and_forget_requests(false)
        .max_active_requests_per_client(MAX_ACTIVE_REQUESTS_PER_CLIENT)
        .max_response_buffer_size(1)
        .max_borrowed_responses_per_pending_response(1)
        .max_loaned_requests(1)
        .max_servers(MAX_SERVERS)
        .max_clients(MAX_CLIENTS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| BusError::iceoryx("request-response service", name.as_str(), e))
}

fn open_event(bus: &Bus, event: &str) -> Result<EventFactory<ipc::Service>, BusError> {
    let name = bus.iceoryx_service_name(event)?;
    bus.node()
        .service_builder(&name)
        .event()
        .max_notifiers(MAX_CLIENTS + MAX_SERVERS)
        .max_listeners(MAX_CLIENTS + MAX_SERVERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| BusError::iceoryx("event service", name.as_str(), e))
}

fn check_size(service: &str, len: usize) -> Result<(), BusError> {
    if len > MAX_REQUEST_RESPONSE_BYTES {
        return Err(BusError::Oversized {
            service: service.to_owned(),
            len,
            max: MAX_REQUEST_RESPONSE_BYTES,
        });
    }
    Ok(())
}

/// Answers the requests of one service. Implements [`Wakeable`]: put it in the
/// [`event_loop`](crate::event_loop)'s inputs and call [`Self::serve_pending`] on its wake.
pub struct RequestServer {
    server: Server<ipc::Service, [u8], (), [u8], ()>,
    /// Woken by clients' request notifications.
    listener: Listener<ipc::Service>,
    /// Wakes the clients once a response is out.
    notifier: Notifier<ipc::Service>,
    service: String,
}

impl RequestServer {
    /// Answers every pending request with `answer(request_bytes)`; returns how many were
    /// answered. `None` declines a request: no response is sent and the client, seeing the
    /// request dropped, returns `Ok(None)` without waiting for its timeout. A response
    /// larger than [`MAX_REQUEST_RESPONSE_BYTES`] is declined the same way and logged.
    pub fn serve_pending(
        &self,
        mut answer: impl FnMut(&[u8]) -> Option<Vec<u8>>,
    ) -> Result<usize, BusError> {
        let (mut received, mut answered) = (0, 0);
        while let Some(request) = self
            .server
            .receive()
            .map_err(|e| BusError::iceoryx("receive request", &self.service, e))?
        {
            received += 1;
            let Some(response) = answer(request.payload()) else {
                continue;
            };
            if let Err(error) = check_size(&self.service, response.len()) {
                tracing::warn!("{error}; request declined");
                continue;
            }
            let loaned = request
                .loan_slice_uninit(response.len())
                .map_err(|e| BusError::iceoryx("loan response", &self.service, e))?;
            loaned
                .write_from_slice(&response)
                .send()
                .map_err(|e| BusError::iceoryx("send response", &self.service, e))?;
            answered += 1;
        }
        // Declined requests wake their clients too: they see the request dropped at once.
        if received > 0 {
            self.notifier
                .notify()
                .map_err(|e| BusError::iceoryx("notify", &self.service, e))?;
        }
        Ok(answered)
    }

    /// `<domain>/<service>`.
    pub fn service(&self) -> &str {
        &self.service
    }
}

impl Wakeable for RequestServer {
    fn wakeup_listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }
}

/// Sends requests to the servers of one service.
pub struct RequestClient {
    client: Client<ipc::Service, [u8], (), [u8], ()>,
    /// Wakes the servers.
    notifier: Notifier<ipc::Service>,
    /// Woken by servers' response notifications.
    listener: Listener<ipc::Service>,
    service: String,
}

impl RequestClient {
    /// Sends one request and waits for its response up to `timeout`. `Ok(None)` when no
    /// server answered in time: none is running, it died mid-request, or it declined. It
    /// never blocks past `timeout`; it sleeps on an event between checks (no busy wait).
    /// With two servers (during a replacement) the first response wins.
    pub fn request(&self, bytes: &[u8], timeout: Duration) -> Result<Option<Vec<u8>>, BusError> {
        let deadline = Instant::now() + timeout;
        check_size(&self.service, bytes.len())?;
        // Forget response wake-ups meant for earlier requests.
        self.listener
            .try_wait(|_| {})
            .map_err(|e| BusError::iceoryx("listener wait", &self.service, e))?;
        let pending = self
            .client
            .loan_slice_uninit(bytes.len())
            .map_err(|e| BusError::iceoryx("loan request", &self.service, e))?
            .write_from_slice(bytes)
            .send()
            .map_err(|e| BusError::iceoryx("send request", &self.service, e))?;
        if pending.number_of_server_connections() == 0 {
            return Ok(None);
        }
        self.notifier
            .notify()
            .map_err(|e| BusError::iceoryx("notify", &self.service, e))?;
        loop {
            if let Some(response) = pending
                .receive()
                .map_err(|e| BusError::iceoryx("receive response", &self.service, e))?
            {
                return Ok(Some(response.payload().to_vec()));
            }
            if !pending.is_connected() {
                return Ok(None);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            // A response sent after the check above has its wake-up pending: no lost wake.
            self.listener
                .timed_wait(|_| {}, (deadline - now).min(CLIENT_RECHECK))
                .map_err(|e| BusError::iceoryx("listener wait", &self.service, e))?;
        }
    }

    /// `<domain>/<service>`.
    pub fn service(&self) -> &str {
        &self.service
    }
}

impl Bus {
    /// A server of request-response service `service` (e.g. `graph/snapshot`).
    pub fn request_server(&self, service: &str) -> Result<RequestServer, BusError> {
        let full = self.service_name(service);
        let server = open_service(self, service)?
            .server_builder()
            .initial_max_slice_len(INITIAL_SLICE_BYTES)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| BusError::iceoryx("server creation", &full, e))?;
        let listener = open_event(self, service)?
            .listener_builder()
            .create()
            .map_err(|e| BusError::iceoryx("listener creation", &full, e))?;
        let notifier = open_event(self, &responses_event_name(service))?
            .notifier_builder()
            .create()
            .map_err(|e| BusError::iceoryx("notifier creation", &full, e))?;
        Ok(RequestServer {
            server,
            listener,
            notifier,
            service: full,
        })
    }

    /// A client of request-response service `service`.
    pub fn request_client(&self, service: &str) -> Result<RequestClient, BusError> {
        let full = self.service_name(service);
        let client = open_service(self, service)?
            .client_builder()
            .initial_max_slice_len(INITIAL_SLICE_BYTES)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| BusError::iceoryx("client creation", &full, e))?;
        let notifier = open_event(self, service)?
            .notifier_builder()
            .create()
            .map_err(|e| BusError::iceoryx("notifier creation", &full, e))?;
        let listener = open_event(self, &responses_event_name(service))?
            .listener_builder()
            .create()
            .map_err(|e| BusError::iceoryx("listener creation", &full, e))?;
        Ok(RequestClient {
            client,
            notifier,
            listener,
            service: full,
        })
    }
}
