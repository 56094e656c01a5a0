//! Typed publishers and subscribers with event notification and sequence tracking.

use std::cell::Cell;
use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use shared_types::Message;

use crate::config::{Overflow, TopicConfig};
use crate::{IoxService, TransportError};

/// A received sample: a read-only view into shared memory, released when dropped.
pub type Sample<T> = iceoryx2::sample::Sample<IoxService, T, ()>;

fn port_err(topic: &str, operation: &'static str, e: impl core::fmt::Debug) -> TransportError {
    TransportError::Port {
        topic: topic.to_string(),
        operation,
        message: format!("{e:?}"),
    }
}

/// The two iceoryx2 services of one topic: the data (publish-subscribe) and the wake-up
/// (event) service, both under the topic's service name.
pub(crate) struct TopicServices<T: Message> {
    pub(crate) topic: String,
    pub(crate) config: TopicConfig,
    pub(crate) data: publish_subscribe::PortFactory<IoxService, T, ()>,
    pub(crate) event: event::PortFactory<IoxService>,
}

impl<T: Message> TopicServices<T> {
    pub(crate) fn open(
        node: &Node<IoxService>,
        topic: &str,
        service: &str,
        config: &TopicConfig,
    ) -> Result<Self, TransportError> {
        if config.type_name != T::TYPE_NAME {
            return Err(TransportError::TypeMismatch {
                topic: topic.into(),
                configured: config.type_name.clone(),
                used: T::TYPE_NAME,
            });
        }
        let service_err = |what: &str, e: &dyn core::fmt::Debug| TransportError::Service {
            topic: topic.into(),
            service: service.into(),
            message: format!("{what}: {e:?}"),
        };
        let name: ServiceName = service
            .try_into()
            .map_err(|e| service_err("invalid service name", &e))?;
        let data = node
            .service_builder(&name)
            .publish_subscribe::<T>()
            .history_size(config.history)
            .subscriber_max_buffer_size(config.subscriber_buffer)
            .subscriber_max_borrowed_samples(config.subscriber_max_borrowed)
            .max_publishers(config.max_publishers)
            .max_subscribers(config.max_subscribers)
            .max_nodes(config.max_nodes)
            .enable_safe_overflow(config.overflow == Overflow::OverwriteOldest)
            .open_or_create()
            .map_err(|e| service_err("cannot open or create the data service", &e))?;
        let event = node
            .service_builder(&name)
            .event()
            .max_notifiers(config.max_publishers)
            .max_listeners(config.max_subscribers)
            .max_nodes(config.max_nodes)
            .open_or_create()
            .map_err(|e| service_err("cannot open or create the event service", &e))?;
        Ok(Self {
            topic: topic.into(),
            config: config.clone(),
            data,
            event,
        })
    }
}

/// Opens a subscriber on an explicit service (for tools such as the supervisor that are not a
/// pipeline process); `topic` is used in errors only.
pub fn open_subscriber<T: Message>(
    node: &Node<IoxService>,
    topic: &str,
    service: &str,
    config: &TopicConfig,
) -> Result<Subscriber<T>, TransportError> {
    Subscriber::new(
        &TopicServices::open(node, topic, service, config)?,
        Arc::new(AtomicU64::new(0)),
    )
}

/// Opens a publisher on an explicit service (for tools); `topic` is used in errors only.
pub fn open_publisher<T: Message>(
    node: &Node<IoxService>,
    topic: &str,
    service: &str,
    config: &TopicConfig,
) -> Result<Publisher<T>, TransportError> {
    Publisher::new(&TopicServices::open(node, topic, service, config)?)
}

/// A typed publisher of one topic.
///
/// Each sent sample gets the next per-publisher sequence number and wakes the subscribers'
/// event loops.
pub struct Publisher<T: Message> {
    topic: String,
    publisher: IoxPublisher<IoxService, T, ()>,
    notifier: Notifier<IoxService>,
    next_sequence: Cell<u64>,
}

impl<T: Message> core::fmt::Debug for Publisher<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Publisher")
            .field("topic", &self.topic)
            .field("type", &T::TYPE_NAME)
            .field("next_sequence", &self.next_sequence.get())
            .finish()
    }
}

