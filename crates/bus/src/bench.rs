//! The iceoryx2 half of `cgfm bench bus`: a publisher and a subscriber of raw byte
//! samples that measure one-way latency. The CLI spawns the processes, runs the Unix
//! socket baseline and computes the statistics; only the shared-memory loops live here.
//!
//! A sample is `seq` (u64 LE), `stamp_ns` (u64 LE, CLOCK_MONOTONIC taken just before
//! `send`), then filler bytes all equal to `seq as u8`, so a reader can touch and check
//! every byte. `seq == END_SEQ` ends a run.

use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::AllocationStrategy;
use iceoryx2::service::ipc;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::{Bus, BusError, MAX_NODES, monotonic_now_ns};

/// Bytes before the filler: sequence number and send stamp.
pub const BENCH_HEADER_BYTES: usize = 16;
/// The sequence number of the message that ends a run.
pub const END_SEQ: u64 = u64::MAX;
/// Samples a subscriber may have queued before the oldest is overwritten (and counted
/// lost by its sequence gap): a reader that keeps up never holds more than one.
const BENCH_BUFFER: usize = 4;

/// How a bench subscriber waits for samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WaitMode {
    /// Blocks on the channel's event (a Unix datagram wake-up), as every stage does.
    EventDriven,
    /// Spins on `receive` (one core at 100 %): the floor of what shared memory can give.
    BusyPoll,
}

/// One sample as a bench subscriber saw it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BenchArrival {
    pub seq: u64,
    /// From the send stamp to the sample being available to the reader.
    pub available_ns: u64,
    /// From the send stamp to every byte having been read and checked.
    pub read_ns: u64,
    /// Every filler byte had the expected value.
    pub intact: bool,
}

/// Writes `seq`, then the filler; the stamp is written last, just before sending.
pub fn fill_bench_payload(payload: &mut [u8], seq: u64) {
    payload[..8].copy_from_slice(&seq.to_le_bytes());
    payload[BENCH_HEADER_BYTES..].fill(seq as u8);
}

/// Reads the header of a bench sample and checks every filler byte; `None` when the
/// sample is too short to be one.
pub fn check_bench_payload(payload: &[u8]) -> Option<(u64, u64, bool)> {
    let seq = u64::from_le_bytes(payload.get(..8)?.try_into().ok()?);
    let stamp_ns = u64::from_le_bytes(payload.get(8..16)?.try_into().ok()?);
    let expected = seq as u8;
    // An OR of differences over every byte (no early exit), which the compiler vectorises:
    // the check costs memory bandwidth, not a branch per byte.
    let intact = payload[BENCH_HEADER_BYTES..]
        .iter()
        .fold(0u8, |diff, b| diff | (b ^ expected))
        == 0;
    Some((seq, stamp_ns, intact))
}

fn open_service(
    bus: &Bus,
    service: &str,
    subscribers: usize,
) -> Result<PortFactory<ipc::Service, [u8], ()>, BusError> {
    let name = bus.iceoryx_service_name(service)?;
    bus.node()
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(BENCH_BUFFER)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        .max_publishers(1)
        .max_subscribers(subscribers.max(1))
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| BusError::iceoryx("publish-subscribe service", name.as_str(), e))
}

fn open_event(
    bus: &Bus,
    service: &str,
    subscribers: usize,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, BusError> {
    let name = bus.iceoryx_service_name(service)?;
    bus.node()
        .service_builder(&name)
        .event()
        .max_notifiers(1)
        .max_listeners(subscribers.max(1))
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| BusError::iceoryx("event service", name.as_str(), e))
}

/// The writing end of a bench run.
pub struct BenchPublisher {
    publisher: Publisher<ipc::Service, [u8], ()>,
    notifier: Notifier<ipc::Service>,
    service: String,
}

