//! Channels of variable messages: enveloped bincode bytes in an iceoryx2 `[u8]` slice.

use std::collections::HashMap;
use std::marker::PhantomData;
use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

use cgfm_wire::{Channel, DecodeError, Delivery, Message};
use iceoryx2::port::BackpressureAction;
use iceoryx2::port::SendError;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::AllocationStrategy;
use iceoryx2::service::ipc;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;

use crate::{Bus, BusError, MAX_HEARTBEAT_PUBLISHERS, MAX_NODES, MAX_PUBLISHERS, MAX_SUBSCRIBERS};
use crate::{Wakeable, status_channel};

/// Buffered samples per reader on a LatestOnly message channel: a heartbeat reader that
/// wakes every 20 ms sees each of several 100 ms heartbeats without any queueing cost.
const LATEST_ONLY_MESSAGE_BUFFER: usize = 4;
/// Slice length a publisher allocates first; grows by powers of two for bigger messages.
const INITIAL_SLICE_BYTES: usize = 4096;

fn buffer_len(delivery: Delivery) -> usize {
    match delivery {
        Delivery::LatestOnly => LATEST_ONLY_MESSAGE_BUFFER,
        Delivery::Lossless { queue_len, .. } => queue_len.max(1),
    }
}

fn open_service(
    bus: &Bus,
    channel: Channel,
) -> Result<PortFactory<ipc::Service, [u8], ()>, BusError> {
    let name = bus.iceoryx_service_name(channel.name)?;
    let max_publishers = if status_channel(channel) {
        MAX_HEARTBEAT_PUBLISHERS
    } else {
        MAX_PUBLISHERS
    };
    bus.node()
        .service_builder(&name)
        .publish_subscribe::<[u8]>()
        .enable_safe_overflow(channel.delivery == Delivery::LatestOnly)
        .subscriber_max_buffer_size(buffer_len(channel.delivery))
        .subscriber_max_borrowed_samples(2)
        .history_size(0)
        .max_publishers(max_publishers)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| BusError::iceoryx("publish-subscribe service", name.as_str(), e))
}

/// How long a Lossless writer, once it gave up on a reader whose queue stayed full for
/// `max_block_ms`, drops messages for that reader at once instead of waiting again:
/// a reader that stopped reading (SIGSTOP, a debugger, a stuck handler) costs the writer
/// at most `max_block_ms` per `STALL_HOLD + max_block_ms`, not `max_block_ms` per message
/// (which would slow the writer, and every stage downstream of it, to 1 / `max_block_ms`).
/// Messages for the reader that find room in its queue are delivered as always.
pub const STALL_HOLD: Duration = Duration::from_millis(1000);

/// The readers of one publisher that were given up on, and when.
#[derive(Default)]
struct StalledReaders {
    since: Mutex<HashMap<u128, Instant>>,
}

impl StalledReaders {
    /// What to do about reader `receiver` whose queue has been full for `waited`.
    fn action(&self, receiver: u128, waited: Duration, max_block: Duration) -> BackpressureAction {
        let mut since = self.since.lock().unwrap_or_else(PoisonError::into_inner);
        let now = Instant::now();
        since.retain(|_, t| now.duration_since(*t) < STALL_HOLD);
        if since.contains_key(&receiver) {
            return BackpressureAction::DiscardDataAndFail;
        }
        if waited < max_block {
            drop(since);
            std::thread::sleep(Duration::from_micros(200));
            BackpressureAction::Retry
        } else {
            since.insert(receiver, now);
            BackpressureAction::DiscardDataAndFail
        }
    }
}

/// Publishes already-enveloped bytes on one channel.
pub struct BytesPublisher {
    publisher: Publisher<ipc::Service, [u8], ()>,
    notifier: Notifier<ipc::Service>,
    channel: Channel,
    service: String,
}

impl BytesPublisher {
    /// Copies `bytes` into a loaned slice, sends it and wakes the readers. On a Lossless
    /// channel a full reader is waited for at most `max_block_ms`, then skipped and
    /// [`BusError::Undelivered`] returned; every other reader still got the message.
    pub fn publish(&self, bytes: &[u8]) -> Result<(), BusError> {
        let sample = self
            .publisher
            .loan_slice_uninit(bytes.len())
            .map_err(|e| BusError::iceoryx("loan", &self.service, e))?;
        let sample = sample.write_from_slice(bytes);
        let sent = sample.send();
        // Wake readers even when one of them was skipped: the others have data.
        self.notifier
            .notify()
            .map_err(|e| BusError::iceoryx("notify", &self.service, e))?;
        match (sent, self.channel.delivery) {
            (Ok(_), _) => Ok(()),
            (Err(SendError::UnableToDeliver), Delivery::Lossless { max_block_ms, .. }) => {
                Err(BusError::Undelivered {
                    service: self.service.clone(),
                    max_block_ms,
                })
            }
            (Err(e), _) => Err(BusError::iceoryx("send", &self.service, e)),
        }
    }

