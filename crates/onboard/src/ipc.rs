//! Typed inter-task communication on iceoryx2 0.10: one [`TaskNode`] per task, and for each
//! [`Topic`] a publish-subscribe service paired with an event service, so a waiting task is
//! woken when data arrives (publishing alone wakes nobody).
//!
//! * [`TopicPublisher::send`] validates the message, loans an uninitialised sample in shared
//!   memory, writes it, sends it and notifies the listeners: one copy of the message, into
//!   shared memory, and no allocation.
//! * [`TopicSubscriber`]: [`latest`](TopicSubscriber::latest) (the controller's view: only the
//!   newest matters), [`drain`](TopicSubscriber::drain) (every message in order, e.g. peer
//!   packets, the logger), and [`wait`](TopicSubscriber::wait) /
//!   [`wait_until_ns`](TopicSubscriber::wait_until_ns), which block on the event service and
//!   also report a publisher that was dropped or found dead.
//! * [`cleanup_dead_nodes`] / [`list_nodes`]: iceoryx2's dead-node detection (a node whose
//!   process is gone) and removal of its stale shared-memory resources, so a restarted task can
//!   re-open its services; the dead publishers' listeners get the `PUBLISHER_DEAD` event.
//!
//! Service names are `"{namespace}/v{vehicle}/{topic}"` ([`crate::topics::service_name`]) and
//! `…/event` for the paired event service; tests use a unique namespace. Every limit is set per
//! service ([`Qos`]) and the node uses an explicit default [`Config`], so no config file is read
//! (a missing one would only log a warning and silently give other limits).
//!
//! iceoryx2 ports of `ipc::Service` are neither `Send` nor `Sync`: create the node and its ports
//! on the thread that uses them.

use core::marker::PhantomData;
use core::time::Duration;

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{
    CallbackProgression, Config, Node, NodeBuilder, NodeName, NodeState, ServiceName,
    SignalHandlingMode, ipc,
};

use crate::topics::{Topic, TopicError, service, service_name};

/// The iceoryx2 service variant of every task: inter-process, shared memory.
pub type Service = ipc::Service;

type PubSubFactory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Service, T, ()>;
type EventFactory = iceoryx2::service::port_factory::event::PortFactory<Service>;

/// Event ids of the event service paired with each topic.
pub mod event {
    use iceoryx2::prelude::EventId;

    /// New data was published.
    pub const DATA: EventId = EventId::new(0);
    /// A publisher (its notifier) was dropped: its task ended in order.
    pub const PUBLISHER_DROPPED: EventId = EventId::new(1);
    /// A publisher's node was found dead and cleaned up: its task crashed or was killed.
    pub const PUBLISHER_DEAD: EventId = EventId::new(2);
    /// The largest id in use (kept small: some event back-ends track ids in a bit set).
    pub const MAX: usize = 2;
}