impl BenchPublisher {
    /// Opens `service` for `subscribers` readers of samples up to `max_bytes`.
    pub fn open(
        bus: &Bus,
        service: &str,
        subscribers: usize,
        max_bytes: usize,
    ) -> Result<Self, BusError> {
        let full = bus.service_name(service);
        let publisher = open_service(bus, service, subscribers)?
            .publisher_builder()
            .initial_max_slice_len(max_bytes.max(BENCH_HEADER_BYTES))
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| BusError::iceoryx("publisher creation", &full, e))?;
        let notifier = open_event(bus, service, subscribers)?
            .notifier_builder()
            .create()
            .map_err(|e| BusError::iceoryx("notifier creation", &full, e))?;
        Ok(Self {
            publisher,
            notifier,
            service: full,
        })
    }

    /// Fills and sends sample `seq` of `bytes` bytes, stamping it just before `send`, then
    /// wakes the readers. Returns the publisher's cost: the time in `send` + `notify`.
    pub fn send(&self, seq: u64, bytes: usize) -> Result<Duration, BusError> {
        let bytes = bytes.max(BENCH_HEADER_BYTES);
        let mut sample = self
            .publisher
            .loan_slice_uninit(bytes)
            .map_err(|e| BusError::iceoryx("loan", &self.service, e))?;
        let slot: &mut [MaybeUninit<u8>] = sample.payload_mut();
        // SAFETY: `u8` has no invalid bit patterns and no drop glue, so viewing the
        // uninitialised slice as `&mut [u8]` and overwriting every byte before anyone
        // reads it is sound; `fill_bench_payload` writes bytes 0..8 and 16.., the stamp
        // below writes 8..16, so the slice is fully initialised before `assume_init`.
        #[allow(unsafe_code)]
        let payload: &mut [u8] =
            unsafe { std::slice::from_raw_parts_mut(slot.as_mut_ptr().cast::<u8>(), slot.len()) };
        fill_bench_payload(payload, seq);
        let started = Instant::now();
        payload[8..16].copy_from_slice(&monotonic_now_ns().to_le_bytes());
        // SAFETY: every byte was written above.
        #[allow(unsafe_code)]
        let sample = unsafe { sample.assume_init() };
        sample
            .send()
            .map_err(|e| BusError::iceoryx("send", &self.service, e))?;
        self.notifier
            .notify()
            .map_err(|e| BusError::iceoryx("notify", &self.service, e))?;
        Ok(started.elapsed())
    }
}

/// The reading end of a bench run.
pub struct BenchSubscriber {
    subscriber: Subscriber<ipc::Service, [u8], ()>,
    listener: Listener<ipc::Service>,
    service: String,
}

impl BenchSubscriber {
    pub fn open(bus: &Bus, service: &str, subscribers: usize) -> Result<Self, BusError> {
        let full = bus.service_name(service);
        let subscriber = open_service(bus, service, subscribers)?
            .subscriber_builder()
            .buffer_size(BENCH_BUFFER)
            .create()
            .map_err(|e| BusError::iceoryx("subscriber creation", &full, e))?;
        let listener = open_event(bus, service, subscribers)?
            .listener_builder()
            .create()
            .map_err(|e| BusError::iceoryx("listener creation", &full, e))?;
        Ok(Self {
            subscriber,
            listener,
            service: full,
        })
    }

    /// Receives until the end message, or until nothing arrived for `idle`; hands every
    /// sample to `each`. Returns whether the end message was seen.
    pub fn run(
        &self,
        mode: WaitMode,
        idle: Duration,
        mut each: impl FnMut(BenchArrival),
    ) -> Result<bool, BusError> {
        let mut last_activity = Instant::now();
        loop {
            let mut took_any = false;
            while let Some(sample) = self
                .subscriber
                .receive()
                .map_err(|e| BusError::iceoryx("receive", &self.service, e))?
            {
                let available = monotonic_now_ns();
                let Some((seq, stamp_ns, intact)) = check_bench_payload(sample.payload()) else {
                    continue;
                };
                let read = monotonic_now_ns();
                drop(sample);
                if seq == END_SEQ {
                    return Ok(true);
                }
                took_any = true;
                each(BenchArrival {
                    seq,
                    available_ns: available.saturating_sub(stamp_ns),
                    read_ns: read.saturating_sub(stamp_ns),
                    intact,
                });
            }
            if took_any {
                last_activity = Instant::now();
            } else if last_activity.elapsed() >= idle {
                return Ok(false);
            }
            if mode == WaitMode::EventDriven {
                self.listener
                    .timed_wait(|_| {}, idle)
                    .map_err(|e| BusError::iceoryx("listener wait", &self.service, e))?;
            } else {
                std::hint::spin_loop();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn payload_check_sees_every_byte() {
        let mut payload = vec![0u8; 4096];
        fill_bench_payload(&mut payload, 300);
        payload[8..16].copy_from_slice(&77u64.to_le_bytes());
        assert_eq!(check_bench_payload(&payload), Some((300, 77, true)));
        payload[4000] ^= 1;
        assert_eq!(check_bench_payload(&payload), Some((300, 77, false)));
        assert_eq!(check_bench_payload(&payload[..10]), None);
    }
}