    pub fn channel(&self) -> Channel {
        self.channel
    }
}

/// Receives enveloped bytes from one channel, oldest first.
pub struct BytesSubscriber {
    subscriber: Subscriber<ipc::Service, [u8], ()>,
    listener: Listener<ipc::Service>,
    channel: Channel,
    service: String,
}

impl BytesSubscriber {
    /// Hands every pending message to `each`, oldest first; returns how many.
    pub fn receive_all(&self, mut each: impl FnMut(&[u8])) -> Result<usize, BusError> {
        let mut count = 0;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(|e| BusError::iceoryx("receive", &self.service, e))?
        {
            each(sample.payload());
            count += 1;
        }
        Ok(count)
    }

    pub fn channel(&self) -> Channel {
        self.channel
    }
}

impl Wakeable for BytesSubscriber {
    fn wakeup_listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }
}

/// A typed publisher: encodes `M` into its envelope.
pub struct MessagePublisher<M: Message> {
    bytes: BytesPublisher,
    _message: PhantomData<fn(&M)>,
}

impl<M: Message> MessagePublisher<M> {
    pub fn publish(&self, message: &M) -> Result<(), BusError> {
        let bytes = cgfm_wire::encode(message)
            .map_err(|e| BusError::iceoryx("encode", &self.bytes.service, e))?;
        self.bytes.publish(&bytes)
    }
}

/// A typed subscriber: each pending message decoded, or the typed reason it could not be.
pub struct MessageSubscriber<M: Message> {
    bytes: BytesSubscriber,
    _message: PhantomData<fn() -> M>,
}

impl<M: Message> MessageSubscriber<M> {
    /// Hands every pending message to `each`, oldest first; returns how many.
    pub fn receive_all(
        &self,
        mut each: impl FnMut(Result<M, DecodeError>),
    ) -> Result<usize, BusError> {
        self.bytes
            .receive_all(|bytes| each(cgfm_wire::decode::<M>(bytes)))
    }
}

impl<M: Message> Wakeable for MessageSubscriber<M> {
    fn wakeup_listener(&self) -> &Listener<ipc::Service> {
        self.bytes.wakeup_listener()
    }
}

impl Bus {
    /// A publisher of enveloped bytes on `channel`, honouring its delivery mode.
    pub fn bytes_publisher(&self, channel: Channel) -> Result<BytesPublisher, BusError> {
        let service = self.service_name(channel.name);
        let factory = open_service(self, channel)?;
        let builder = factory
            .publisher_builder()
            .initial_max_slice_len(INITIAL_SLICE_BYTES)
            .allocation_strategy(AllocationStrategy::PowerOfTwo);
        let builder = match channel.delivery {
            Delivery::LatestOnly => builder,
            Delivery::Lossless { max_block_ms, .. } => {
                let max_block = Duration::from_millis(max_block_ms);
                let stalled = StalledReaders::default();
                // Bounded blocking (see the crate docs): retry a full reader, yielding the
                // CPU, until `max_block` has passed, then drop for that reader and fail.
                // A reader given up on is not waited for again during `STALL_HOLD`.
                builder.set_backpressure_handler(move |info: &iceoryx2::port::BackpressureInfo| {
                    stalled.action(info.receiver_port_id, info.elapsed_time, max_block)
                })
            }
        };
        let publisher = builder
            .create()
            .map_err(|e| BusError::iceoryx("publisher creation", &service, e))?;
        let notifier = self
            .wakeup_service(channel.name)?
            .notifier_builder()
            .create()
            .map_err(|e| BusError::iceoryx("notifier creation", &service, e))?;
        Ok(BytesPublisher {
            publisher,
            notifier,
            channel,
            service,
        })
    }

    /// A subscriber of enveloped bytes on `channel`.
    pub fn bytes_subscriber(&self, channel: Channel) -> Result<BytesSubscriber, BusError> {
        let service = self.service_name(channel.name);
        let subscriber = open_service(self, channel)?
            .subscriber_builder()
            .buffer_size(buffer_len(channel.delivery))
            .create()
            .map_err(|e| BusError::iceoryx("subscriber creation", &service, e))?;
        let listener = self
            .wakeup_service(channel.name)?
            .listener_builder()
            .create()
            .map_err(|e| BusError::iceoryx("listener creation", &service, e))?;
        Ok(BytesSubscriber {
            subscriber,
            listener,
            channel,
            service,
        })
    }

    /// A typed publisher on `M`'s channel.
    pub fn publisher<M: Message>(&self) -> Result<MessagePublisher<M>, BusError> {
        Ok(MessagePublisher {
            bytes: self.bytes_publisher(M::CHANNEL)?,
            _message: PhantomData,
        })
    }

    /// A typed subscriber on `M`'s channel.
    pub fn subscriber<M: Message>(&self) -> Result<MessageSubscriber<M>, BusError> {
        Ok(MessageSubscriber {
            bytes: self.bytes_subscriber(M::CHANNEL)?,
            _message: PhantomData,
        })
    }
}