/// Errors of the IPC layer. The iceoryx2 errors are kept as their text (they are only formatted
/// when an error occurs, never on the normal path).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IpcError {
    /// A node or service name iceoryx2 refuses (too long, invalid characters).
    #[error("invalid iceoryx2 name `{name}`: {detail}")]
    Name {
        /// The name.
        name: String,
        /// Why.
        detail: String,
    },
    /// Creating a node, service or port failed.
    #[error("cannot create {what} for `{service}`: {detail}")]
    Setup {
        /// What was being created.
        what: &'static str,
        /// The service (or node) name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// Loaning, sending or notifying failed.
    #[error("cannot send on `{service}`: {detail}")]
    Send {
        /// The service.
        service: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
    /// Receiving or waiting failed.
    #[error("cannot receive on `{service}`: {detail}")]
    Receive {
        /// The service.
        service: &'static str,
        /// iceoryx2's error.
        detail: String,
    },
    /// Listing the nodes failed.
    #[error("cannot list the iceoryx2 nodes: {0}")]
    List(String),
    /// The message failed its validation and was not sent.
    #[error(transparent)]
    Invalid(#[from] TopicError),
}

/// Sizes of one topic's services: chosen per topic in [`Qos::of`], with the reasons there.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples a late-joining subscriber receives at once.
    pub history: usize,
    /// Samples each consuming task's subscriber holds before the oldest is overwritten (safe
    /// overflow).
    pub buffer: usize,
    /// Samples the logger's subscriber holds ([`TaskNode::logger_subscriber_on`]). The logger
    /// drains every 10 ms at nice +10, so on a loaded machine it can be descheduled for far
    /// longer than a consumer's few samples last; replay needs every input it journals.
    pub logger_buffer: usize,
    /// Publishers (a slot of a crashed task stays taken until [`cleanup_dead_nodes`]).
    pub max_publishers: usize,
    /// Subscribers: the consuming task(s), the logger, a spare for tools and tests.
    pub max_subscribers: usize,
}

impl Qos {
    /// The sizes of topic `T`.
    pub fn of<T: Topic>() -> Self {
        Self::of_service(T::SERVICE)
    }

    /// The sizes of the topic with service name `topic` ([`service`]).
    pub fn of_service(topic: &str) -> Self {
        // Two publisher slots where one task publishes: a restarted task can connect before the
        // dead one is cleaned up. Four subscribers: consumer, logger, two spares.
        // The logger holds 64 samples of every topic: 0.64 s at 100 Hz, 1.6 s at 40 Hz. With
        // four subscriber slots and a trajectory's 656 B that is 170 kB for a service; the
        // peer states (128 deep, ~0.8 kB each) take 0.4 MB.
        let base = Self {
            history: 0,
            buffer: 2,
            logger_buffer: 64,
            max_publishers: 2,
            max_subscribers: 4,
        };
        match topic {
            // 100 Hz into the 100 Hz fusion and the logger: a few samples of slack for a late
            // wake-up; history 1 so a (re)started consumer has the newest sample at once.
            service::IMU | service::HW_IMU => Self {
                history: 1,
                buffer: 4,
                ..base
            },
            // 100 Hz into the 40 Hz controller, which takes the newest: ≥ 100/40 = 2.5 samples
            // arrive per control period, 4 leaves margin for a late period; history 1 lets a
            // restarted controller start from the current estimate.
            service::STATE_ESTIMATE => Self {
                history: 1,
                buffer: 4,
                ..base
            },
            // 40 Hz into the 100 Hz PWM thread, newest only. History 0 on purpose: a
            // (re)started sensor task must never apply a command computed before it came up.
            service::PWM_COMMAND => Self {
                history: 0,
                buffer: 2,
                ..base
            },
            // The sensor task's PWM to the motors, which take the newest: 100 Hz plus each
            // control command passed through between two ticks, up to 140 Hz. Buffer 8 for the
            // logger, which drains every 10 ms at normal priority: 2 samples last 14 ms there,
            // less than a late wake-up of the logger (they were overwritten, measured in SIL);
            // 8 last 57 ms. History 0 as above.
            service::HW_MOTORS => Self {
                history: 0,
                buffer: 8,
                ..base
            },
            // 40 Hz to the comm task (predictions) or the ground link (targets), which take the
            // newest. Buffer 8 for the logger: `flight replay` compares every one of them, and
            // 2 last 50 ms there, less than a late wake-up of the logger (one was lost in a
            // 60 s SIL flight); 8 last 200 ms.
            service::PREDICTION | service::CONTROL_TARGET => Self {
                history: 0,
                buffer: 8,
                ..base
            },
            // One message per peer packet (40 Hz each), drained by the controller every 25 ms:
            // room for 2 packets from each of up to 8 peers.
            service::PEER_STATE => Self {
                history: 0,
                buffer: 16,
                // 320 packets/s from 8 peers: 0.4 s for the logger.
                logger_buffer: 128,
                ..base
            },
            // Up to 100 Hz fixes into the 100 Hz EKF: slack for a late wake-up.
            service::POSITION_FIX => Self {
                history: 0,
                buffer: 4,
                ..base
            },
            // Rare and never to be lost; every task may publish a mode change; history so the
            // logger or a restarted task learns the current mode.
            service::FAILSAFE => Self {
                history: 4,
                buffer: 16,
                max_publishers: 4,
                max_subscribers: 6,
                ..base
            },
            // Operator commands come from the ground link and from `flight command`, each
            // answered; rare, never to be lost.
            service::OPERATOR_COMMAND | service::COMMAND_ANSWER => Self {
                history: 0,
                buffer: 8,
                max_publishers: 4,
                max_subscribers: 6,
                ..base
            },
            // The operator's newest target and parameters; history 1 so a restarted control
            // task flies them.
            service::TARGET_REFERENCE | service::PARAMETER_VALUES => Self {
                history: 1,
                buffer: 2,
                ..base
            },
            // 40 Hz to the logger only, which drains every 10 ms: 8 last 200 ms.
            service::CONTROL_STEP => Self {
                history: 0,
                buffer: 8,
                ..base
            },
            // ~1 Hz from each of the three periodic loops to the logger.
            service::LOOP_TIMING => Self {
                history: 0,
                buffer: 8,
                max_publishers: 4,
                ..base
            },
            _ => base,
        }
    }
}

/// The iceoryx2 configuration of every node of this project: the built-in defaults, explicitly
/// (no config file is looked up). Every limit that matters is set per service ([`Qos`]).
pub fn config() -> Config {
    Config::default()
}

fn service_name_of(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| IpcError::Name {
        name: name.to_owned(),
        detail: format!("{e:?}"),
    })
}

