//! Zero-copy channels for the fixed-layout payloads (`sensor/rgbd`, `map/occupancy`).

use std::mem::MaybeUninit;

use cgfm_wire::FixedPayload;
use cgfm_wire::map::OccupancyGrid;
use cgfm_wire::sensor::RgbdFrame;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ZeroCopySend;
use iceoryx2::sample::Sample;
use iceoryx2::service::ipc;

use crate::{Bus, BusError, MAX_NODES, MAX_PUBLISHERS, MAX_SUBSCRIBERS, Wakeable};

/// Shared-memory wrapper that lets iceoryx2 carry a `cgfm-wire` layout (the orphan rule
/// forbids implementing iceoryx2's trait on wire's types directly; wire stays free of
/// iceoryx2).
#[repr(transparent)]
pub struct Shm<T>(pub T);

impl<T: FixedPayload> std::fmt::Debug for Shm<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never dump megabytes of pixels into a log line.
        write!(f, "Shm<{}>", T::TYPE_NAME)
    }
}

// SAFETY: `RgbdFrame` is `#[repr(C)]`, fixed-size and contains only integers, floats and
// arrays of them (no pointers, references or heap handles), so its bytes mean the same
// in every process; `Shm` is `repr(transparent)` over it. The type name is versioned.
#[allow(unsafe_code)]
unsafe impl ZeroCopySend for Shm<RgbdFrame> {
    unsafe fn type_name() -> &'static str {
        RgbdFrame::TYPE_NAME
    }
}

// SAFETY: as for `RgbdFrame`: `#[repr(C)]`, fixed-size, only integers, floats and arrays.
#[allow(unsafe_code)]
unsafe impl ZeroCopySend for Shm<OccupancyGrid> {
    unsafe fn type_name() -> &'static str {
        OccupancyGrid::TYPE_NAME
    }
}

fn open_service<T: FixedPayload>(
    bus: &Bus,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, Shm<T>, ()>,
    BusError,
>
where
    Shm<T>: ZeroCopySend,
{
    let name = bus.iceoryx_service_name(T::CHANNEL.name)?;
    if T::CHANNEL.delivery != cgfm_wire::Delivery::LatestOnly {
        return Err(BusError::iceoryx(
            "service configuration",
            name.as_str(),
            "zero-copy payloads travel latest-only; the channel asks for another mode",
        ));
    }
    // LatestOnly: one buffered sample per reader, overwritten when the reader is slow;
    // two borrowed so `latest()` can take the next sample before releasing the previous.
    bus.node()
        .service_builder(&name)
        .publish_subscribe::<Shm<T>>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| BusError::iceoryx("publish-subscribe service", name.as_str(), e))
}

/// Writes fixed-layout payloads straight into shared memory.
pub struct FramePublisher<T: FixedPayload>
where
    Shm<T>: ZeroCopySend,
{
    publisher: Publisher<ipc::Service, Shm<T>, ()>,
    notifier: Notifier<ipc::Service>,
    service: String,
}

impl<T: FixedPayload> FramePublisher<T>
where
    Shm<T>: ZeroCopySend,
{
    /// Loans a sample, zero-fills it, lets `write` fill it in place, then sends it and
    /// wakes the readers. Returns what `write` returned. Zero-filling (≈ 2 MiB memset for
    /// a frame) is what makes handing out `&mut T` sound without building a value first.
    pub fn publish_with<R>(&self, write: impl FnOnce(&mut T) -> R) -> Result<R, BusError> {
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| BusError::iceoryx("loan", &self.service, e))?;
        let slot: &mut MaybeUninit<Shm<T>> = sample.payload_mut();
        // SAFETY: `Shm<T>: ZeroCopySend` is implemented only for wire layouts made of
        // integers, floats and arrays of them (see the impls above), for which the
        // all-zero bit pattern is a valid value. After `write_bytes` the slot is fully
        // initialised, so `assume_init_mut` is sound.
        #[allow(unsafe_code)]
        let value = unsafe {
            std::ptr::write_bytes(slot.as_mut_ptr(), 0, 1);
            slot.assume_init_mut()
        };
        let result = write(&mut value.0);
        // SAFETY: the payload was fully initialised above.
        #[allow(unsafe_code)]
        let sample = unsafe { sample.assume_init() };
        sample
            .send()
            .map_err(|e| BusError::iceoryx("send", &self.service, e))?;
        self.notifier
            .notify()
            .map_err(|e| BusError::iceoryx("notify", &self.service, e))?;
        Ok(result)
    }
}