impl<T: Message> Publisher<T> {
    pub(crate) fn new(services: &TopicServices<T>) -> Result<Self, TransportError> {
        let topic = services.topic.clone();
        let strategy = match services.config.overflow {
            Overflow::Block => BackpressureStrategy::RetryUntilDelivered,
            Overflow::OverwriteOldest | Overflow::DiscardNewest => {
                BackpressureStrategy::DiscardData
            }
        };
        let publisher = services
            .data
            .publisher_builder()
            .max_loaned_samples(services.config.publisher_max_loaned)
            .backpressure_strategy(strategy)
            .create()
            .map_err(|e| port_err(&topic, "create publisher", e))?;
        let notifier = services
            .event
            .notifier_builder()
            .create()
            .map_err(|e| port_err(&topic, "create notifier", e))?;
        Ok(Self {
            topic,
            publisher,
            notifier,
            next_sequence: Cell::new(0),
        })
    }

    /// The topic key.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// The sequence number the next sent sample will carry.
    pub fn next_sequence(&self) -> u64 {
        self.next_sequence.get()
    }

    /// Loans a sample in shared memory to be written in place.
    ///
    /// The sample is not cleared: it holds the bytes of whichever sample last used that
    /// memory (valid, since messages are `Pod`). Write every field the receiver reads, or
    /// use [`Publisher::loan_zeroed`]. The header's `sequence` is set on send.
    pub fn loan(&self) -> Result<Loan<'_, T>, TransportError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| port_err(&self.topic, "loan", e))?;
        // SAFETY: `T: Pod`, so every bit pattern of the (always mapped, hence initialised)
        // shared memory is a valid `T`.
        let sample = unsafe { sample.assume_init() };
        Ok(Loan {
            sample,
            publisher: self,
        })
    }

    /// Loans a sample and zeroes it in place (no stack temporary).
    pub fn loan_zeroed(&self) -> Result<Loan<'_, T>, TransportError> {
        let mut loan = self.loan()?;
        bytemuck::bytes_of_mut(loan.sample.payload_mut()).fill(0);
        Ok(loan)
    }

    /// Loans a zeroed sample, lets `fill` write it, sends it; returns its sequence number.
    pub fn publish_with(&self, fill: impl FnOnce(&mut T)) -> Result<u64, TransportError> {
        let mut loan = self.loan_zeroed()?;
        fill(&mut loan);
        loan.send()
    }
}

/// A sample loaned from a [`Publisher`], written in place, then [`Loan::send`]t.
pub struct Loan<'p, T: Message> {
    sample: SampleMut<IoxService, T, ()>,
    publisher: &'p Publisher<T>,
}

impl<T: Message> core::fmt::Debug for Loan<'_, T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Loan")
            .field("topic", &self.publisher.topic)
            .finish()
    }
}

impl<T: Message> core::ops::Deref for Loan<'_, T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.sample.payload()
    }
}

impl<T: Message> core::ops::DerefMut for Loan<'_, T> {
    fn deref_mut(&mut self) -> &mut T {
        self.sample.payload_mut()
    }
}

impl<T: Message> Loan<'_, T> {
    /// Stamps the sequence number, delivers the sample and wakes the subscribers.
    /// Returns the sample's sequence number.
    pub fn send(mut self) -> Result<u64, TransportError> {
        let seq = self.publisher.next_sequence.get();
        self.sample.payload_mut().header_mut().sequence = seq;
        self.deliver()?;
        Ok(seq)
    }

    /// Delivers the sample with its header exactly as written (the sequence number too) and
    /// wakes the subscribers. For replaying recorded data, where downstream must see the
    /// original sequence numbers; a live publisher uses [`Loan::send`].
    pub fn send_as_recorded(self) -> Result<u64, TransportError> {
        let seq = self.header().sequence;
        self.deliver()?;
        Ok(seq)
    }

    /// Fills the sample from recorded wire bytes (see [`Message::wire_bytes`]): the bytes
    /// are copied to the start of the payload and the rest is zeroed. Fails when `bytes` is
    /// longer than the type.
    pub fn fill_from_wire(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        let topic = &self.publisher.topic;
        let dst = bytemuck::bytes_of_mut(self.sample.payload_mut());
        if bytes.len() > dst.len() {
            return Err(TransportError::Port {
                topic: topic.clone(),
                operation: "fill from wire bytes",
                message: format!(
                    "{} bytes do not fit {} ({} bytes)",
                    bytes.len(),
                    T::TYPE_NAME,
                    dst.len()
                ),
            });
        }
        dst[..bytes.len()].copy_from_slice(bytes);
        dst[bytes.len()..].fill(0);
        Ok(())
    }

    fn deliver(self) -> Result<(), TransportError> {
        let p = self.publisher;
        self.sample
            .send()
            .map_err(|e| port_err(&p.topic, "send", e))?;
        p.next_sequence.set(p.next_sequence.get() + 1);
        p.notifier
            .notify()
            .map_err(|e| port_err(&p.topic, "notify", e))?;
        Ok(())
    }
}