/// One task's iceoryx2 node, with the namespace and vehicle its topics live under.
#[derive(Debug)]
pub struct TaskNode {
    node: Node<Service>,
    config: Config,
    namespace: String,
    vehicle: u8,
}

impl TaskNode {
    /// Creates the node `name` (e.g. `"v0/control"`) for vehicle `vehicle` under `namespace`
    /// (usually [`service::ROOT`]). Signals are left to the application
    /// ([`SignalHandlingMode::Disabled`]): the failsafe decides what SIGINT/SIGTERM mean.
    pub fn new(name: &str, namespace: &str, vehicle: u8) -> Result<Self, IpcError> {
        let config = config();
        let node_name = NodeName::new(name).map_err(|e| IpcError::Name {
            name: name.to_owned(),
            detail: format!("{e:?}"),
        })?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Service>()
            .map_err(|e| IpcError::Setup {
                what: "node",
                service: name.to_owned(),
                detail: e.to_string(),
            })?;
        Ok(Self {
            node,
            config,
            namespace: namespace.to_owned(),
            vehicle,
        })
    }

    /// The underlying iceoryx2 node.
    pub fn node(&self) -> &Node<Service> {
        &self.node
    }

    /// The node's name.
    pub fn name(&self) -> &str {
        self.node.name().as_str()
    }

    /// The vehicle this node belongs to.
    pub fn vehicle(&self) -> u8 {
        self.vehicle
    }

    /// The full service name of topic `T` for this node's vehicle.
    pub fn service_name<T: Topic>(&self) -> String {
        service_name(&self.namespace, self.vehicle, T::SERVICE)
    }