/// A received fixed-layout sample, read in place in shared memory.
pub struct FrameSample<T: FixedPayload>
where
    Shm<T>: ZeroCopySend,
{
    sample: Sample<ipc::Service, Shm<T>, ()>,
}

impl<T: FixedPayload> std::ops::Deref for FrameSample<T>
where
    Shm<T>: ZeroCopySend,
{
    type Target = T;

    fn deref(&self) -> &T {
        &self.sample.payload().0
    }
}

/// Reads the newest fixed-layout sample of a LatestOnly channel.
pub struct FrameSubscriber<T: FixedPayload>
where
    Shm<T>: ZeroCopySend,
{
    subscriber: Subscriber<ipc::Service, Shm<T>, ()>,
    listener: Listener<ipc::Service>,
    service: String,
    skipped: std::cell::Cell<u64>,
}

impl<T: FixedPayload> FrameSubscriber<T>
where
    Shm<T>: ZeroCopySend,
{
    /// The newest sample not yet taken, if any; older pending samples are skipped.
    pub fn latest(&self) -> Result<Option<FrameSample<T>>, BusError> {
        let mut newest = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| BusError::iceoryx("receive", &self.service, e))?
        {
            if newest.replace(FrameSample { sample }).is_some() {
                self.skipped.set(self.skipped.get() + 1);
            }
        }
        Ok(newest)
    }

    /// Samples this reader dropped because a newer one was pending.
    pub fn skipped(&self) -> u64 {
        self.skipped.get()
    }
}

impl<T: FixedPayload> Wakeable for FrameSubscriber<T>
where
    Shm<T>: ZeroCopySend,
{
    fn wakeup_listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }
}

impl Bus {
    /// A zero-copy publisher on `T`'s channel.
    pub fn frame_publisher<T: FixedPayload>(&self) -> Result<FramePublisher<T>, BusError>
    where
        Shm<T>: ZeroCopySend,
    {
        let service = self.service_name(T::CHANNEL.name);
        let publisher = open_service::<T>(self)?
            .publisher_builder()
            .max_loaned_samples(1)
            .create()
            .map_err(|e| BusError::iceoryx("publisher creation", &service, e))?;
        let notifier = self
            .wakeup_service(T::CHANNEL.name)?
            .notifier_builder()
            .create()
            .map_err(|e| BusError::iceoryx("notifier creation", &service, e))?;
        Ok(FramePublisher {
            publisher,
            notifier,
            service,
        })
    }

    /// A zero-copy, latest-only subscriber on `T`'s channel.
    pub fn frame_subscriber<T: FixedPayload>(&self) -> Result<FrameSubscriber<T>, BusError>
    where
        Shm<T>: ZeroCopySend,
    {
        let service = self.service_name(T::CHANNEL.name);
        let subscriber = open_service::<T>(self)?
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| BusError::iceoryx("subscriber creation", &service, e))?;
        let listener = self
            .wakeup_service(T::CHANNEL.name)?
            .listener_builder()
            .create()
            .map_err(|e| BusError::iceoryx("listener creation", &service, e))?;
        Ok(FrameSubscriber {
            subscriber,
            listener,
            service,
            skipped: std::cell::Cell::new(0),
        })
    }
}