/// Something the event loop can wait on.
pub trait Input {
    /// The listener woken when new data arrives.
    fn listener(&self) -> &Listener<IoxService>;
    /// The topic key, for logs.
    fn topic(&self) -> &str;
    /// Consumes pending wake-ups so that the loop does not spin.
    fn drain_wakeups(&self) {
        let _ = self.listener().try_wait(|_| {});
    }
}

/// A typed subscriber of one topic that counts samples lost to sequence gaps.
pub struct Subscriber<T: Message> {
    topic: String,
    subscriber: IoxSubscriber<IoxService, T, ()>,
    listener: Listener<IoxService>,
    last_sequence: std::cell::RefCell<HashMap<iceoryx2::identifiers::UniquePublisherId, u64>>,
    /// Samples lost on this subscriber.
    dropped: Cell<u64>,
    /// The process-wide count this subscriber also adds to (reported in the heartbeat).
    process_dropped: Arc<AtomicU64>,
}

impl<T: Message> core::fmt::Debug for Subscriber<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Subscriber")
            .field("topic", &self.topic)
            .field("type", &T::TYPE_NAME)
            .field("dropped", &self.dropped())
            .finish()
    }
}

impl<T: Message> Subscriber<T> {
    pub(crate) fn new(
        services: &TopicServices<T>,
        dropped: Arc<AtomicU64>,
    ) -> Result<Self, TransportError> {
        let topic = services.topic.clone();
        let subscriber = services
            .data
            .subscriber_builder()
            .buffer_size(services.config.subscriber_buffer)
            .create()
            .map_err(|e| port_err(&topic, "create subscriber", e))?;
        let listener = services
            .event
            .listener_builder()
            .create()
            .map_err(|e| port_err(&topic, "create listener", e))?;
        Ok(Self {
            topic,
            subscriber,
            listener,
            last_sequence: Default::default(),
            dropped: Cell::new(0),
            process_dropped: dropped,
        })
    }

    /// The next unread sample, if any.
    pub fn receive(&self) -> Result<Option<Sample<T>>, TransportError> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|e| port_err(&self.topic, "receive", e))?;
        if let Some(s) = &sample {
            self.track(s.header().publisher_id(), s.payload().header().sequence);
        }
        Ok(sample)
    }

    /// Reads everything pending and returns only the newest sample (older ones are released
    /// unread, which is what a process that only needs the latest state wants).
    pub fn receive_latest(&self) -> Result<Option<Sample<T>>, TransportError> {
        let mut latest = None;
        while let Some(s) = self.receive()? {
            latest = Some(s);
        }
        Ok(latest)
    }

    /// Samples this subscriber has seen missing (sequence gaps within one publisher's
    /// stream: lost to overflow or never delivered) so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.get()
    }

    /// The topic key.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    fn track(&self, publisher: iceoryx2::identifiers::UniquePublisherId, seq: u64) {
        let mut map = self.last_sequence.borrow_mut();
        if let Some(last) = map.insert(publisher, seq)
            && seq > last + 1
        {
            let lost = seq - last - 1;
            self.dropped.set(self.dropped.get() + lost);
            self.process_dropped.fetch_add(lost, Ordering::Relaxed);
        }
        // Publishers come and go with restarts; forget the oldest ones beyond a bound.
        if map.len() > 64 {
            map.clear();
            map.insert(publisher, seq);
        }
    }
}

impl<T: Message> Input for Subscriber<T> {
    fn listener(&self) -> &Listener<IoxService> {
        &self.listener
    }
    fn topic(&self) -> &str {
        &self.topic
    }
}