    fn open<T: Topic>(
        &self,
        topic: &str,
    ) -> Result<(PubSubFactory<T>, EventFactory, Qos), IpcError> {
        let qos = Qos::of_service(topic);
        let name = service_name(&self.namespace, self.vehicle, topic);
        let pubsub = self
            .node
            .service_builder(&service_name_of(&name)?)
            .publish_subscribe::<T>()
            .history_size(qos.history)
            .subscriber_max_buffer_size(qos.buffer.max(qos.logger_buffer))
            .max_publishers(qos.max_publishers)
            .max_subscribers(qos.max_subscribers)
            // The newest data wins: a full buffer drops its oldest sample, never blocks.
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| IpcError::Setup {
                what: "publish-subscribe service",
                service: name.clone(),
                detail: e.to_string(),
            })?;
        let event_name = format!("{name}{}", service::EVENT_SUFFIX);
        let events = self
            .node
            .service_builder(&service_name_of(&event_name)?)
            .event()
            .event_id_max_value(event::MAX)
            .max_notifiers(qos.max_publishers)
            .max_listeners(qos.max_subscribers)
            .notifier_dropped_event(event::PUBLISHER_DROPPED)
            .notifier_dead_event(event::PUBLISHER_DEAD)
            .disable_notifier_created_event()
            .open_or_create()
            .map_err(|e| IpcError::Setup {
                what: "event service",
                service: event_name.clone(),
                detail: e.to_string(),
            })?;
        Ok((pubsub, events, qos))
    }

    /// A publisher of topic `T` (creating its services if this is the first user).
    pub fn publisher<T: Topic>(&self) -> Result<TopicPublisher<T>, IpcError> {
        self.publisher_on::<T>(T::SERVICE)
    }

    /// A publisher of `T` on another service than its own (the simulated hardware topics
    /// [`service::HW_IMU`], [`service::HW_MOTORS`] carry catalogue types).
    pub fn publisher_on<T: Topic>(&self, topic: &str) -> Result<TopicPublisher<T>, IpcError> {
        let (pubsub, events, _) = self.open::<T>(topic)?;
        let name = service_name(&self.namespace, self.vehicle, topic);
        let publisher = pubsub
            .publisher_builder()
            .create()
            .map_err(|e| IpcError::Setup {
                what: "publisher",
                service: name.clone(),
                detail: e.to_string(),
            })?;
        let notifier = events
            .notifier_builder()
            .default_event_id(event::DATA)
            .create()
            .map_err(|e| IpcError::Setup {
                what: "notifier",
                service: name,
                detail: e.to_string(),
            })?;
        Ok(TopicPublisher {
            publisher,
            notifier,
            seq: 0,
        })
    }

    /// A subscriber of topic `T` (creating its services if this is the first user).
    pub fn subscriber<T: Topic>(&self) -> Result<TopicSubscriber<T>, IpcError> {
        self.subscriber_on::<T>(T::SERVICE)
    }

    /// A subscriber of `T` on another service than its own ([`TaskNode::publisher_on`]).
    pub fn subscriber_on<T: Topic>(&self, topic: &str) -> Result<TopicSubscriber<T>, IpcError> {
        self.subscriber_with::<T>(topic, |qos| qos.buffer)
    }

    /// The logger's subscriber of `T` on `topic`: [`Qos::logger_buffer`] deep, so that a
    /// descheduled logger loses nothing a consumer would still have had.
    pub fn logger_subscriber_on<T: Topic>(
        &self,
        topic: &str,
    ) -> Result<TopicSubscriber<T>, IpcError> {
        self.subscriber_with::<T>(topic, |qos| qos.logger_buffer)
    }

    fn subscriber_with<T: Topic>(
        &self,
        topic: &str,
        buffer: fn(&Qos) -> usize,
    ) -> Result<TopicSubscriber<T>, IpcError> {
        let (pubsub, events, qos) = self.open::<T>(topic)?;
        let name = service_name(&self.namespace, self.vehicle, topic);
        let subscriber = pubsub
            .subscriber_builder()
            .buffer_size(buffer(&qos))
            .create()
            .map_err(|e| IpcError::Setup {
                what: "subscriber",
                service: name.clone(),
                detail: e.to_string(),
            })?;
        let listener = events
            .listener_builder()
            .create()
            .map_err(|e| IpcError::Setup {
                what: "listener",
                service: name,
                detail: e.to_string(),
            })?;
        Ok(TopicSubscriber {
            subscriber,
            listener,
            stats: SubscriberStats::default(),
            last_seq: None,
            _topic: PhantomData,
        })
    }

    /// Removes the stale resources of every dead node ([`cleanup_dead_nodes`]) under this node's
    /// configuration.
    pub fn cleanup_dead_nodes(&self) -> Result<CleanupReport, IpcError> {
        cleanup_dead_nodes_with(&self.config)
    }
}

/// Publishes topic `T` and wakes its listeners.
#[derive(Debug)]
pub struct TopicPublisher<T: Topic> {
    publisher: Publisher<Service, T, ()>,
    notifier: Notifier<Service>,
    seq: u64,
}

impl<T: Topic> TopicPublisher<T> {
    /// Validates `msg`, writes it into a loaned shared-memory sample, sends it and notifies the
    /// listeners. Returns the number of subscribers that received it. An invalid message is not
    /// sent ([`IpcError::Invalid`]).
    pub fn send(&mut self, msg: &T) -> Result<usize, IpcError> {
        msg.validate()?;
        let sample = self.publisher.loan_uninit().map_err(|e| IpcError::Send {
            service: T::SERVICE,
            detail: format!("loan: {e:?}"),
        })?;
        let delivered = sample
            .write_payload(*msg)
            .send()
            .map_err(|e| IpcError::Send {
                service: T::SERVICE,
                detail: format!("send: {e:?}"),
            })?;
        self.notifier.notify().map_err(|e| IpcError::Send {
            service: T::SERVICE,
            detail: format!("notify: {e:?}"),
        })?;
        self.seq += 1;
        Ok(delivered)
    }

    /// Connects subscribers that appeared since the last send and delivers their history.
    /// Every [`send`](Self::send) does this implicitly; a publisher that sends rarely (the
    /// failsafe) calls it periodically so a late subscriber gets the current state at once.
    /// History arrives without a wake-up notification: the new subscriber polls once.
    pub fn update_connections(&self) -> Result<(), IpcError> {
        self.publisher
            .update_connections()
            .map_err(|e| IpcError::Send {
                service: T::SERVICE,
                detail: format!("update connections: {e:?}"),
            })
    }

    /// The next sequence number to stamp a message with (messages sent so far).
    pub fn next_seq(&self) -> u64 {
        self.seq
    }
}

/// What a subscriber has seen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SubscriberStats {
    /// Valid messages received.
    pub received: u64,
    /// Messages dropped because they failed [`Topic::validate`].
    pub rejected: u64,
    /// Messages missing by their sequence numbers (overwritten in a full buffer, or lost).
    /// Meaningful for single-publisher topics; with several publishers (failsafe, loop timing)
    /// their sequences interleave.
    pub gaps: u64,
}

/// What woke a [`TopicSubscriber::wait`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Wake {
    /// Data notifications (one per published sample, possibly merged).
    pub data: u64,
    /// A publisher was dropped (its task ended in order).
    pub publisher_dropped: bool,
    /// A publisher's node was found dead (its task crashed) and cleaned up.
    pub publisher_dead: bool,
}

impl Wake {
    /// Nothing arrived before the timeout.
    pub fn timed_out(&self) -> bool {
        *self == Wake::default()
    }
}

/// How long before a deadline [`TopicSubscriber::serve_until`] stops sleeping in `epoll` (an
/// iceoryx2 `WaitSet` on the listener): epoll counts its timeout in whole milliseconds, so the
/// sleep is cut to whole milliseconds that end at least this long before the deadline, and the
/// rest is polled. (The listener's own timed wait is a socket receive timeout, counted in
/// jiffies: it woke up to 8 ms late here, HZ = 250.)
pub const COARSE_TIMEOUT_NS: u64 = 1_000_000;
/// The polling period of [`TopicSubscriber::serve_until`] in the last one or two milliseconds
/// before a deadline (what the whole-millisecond sleep leaves).
pub const TAIL_POLL_NS: u64 = 20_000;

/// Receives topic `T`; wakes on its event service.
#[derive(Debug)]
pub struct TopicSubscriber<T: Topic> {
    subscriber: Subscriber<Service, T, ()>,
    listener: Listener<Service>,
    stats: SubscriberStats,
    last_seq: Option<u64>,
    _topic: PhantomData<T>,
}

impl<T: Topic> TopicSubscriber<T> {
    /// The next valid message in order, or `None` if none is waiting. Invalid messages are
    /// counted and skipped.
    pub fn receive(&mut self) -> Result<Option<T>, IpcError> {
        loop {
            let Some(sample) = self.subscriber.receive().map_err(|e| IpcError::Receive {
                service: T::SERVICE,
                detail: format!("{e:?}"),
            })?
            else {
                return Ok(None);
            };
            let msg = *sample.payload();
            drop(sample);
            if msg.validate().is_err() {
                self.stats.rejected += 1;
                continue;
            }
            let seq = msg.stamp().seq;
            if let Some(last) = self.last_seq
                && seq > last.saturating_add(1)
            {
                self.stats.gaps += seq - last - 1;
            }
            self.last_seq = Some(seq);
            self.stats.received += 1;
            return Ok(Some(msg));
        }
    }

    /// Every waiting message, oldest first, passed to `f`; returns how many.
    pub fn drain(&mut self, mut f: impl FnMut(T)) -> Result<usize, IpcError> {
        let mut n = 0;
        while let Some(m) = self.receive()? {
            f(m);
            n += 1;
        }
        Ok(n)
    }

    /// The newest waiting message (older ones are consumed), or `None` if none is waiting.
    pub fn latest(&mut self) -> Result<Option<T>, IpcError> {
        let mut last = None;
        self.drain(|m| last = Some(m))?;
        Ok(last)
    }

    /// Blocks until a notification arrives or `timeout` passes (0: just polls). Returns what
    /// arrived; the data itself is then read with [`receive`](Self::receive) /
    /// [`latest`](Self::latest) / [`drain`](Self::drain).
    pub fn wait(&self, timeout: Duration) -> Result<Wake, IpcError> {
        let deadline = crate::rt::now_ns()
            .saturating_add(u64::try_from(timeout.as_nanos()).unwrap_or(u64::MAX));
        self.wait_until_ns(deadline)
    }

    /// [`wait`](Self::wait) until the absolute `CLOCK_MONOTONIC` time `deadline_ns` (a deadline
    /// in the past only polls). The underlying wait can return early without an event; it is
    /// resumed towards the same deadline, so an empty [`Wake`] always means the deadline passed.
    pub fn wait_until_ns(&self, deadline_ns: u64) -> Result<Wake, IpcError> {
        let mut wake = Wake::default();
        loop {
            let remaining = deadline_ns.saturating_sub(crate::rt::now_ns());
            let on_event = |a: iceoryx2::prelude::EventActivation| match a.id {
                id if id == event::DATA => wake.data += a.count.max(1),
                id if id == event::PUBLISHER_DROPPED => wake.publisher_dropped = true,
                id if id == event::PUBLISHER_DEAD => wake.publisher_dead = true,
                _ => {}
            };
            let r = if remaining == 0 {
                self.listener.try_wait(on_event)
            } else {
                self.listener
                    .timed_wait(on_event, Duration::from_nanos(remaining))
            };
            r.map_err(|e| IpcError::Receive {
                service: T::SERVICE,
                detail: format!("wait: {e:?}"),
            })?;
            if !wake.timed_out() || remaining == 0 {
                return Ok(wake);
            }
        }
    }

    /// Serves this topic until the absolute time `deadline_ns`: every message is passed to
    /// `on_message` as it arrives, with its receipt time \[ns\], and the call returns at the
    /// deadline (not before, and late only by the scheduler's wake-up latency).
    ///
    /// It sleeps in `epoll` on the event service's listener (an iceoryx2 `WaitSet`), whose
    /// timeout is exact but whole milliseconds: the sleep ends at least [`COARSE_TIMEOUT_NS`]
    /// before the deadline, and the last one or two milliseconds are served by polling every
    /// [`TAIL_POLL_NS`] on `clock_nanosleep`'s exact clock. (The listener's own timed wait, a
    /// socket receive timeout counted in jiffies, woke up to 8 ms late: the tail was 9 ms.)
    pub fn serve_until(
        &mut self,
        deadline_ns: u64,
        mut on_message: impl FnMut(T, u64),
    ) -> Result<(), IpcError> {
        const MS: u64 = 1_000_000;
        loop {
            let now = crate::rt::now_ns();
            if now >= deadline_ns {
                return Ok(());
            }
            let remaining = deadline_ns - now;
            if remaining >= COARSE_TIMEOUT_NS + MS {
                self.sleep_in_epoll(Duration::from_millis((remaining - COARSE_TIMEOUT_NS) / MS))?;
            }
            // Consume the notifications, then the data.
            self.wait_until_ns(0)?;
            let mut received = false;
            while let Some(m) = self.receive()? {
                on_message(m, crate::rt::now_ns());
                received = true;
            }
            let now = crate::rt::now_ns();
            if !received && deadline_ns.saturating_sub(now) < COARSE_TIMEOUT_NS + MS {
                crate::rt::sleep_until_ns(now.saturating_add(TAIL_POLL_NS).min(deadline_ns));
            }
        }
    }

    /// Sleeps in `epoll` on this topic's listener until a notification arrives or `timeout`
    /// (whole milliseconds, exact to the kernel's high-resolution timer) passes. The `WaitSet`
    /// is made per call: it borrows the listener, and one per wait is four system calls.
    fn sleep_in_epoll(&self, timeout: Duration) -> Result<(), IpcError> {
        let failed = |what: &str, detail: String| IpcError::Receive {
            service: T::SERVICE,
            detail: format!("{what}: {detail}"),
        };
        let waitset = iceoryx2::prelude::WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Service>()
            .map_err(|e| failed("waitset", format!("{e:?}")))?;
        let _guard = waitset
            .attach_notification(&self.listener)
            .map_err(|e| failed("waitset attach", format!("{e:?}")))?;
        waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, timeout)
            .map_err(|e| failed("waitset wait", format!("{e:?}")))?;
        Ok(())
    }

    /// Received, rejected and missing messages so far.
    pub fn stats(&self) -> SubscriberStats {
        self.stats
    }
}

// ---------------------------------------------------------------------------------------------
// Nodes: listing, dead-node detection, stale-resource cleanup
// ---------------------------------------------------------------------------------------------

/// Liveness of a node as iceoryx2 sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Liveness {
    /// Its process is running.
    Alive,
    /// Its process is gone without cleaning up.
    Dead,
    /// This process may not inspect it.
    Inaccessible,
    /// Inconsistent resources.
    Undefined,
}

/// One node of the system.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// Its name (empty if unknown).
    pub name: String,
    /// Its process id (0 if unknown).
    pub pid: i32,
    /// Alive or dead.
    pub liveness: Liveness,
}

/// Every node under `config` ([`config`] for this project's).
pub fn list_nodes(config: &Config) -> Result<Vec<NodeInfo>, IpcError> {
    let mut out = Vec::new();
    Node::<Service>::list(config, |state| {
        let (liveness, details) = match &state {
            NodeState::Alive(v) => (Liveness::Alive, v.details().clone()),
            NodeState::Dead(v) => (Liveness::Dead, v.details().clone()),
            NodeState::Inaccessible(_) => (Liveness::Inaccessible, None),
            NodeState::Undefined(_) => (Liveness::Undefined, None),
        };
        out.push(NodeInfo {
            name: details
                .as_ref()
                .map(|d| d.name().as_str().to_owned())
                .unwrap_or_default(),
            pid: details
                .as_ref()
                .map(|d| d.process_id().value())
                .unwrap_or(0),
            liveness,
        });
        CallbackProgression::Continue
    })
    .map_err(|e| IpcError::List(format!("{e:?}")))?;
    Ok(out)
}

/// Is a node named `name` alive under `config`?
pub fn is_alive(config: &Config, name: &str) -> Result<bool, IpcError> {
    Ok(list_nodes(config)?
        .iter()
        .any(|n| n.liveness == Liveness::Alive && n.name == name))
}

/// What [`cleanup_dead_nodes`] found and did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Nodes alive.
    pub alive: usize,
    /// Names of the dead nodes whose resources were removed.
    pub cleaned: Vec<String>,
    /// Dead nodes that could not be cleaned (permissions, another process cleaning), with why.
    pub failed: Vec<(String, String)>,
}

/// Finds every dead node (its process gone without cleaning up: a crash or SIGKILL) under this
/// project's [`config`] and removes its stale resources: its ports leave the services, its
/// shared memory is freed, and the listeners of its notifiers receive
/// [`event::PUBLISHER_DEAD`]. A restarted task can then take the freed publisher slots.
pub fn cleanup_dead_nodes() -> Result<CleanupReport, IpcError> {
    cleanup_dead_nodes_with(&config())
}

/// [`cleanup_dead_nodes`] under `config`.
pub fn cleanup_dead_nodes_with(config: &Config) -> Result<CleanupReport, IpcError> {
    let mut report = CleanupReport::default();
    Node::<Service>::list(config, |state| {
        match state {
            NodeState::Alive(_) => report.alive += 1,
            NodeState::Dead(view) => {
                let name = view
                    .details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_owned())
                    .unwrap_or_default();
                match view.try_remove_stale_resources() {
                    Ok(()) => report.cleaned.push(name),
                    Err(e) => report.failed.push((name, e.to_string())),
                }
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    })
    .map_err(|e| IpcError::List(format!("{e:?}")))?;
    Ok(report)
}
