//! The iceoryx2 services the stages talk over, opened through one place so that every opener
//! asks for the same quality of service (iceoryx2 fixes it with the first opener, and a later
//! one that asks for other values fails).
//!
//! Every service lives under `drone/<vehicle id>/`, so two vehicles, or two tests, never share
//! one. Each topic is a publish-subscribe service plus an event service of the same name with
//! `/event` appended: a sender publishes and then notifies, a receiver sleeps on the event's
//! listener (no polling) and then drains its subscriber.

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
pub mod lock;
pub mod logging;
pub mod repair;
pub mod stage_loop;

pub use logging::init_logging;
pub use stage_loop::{Ended, Flow, HeartbeatSender, StageLoop, run_loop};

use messages::{
    AlertEvent, AutopilotState, Command, CommandReply, Detection, FleetIn, FleetOut, FrameHeader,
    Heartbeat, MapChange, MissionStatus, SnapshotHeader, VehicleIdError, Waypoint,
    validate_vehicle_id,
};
use std::fmt::Debug;
use std::time::Duration;

/// The iceoryx2 service flavour the stages use: inter-process, one thread per port.
pub type Ipc = ipc::Service;

/// Most publishers per service: a stage and its restarted successor may overlap briefly.
pub const MAX_PUBLISHERS: usize = 2;
/// Most subscribers of a small-message topic (a stage, launch, telemetry and a test).
pub const MAX_SUBSCRIBERS: usize = 4;
/// Samples a small-message subscriber buffers before the oldest is dropped.
pub const MESSAGE_BUFFER: usize = 16;
/// Most frame subscribers: the detector and one more (telemetry or a benchmark).
pub const FRAME_SUBSCRIBERS: usize = 2;
/// Frames a subscriber buffers; older ones are dropped (safe overflow), never blocking the camera.
pub const FRAME_BUFFER: usize = 2;
/// Frames a subscriber may hold at once.
pub const FRAME_BORROWED: usize = 1;
/// Frames a camera may have on loan at once.
pub const FRAME_LOANED: usize = 1;

/// The exit status of a stage that met a configuration error no restart can clear (an empty
/// frames folder, a foreign journal, a port another program holds): launch does not restart
/// it. The value is `EX_CONFIG` of BSD's `sysexits.h`.
pub const EXIT_CONFIG: i32 = 78;

/// Logs `error` as a configuration error no restart can clear and exits the stage with
/// [`EXIT_CONFIG`], so launch does not start it again.
pub fn exit_on_configuration_error(error: &dyn std::fmt::Display) -> ! {
    tracing::error!("{error:#} (a configuration error: launch will not restart this stage)");
    std::process::exit(EXIT_CONFIG)
}

/// Most heartbeat senders: the four stages and their restarted successors.
pub const HEARTBEAT_PUBLISHERS: usize = 8;

/// Why a service could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The vehicle id is not usable in a service name.
    #[error(transparent)]
    BadVehicleId(#[from] VehicleIdError),
    /// iceoryx2 refused an operation.
    #[error("iceoryx2 could not {action} for {service}: {message}")]
    Iceoryx {
        /// What was being done.
        action: &'static str,
        /// The service concerned.
        service: String,
        /// iceoryx2's error.
        message: String,
    },
    /// A node's stage name that could be read as part of a vehicle id.
    #[error(
        "stage name {0:?} must be lower-case letters, digits and '_' (no '-', which ends the vehicle id in a node name)"
    )]
    BadStageName(String),
    /// A service cannot be opened, and a restart would meet the same: launch does not retry.
    #[error("iceoryx2 cannot open the service {service}: {message}; {tried}")]
    Unopenable {
        /// The service.
        service: String,
        /// iceoryx2's error.
        message: String,
        /// What was tried, and what to do.
        tried: String,
    },
    /// iceoryx2's files of a service could not be read or removed.
    #[error("cannot read or remove iceoryx2's file {path}")]
    ServiceFiles {
        /// The file.
        path: std::path::PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A vehicle's lock could not be taken.
    #[error(transparent)]
    Lock(#[from] lock::LockError),
    /// A frame does not fit the publisher's slice.
    #[error("frame of {bytes} bytes exceeds the camera's maximum of {max} bytes")]
    FrameTooLarge {
        /// The frame's size.
        bytes: usize,
        /// The largest frame the publisher was created for.
        max: usize,
    },
}

impl TransportError {
    /// Whether a restart of the stage would meet the same error (launch does not restart it).
    pub fn is_incurable(&self) -> bool {
        matches!(
            self,
            TransportError::Unopenable { .. } | TransportError::BadStageName(_)
        )
    }
}

/// How an opening of a service failed, for what to do next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum OpenFailure {
    /// The service may be half-made by a killed process: repair it, then try once more.
    MaybeHalfMade,
    /// No restart changes it (other types or settings, another iceoryx2 version, permissions).
    Incurable,
    /// Anything else: the stage fails and launch may restart it.
    Other,
}

/// The kinds of iceoryx2's open-or-create errors.
trait OpenError: Debug {
    fn failure(&self) -> OpenFailure;
}

impl OpenError
    for iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError
{
    fn failure(&self) -> OpenFailure {
        use iceoryx2::service::builder::publish_subscribe::{
            PublishSubscribeCreateError as C, PublishSubscribeOpenError as O,
            PublishSubscribeOpenOrCreateError as E,
        };
        match self {
            E::SystemInFlux
            | E::PublishSubscribeOpenError(
                O::HangsInCreation | O::ServiceInCorruptedState | O::IsMarkedForDestruction,
            )
            | E::PublishSubscribeCreateError(
                C::HangsInCreation | C::ServiceInCorruptedState | C::AlreadyExists,
            ) => OpenFailure::MaybeHalfMade,
            E::PublishSubscribeOpenError(
                O::IncompatibleTypes
                | O::IncompatibleMessagingPattern
                | O::IncompatibleAttributes
                | O::DoesNotSupportRequestedMinBufferSize
                | O::DoesNotSupportRequestedMinHistorySize
                | O::DoesNotSupportRequestedMinSubscriberBorrowedSamples
                | O::DoesNotSupportRequestedAmountOfPublishers
                | O::DoesNotSupportRequestedAmountOfSubscribers
                | O::DoesNotSupportRequestedAmountOfNodes
                | O::IncompatibleOverflowBehavior
                | O::InsufficientPermissions
                | O::VersionMismatch
                | O::InvalidTypeDefinition
                | O::UnableToAcquireTypeDefinition,
            )
            | E::PublishSubscribeCreateError(C::InsufficientPermissions) => OpenFailure::Incurable,
            _ => OpenFailure::Other,
        }
    }
}

impl OpenError for iceoryx2::service::builder::event::EventOpenOrCreateError {
    fn failure(&self) -> OpenFailure {
        use iceoryx2::service::builder::event::{
            EventCreateError as C, EventOpenError as O, EventOpenOrCreateError as E,
        };
        match self {
            E::SystemInFlux
            | E::EventOpenError(
                O::HangsInCreation | O::ServiceInCorruptedState | O::IsMarkedForDestruction,
            )
            | E::EventCreateError(C::ServiceInCorruptedState | C::AlreadyExists) => {
                OpenFailure::MaybeHalfMade
            }
            E::EventOpenError(
                O::IncompatibleMessagingPattern
                | O::IncompatibleAttributes
                | O::IncompatibleDeadline
                | O::IncompatibleNotifierCreatedEvent
                | O::IncompatibleNotifierDroppedEvent
                | O::IncompatibleNotifierDeadEvent
                | O::DoesNotSupportRequestedAmountOfNotifiers
                | O::DoesNotSupportRequestedAmountOfListeners
                | O::DoesNotSupportRequestedMaxEventId
                | O::DoesNotSupportRequestedAmountOfNodes
                | O::InsufficientPermissions
                | O::VersionMismatch,
            )
            | E::EventCreateError(C::InsufficientPermissions) => OpenFailure::Incurable,
            _ => OpenFailure::Other,
        }
    }
}

fn ice<E: Debug>(action: &'static str, service: &str) -> impl FnOnce(E) -> TransportError {
    let service = service.to_owned();
    move |e| TransportError::Iceoryx {
        action,
        service,
        message: format!("{e:?}"),
    }
}

/// The name of topic `topic` of vehicle `vehicle`: `drone/<vehicle>/<topic>`.
pub fn service_name(vehicle: &str, topic: &str) -> String {
    format!("drone/{vehicle}/{topic}")
}

/// A fixed-size message type and the topic it travels on.
pub trait Message: Debug + Copy + ZeroCopySend + 'static {
    /// The topic's last name component.
    const TOPIC: &'static str;
    /// The event its senders notify: the topic's own, unless several topics wake one
    /// receiver (the planner sleeps on one listener for detections and commands).
    const EVENT: &'static str = Self::TOPIC;
    /// Most senders on the topic at once.
    const PUBLISHERS: usize = MAX_PUBLISHERS;
    /// Messages a receiver holds before the oldest is overwritten (safe overflow).
    const BUFFER: usize = MESSAGE_BUFFER;
}

/// The event that wakes the planner: detections and ground commands.
pub const PLANNER_WAKE_EVENT: &str = "to-planner";
/// The event the planner's outputs notify (status, map changes, alerts, replies, snapshots):
/// telemetry and launch sleep on it.
pub const PLANNER_OUTPUT_EVENT: &str = "from-planner";

impl Message for Waypoint {
    const TOPIC: &'static str = "waypoints";
}
impl Message for Detection {
    const TOPIC: &'static str = "detections";
    const EVENT: &'static str = PLANNER_WAKE_EVENT;
}
impl Message for Command {
    const TOPIC: &'static str = "commands";
    const EVENT: &'static str = PLANNER_WAKE_EVENT;
}
impl Message for CommandReply {
    const TOPIC: &'static str = "replies";
    const EVENT: &'static str = PLANNER_OUTPUT_EVENT;
}
impl Message for AlertEvent {
    const TOPIC: &'static str = "alerts";
    const EVENT: &'static str = PLANNER_OUTPUT_EVENT;
}
impl Message for MapChange {
    const TOPIC: &'static str = "map";
    const EVENT: &'static str = PLANNER_OUTPUT_EVENT;
}
impl Message for MissionStatus {
    const TOPIC: &'static str = "status";
    const EVENT: &'static str = PLANNER_OUTPUT_EVENT;
}
impl Message for AutopilotState {
    const TOPIC: &'static str = "autopilot";
}
impl Message for FleetOut {
    const TOPIC: &'static str = "fleet-out";
    const EVENT: &'static str = PLANNER_OUTPUT_EVENT;
    const BUFFER: usize = FLEET_BUFFER;
}
impl Message for FleetIn {
    const TOPIC: &'static str = "fleet-in";
    const EVENT: &'static str = PLANNER_WAKE_EVENT;
    const BUFFER: usize = FLEET_BUFFER;
}

/// Fleet records a receiver holds: a catch-up after a partition hands the planner hundreds of
/// records in a burst, and the planner journals each (an fsync) before it takes the next, so
/// the 16 of the other topics would overwrite records it had not read yet.
pub const FLEET_BUFFER: usize = 512;
impl Message for Heartbeat {
    const TOPIC: &'static str = "heartbeat";
    const PUBLISHERS: usize = HEARTBEAT_PUBLISHERS;
}

/// Lists every message type's topic and event once, so that [`repair`] knows every service of
/// a vehicle.
macro_rules! message_topics {
    ($($t:ty),* $(,)?) => {
        /// The topics of the message types (each its own publish-subscribe service).
        const MESSAGE_TOPICS: &[&str] = &[$(<$t as Message>::TOPIC),*];
        /// The events the message types' senders notify.
        const MESSAGE_EVENTS: &[&str] = &[$(<$t as Message>::EVENT),*];
    };
}
message_topics!(
    Waypoint,
    Detection,
    Command,
    CommandReply,
    AlertEvent,
    MapChange,
    MissionStatus,
    AutopilotState,
    FleetOut,
    FleetIn,
    Heartbeat,
);

/// Every publish-subscribe topic of a vehicle: the message types', frames and snapshots.
pub fn all_topics() -> Vec<&'static str> {
    let mut topics = MESSAGE_TOPICS.to_vec();
    topics.extend([FRAMES_TOPIC, SNAPSHOT_TOPIC]);
    topics
}

/// Every wake-up event of a vehicle, once each (several topics share one).
pub fn all_events() -> Vec<&'static str> {
    let mut events = MESSAGE_EVENTS.to_vec();
    events.push(FRAMES_TOPIC);
    events.sort_unstable();
    events.dedup();
    events
}

/// The topic frames travel on.
pub const FRAMES_TOPIC: &str = "frames";
/// The topic whole-map snapshots travel on.
pub const SNAPSHOT_TOPIC: &str = "map-snapshot";
/// Most snapshot subscribers: telemetry, its restarted successor, a test.
pub const SNAPSHOT_SUBSCRIBERS: usize = 3;

/// Shared memory one camera's frame publisher takes, in bytes, for frames of up to
/// `max_frame_bytes`: every chunk a subscriber may buffer or hold, plus the camera's loan
/// (iceoryx2 preallocates them all), and a page of management per chunk.
pub fn frame_shm_bytes(max_frame_bytes: usize) -> u64 {
    let chunks = FRAME_SUBSCRIBERS * (FRAME_BUFFER + FRAME_BORROWED) + FRAME_LOANED;
    let per_chunk = max_frame_bytes + std::mem::size_of::<FrameHeader>() + 4096;
    (chunks * per_chunk) as u64
}

type PubSub<P, H> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, P, H>;

/// One stage's connection to a vehicle's services: an iceoryx2 node named after the stage.
pub struct Link {
    node: Node<Ipc>,
    vehicle: String,
}

impl Link {
    /// Creates the node `<vehicle>-<stage>` for vehicle `vehicle`. `stage` is lower-case
    /// letters, digits and `_` (no `-`), so that [`live_nodes`] can tell vehicle `a`'s nodes
    /// from vehicle `a-b`'s. Signal handling is left to the caller (see [`stop_flag`]), and
    /// creating the node also cleans up what dead nodes left behind.
    pub fn open(vehicle: &str, stage: &str) -> Result<Link, TransportError> {
        validate_vehicle_id(vehicle)?;
        if !is_stage_name(stage) {
            return Err(TransportError::BadStageName(stage.to_owned()));
        }
        set_log_level(LogLevel::Error);
        let node_name = format!("{vehicle}-{stage}");
        let name = NodeName::new(&node_name).map_err(ice("name the node", &node_name))?;
        let node = NodeBuilder::new()
            .name(&name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(ice("create the node", &node_name))?;
        Ok(Link {
            node,
            vehicle: vehicle.to_owned(),
        })
    }

    /// The vehicle id.
    pub fn vehicle(&self) -> &str {
        &self.vehicle
    }

    fn event(&self, topic: &str) -> Result<(Notifier<Ipc>, Listener<Ipc>), TransportError> {
        let name = repair::event_service_name(&self.vehicle, topic);
        let sn = ServiceName::new(&name).map_err(ice("name the service", &name))?;
        let event = self.open_or_repair(&name, MessagingPattern::Event, || {
            self.node
                .service_builder(&sn)
                .event()
                .max_notifiers(4 * MAX_SUBSCRIBERS)
                .max_listeners(4 * MAX_SUBSCRIBERS)
                .open_or_create()
        })?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(ice("create a notifier", &name))?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(ice("create a listener", &name))?;
        Ok((notifier, listener))
    }

    /// Opens (or creates) service `name` with `open`; when that fails in a way a half-made
    /// service explains, repairs it ([`repair::repair`]: removed if it stays half-made) and
    /// tries once more. A failure no restart can clear is [`TransportError::Unopenable`].
    fn open_or_repair<S, E: OpenError>(
        &self,
        name: &str,
        pattern: MessagingPattern,
        mut open: impl FnMut() -> Result<S, E>,
    ) -> Result<S, TransportError> {
        let first = match open() {
            Ok(service) => return Ok(service),
            Err(e) => e,
        };
        let unopenable = |e: &E, tried: &str| TransportError::Unopenable {
            service: name.to_owned(),
            message: format!("{e:?}"),
            tried: tried.to_owned(),
        };
        match first.failure() {
            OpenFailure::Other => return Err(ice("open the service", name)(first)),
            OpenFailure::Incurable => {
                return Err(unopenable(
                    &first,
                    "other processes use it with other settings or types, or this one may not open it (a restart meets the same; stop them, or run `launch clean`)",
                ));
            }
            OpenFailure::MaybeHalfMade => {}
        }
        let service = repair::VehicleService {
            name: name.to_owned(),
            pattern,
        };
        let repaired = repair::repair(&self.vehicle, std::slice::from_ref(&service))?;
        match open() {
            Ok(service) => Ok(service),
            Err(e) if repaired.is_empty() => Err(unopenable(
                &e,
                &format!(
                    "it stays in this state though no dead process's leftovers explain it ({}); stop every stage of the vehicle and run `launch clean MISSION`",
                    repair::inspect(&service).map_or("unreadable", |s| s.describe())
                ),
            )),
            Err(e) => Err(unopenable(
                &e,
                "its half-made files were removed and it still cannot be opened; stop every stage of the vehicle and run `launch clean MISSION`",
            )),
        }
    }

    fn service_id(&self, topic: &str) -> Result<(String, ServiceName), TransportError> {
        let name = service_name(&self.vehicle, topic);
        let sn = ServiceName::new(&name).map_err(ice("name the service", &name))?;
        Ok((name, sn))
    }

    /// A sender of `T` messages on their topic.
    pub fn outbox<T: Message>(&self) -> Result<Outbox<T>, TransportError> {
        let (name, sn) = self.service_id(T::TOPIC)?;
        let service = self.message_service::<T>(&name, &sn)?;
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(ice("create a publisher", &name))?;
        let (notifier, _) = self.event(T::EVENT)?;
        Ok(Outbox {
            publisher,
            notifier,
            name,
        })
    }

    /// A receiver of `T` messages on their topic, woken by their event.
    pub fn inbox<T: Message>(&self) -> Result<Inbox<T>, TransportError> {
        let mut inbox = self.inbox_unwoken::<T>()?;
        inbox.listener = Some(self.event(T::EVENT)?.1);
        Ok(inbox)
    }

    /// A receiver of `T` messages that is only drained, never waited on (it sleeps on another
    /// inbox's event). It has no listener: a listener nobody waits on fills up with
    /// notifications, and every sender's notify then pays for it.
    pub fn inbox_unwoken<T: Message>(&self) -> Result<Inbox<T>, TransportError> {
        let (name, sn) = self.service_id(T::TOPIC)?;
        let service = self.message_service::<T>(&name, &sn)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(ice("create a subscriber", &name))?;
        Ok(Inbox {
            subscriber,
            listener: None,
            name,
        })
    }

    fn message_service<T: Message>(
        &self,
        name: &str,
        sn: &ServiceName,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>,
        TransportError,
    > {
        self.open_or_repair(name, MessagingPattern::PublishSubscribe, || {
            self.node
                .service_builder(sn)
                .publish_subscribe::<T>()
                .max_publishers(T::PUBLISHERS)
                .max_subscribers(MAX_SUBSCRIBERS)
                .subscriber_max_buffer_size(T::BUFFER)
                .subscriber_max_borrowed_samples(2)
                .history_size(0)
                .enable_safe_overflow(true)
                .open_or_create()
        })
    }

    fn slice_service<H: Debug + ZeroCopySend + Default + 'static>(
        &self,
        topic: &str,
        subscribers: usize,
        buffer: usize,
    ) -> Result<(String, PubSub<[u8], H>), TransportError> {
        let (name, sn) = self.service_id(topic)?;
        let service = self.open_or_repair(&name, MessagingPattern::PublishSubscribe, || {
            self.node
                .service_builder(&sn)
                .publish_subscribe::<[u8]>()
                .user_header::<H>()
                .max_publishers(MAX_PUBLISHERS)
                .max_subscribers(subscribers)
                .subscriber_max_buffer_size(buffer)
                .subscriber_max_borrowed_samples(FRAME_BORROWED)
                .history_size(0)
                .enable_safe_overflow(true)
                .open_or_create()
        })?;
        Ok((name, service))
    }

    fn frame_service(&self) -> Result<(String, PubSub<[u8], FrameHeader>), TransportError> {
        self.slice_service(FRAMES_TOPIC, FRAME_SUBSCRIBERS, FRAME_BUFFER)
    }

    fn snapshot_service(&self) -> Result<(String, PubSub<[u8], SnapshotHeader>), TransportError> {
        self.slice_service(SNAPSHOT_TOPIC, SNAPSHOT_SUBSCRIBERS, 1)
    }

    /// The planner's sender of whole-map snapshots; its shared memory grows with the map.
    pub fn snapshot_outbox(&self, initial_bytes: usize) -> Result<SnapshotOutbox, TransportError> {
        let (name, service) = self.snapshot_service()?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(initial_bytes.max(8))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            .create()
            .map_err(ice("create the snapshot publisher", &name))?;
        let (notifier, _) = self.event(PLANNER_OUTPUT_EVENT)?;
        Ok(SnapshotOutbox {
            publisher,
            notifier,
            name,
        })
    }

    /// A receiver of whole-map snapshots (it keeps only the latest).
    pub fn snapshot_inbox(&self) -> Result<SnapshotInbox, TransportError> {
        let (name, service) = self.snapshot_service()?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(ice("create the snapshot subscriber", &name))?;
        Ok(SnapshotInbox { subscriber, name })
    }

    /// The camera's frame sender, for frames of up to `max_frame_bytes` bytes.
    pub fn frame_outbox(&self, max_frame_bytes: usize) -> Result<FrameOutbox, TransportError> {
        let (name, service) = self.frame_service()?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_frame_bytes)
            .max_loaned_samples(FRAME_LOANED)
            .create()
            .map_err(ice("create the frame publisher", &name))?;
        let (notifier, _) = self.event(FRAMES_TOPIC)?;
        Ok(FrameOutbox {
            publisher,
            notifier,
            max_frame_bytes,
            name,
        })
    }

    /// A receiver of frames, woken by the camera's event.
    pub fn frame_inbox(&self) -> Result<FrameInbox, TransportError> {
        let mut inbox = self.frame_inbox_unwoken()?;
        inbox.listener = Some(self.event(FRAMES_TOPIC)?.1);
        Ok(inbox)
    }

    /// A receiver of frames that is only drained, never waited on (see
    /// [`Link::inbox_unwoken`]).
    pub fn frame_inbox_unwoken(&self) -> Result<FrameInbox, TransportError> {
        let (name, service) = self.frame_service()?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(ice("create the frame subscriber", &name))?;
        Ok(FrameInbox {
            subscriber,
            listener: None,
            name,
        })
    }
}

/// Sleeps on `listener` for at most `timeout`; an interrupting signal counts as a wake-up.
fn wait_on(
    listener: Option<&Listener<Ipc>>,
    timeout: Duration,
    name: &str,
) -> Result<(), TransportError> {
    let Some(listener) = listener else {
        return Err(TransportError::Iceoryx {
            action: "wait",
            service: name.to_owned(),
            message: "this receiver was opened without a wake-up (it is only drained)".into(),
        });
    };
    match listener.timed_wait(|_| {}, timeout) {
        Ok(_) | Err(ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(ice("wait", name)(e)),
    }
}

/// Sends `T` messages and wakes their receivers.
pub struct Outbox<T: Message> {
    publisher: Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    name: String,
}

impl<T: Message> Outbox<T> {
    /// Publishes `value` and notifies the listeners.
    pub fn send(&self, value: T) -> Result<(), TransportError> {
        self.publisher
            .send_copy(value)
            .map_err(ice("send", &self.name))?;
        self.notifier.notify().map_err(ice("notify", &self.name))?;
        Ok(())
    }
}

/// Receives `T` messages, sleeping on their event between arrivals.
pub struct Inbox<T: Message> {
    subscriber: Subscriber<Ipc, T, ()>,
    listener: Option<Listener<Ipc>>,
    name: String,
}

impl<T: Message> Inbox<T> {
    /// Sleeps until a sender notifies or `timeout` passes (no polling), consuming the wake-up.
    /// A signal that interrupts the sleep is a wake-up too, so the caller sees its stop flag.
    pub fn wait(&self, timeout: Duration) -> Result<(), TransportError> {
        wait_on(self.listener.as_ref(), timeout, &self.name)
    }

    /// Every message received since the last call, oldest first.
    pub fn drain(&self) -> Result<Vec<T>, TransportError> {
        let mut out = Vec::new();
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(ice("receive", &self.name))?
        {
            out.push(*sample.payload());
        }
        Ok(out)
    }
}

/// The camera's frame sender: a header plus pixels written in place into shared memory.
pub struct FrameOutbox {
    publisher: Publisher<Ipc, [u8], FrameHeader>,
    notifier: Notifier<Ipc>,
    max_frame_bytes: usize,
    name: String,
}

impl FrameOutbox {
    /// The largest frame this sender can carry, bytes.
    pub fn max_frame_bytes(&self) -> usize {
        self.max_frame_bytes
    }

    /// Loans `len` bytes of shared memory, lets `write` fill the pixels in place (no copy
    /// between processes), sends the frame with the header `write` returns and wakes the
    /// receivers. The loan is initialised (zeroed by iceoryx2) before `write` sees it, so no
    /// closure can send uninitialised memory.
    pub fn send_with<E>(
        &self,
        len: usize,
        write: impl FnOnce(&mut [u8]) -> Result<FrameHeader, E>,
    ) -> Result<Result<(), E>, TransportError> {
        if len > self.max_frame_bytes {
            return Err(TransportError::FrameTooLarge {
                bytes: len,
                max: self.max_frame_bytes,
            });
        }
        let mut sample = self
            .publisher
            .loan_slice(len)
            .map_err(ice("loan a frame", &self.name))?;
        let header = match write(sample.payload_mut()) {
            Ok(h) => h,
            Err(e) => return Ok(Err(e)),
        };
        *sample.user_header_mut() = header;
        sample.send().map_err(ice("send a frame", &self.name))?;
        self.notifier.notify().map_err(ice("notify", &self.name))?;
        Ok(Ok(()))
    }
}

/// A received frame in shared memory: its header and pixels, borrowed until dropped.
pub type FrameSample = Sample<Ipc, [u8], FrameHeader>;

/// Receives frames without copying, sleeping on their event between arrivals.
pub struct FrameInbox {
    subscriber: Subscriber<Ipc, [u8], FrameHeader>,
    listener: Option<Listener<Ipc>>,
    name: String,
}

impl FrameInbox {
    /// Sleeps until a camera notifies or `timeout` passes (no polling); a signal wakes it too.
    pub fn wait(&self, timeout: Duration) -> Result<(), TransportError> {
        wait_on(self.listener.as_ref(), timeout, &self.name)
    }

    /// Whether a frame waits to be received: a receiver that holds its one borrowed frame
    /// (`FRAME_BORROWED`) lets it go only when there is a next one.
    pub fn has_frames(&self) -> Result<bool, TransportError> {
        self.subscriber
            .has_samples()
            .map_err(ice("look for a frame", &self.name))
    }

    /// The oldest frame not yet received, if any.
    pub fn receive(&self) -> Result<Option<FrameSample>, TransportError> {
        self.subscriber
            .receive()
            .map_err(ice("receive a frame", &self.name))
    }
}

/// Sends whole-map snapshots: a header and the payload bytes written into shared memory.
pub struct SnapshotOutbox {
    publisher: Publisher<Ipc, [u8], SnapshotHeader>,
    notifier: Notifier<Ipc>,
    name: String,
}

impl SnapshotOutbox {
    /// Sends `header` with `payload` (laid out as [`SnapshotHeader`] says) and notifies.
    pub fn send(&self, header: SnapshotHeader, payload: &[u8]) -> Result<(), TransportError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(payload.len())
            .map_err(ice("loan a snapshot", &self.name))?;
        *sample.user_header_mut() = header;
        let sample = sample.write_from_slice(payload);
        sample.send().map_err(ice("send a snapshot", &self.name))?;
        self.notifier.notify().map_err(ice("notify", &self.name))?;
        Ok(())
    }
}

/// Receives whole-map snapshots.
pub struct SnapshotInbox {
    subscriber: Subscriber<Ipc, [u8], SnapshotHeader>,
    name: String,
}

impl SnapshotInbox {
    /// The newest snapshot received since the last call: its header and a copy of its payload.
    pub fn latest(&self) -> Result<Option<(SnapshotHeader, Vec<u8>)>, TransportError> {
        let mut latest = None;
        while let Some(sample) = self
            .subscriber
            .receive()
            .map_err(ice("receive a snapshot", &self.name))?
        {
            latest = Some((*sample.user_header(), sample.payload().to_vec()));
        }
        Ok(latest)
    }
}

/// What [`clean_dead_nodes`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DeadNodes {
    /// Dead nodes whose resources were removed.
    pub cleaned: usize,
    /// Dead nodes whose resources could not be removed, by name (or id, when the node's
    /// details are unreadable), with iceoryx2's error: a service the node used that is
    /// half-made can stop it ([`repair::repair`] removes such services).
    pub stuck: Vec<(String, String)>,
}

/// Removes what nodes of dead processes left in shared memory.
pub fn clean_dead_nodes() -> Result<DeadNodes, TransportError> {
    set_log_level(LogLevel::Error);
    let mut out = DeadNodes::default();
    Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            let name = view
                .details()
                .as_ref()
                .map_or_else(|| format!("{:?}", view.id()), |d| d.name().to_string());
            match view.try_remove_stale_resources() {
                Ok(()) => out.cleaned += 1,
                Err(e) => out.stuck.push((name, format!("{e:?}"))),
            }
        }
        CallbackProgression::Continue
    })
    .map_err(ice("list the nodes", "all services"))?;
    Ok(out)
}

/// Names of the live nodes of vehicle `vehicle` (`<vehicle>-<stage>`, matched on the whole id),
/// for launch's check that no other launch flies it.
pub fn live_nodes(vehicle: &str) -> Result<Vec<String>, TransportError> {
    set_log_level(LogLevel::Error);
    let mut names = Vec::new();
    Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Alive(view) = state {
            if let Some(details) = view.details().as_ref() {
                let n = details.name().as_str();
                if node_of_vehicle(n, vehicle) {
                    names.push(n.to_owned());
                }
            }
        }
        CallbackProgression::Continue
    })
    .map_err(ice("list the nodes", "all services"))?;
    Ok(names)
}

fn is_stage_name(stage: &str) -> bool {
    !stage.is_empty()
        && stage
            .bytes()
            .all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_')
}

/// Whether node `name` is a stage of vehicle `vehicle` (`<vehicle>-<stage>`, the whole id:
/// vehicle `a`'s nodes are not vehicle `a-b`'s).
pub(crate) fn node_of_vehicle(name: &str, vehicle: &str) -> bool {
    name.strip_prefix(vehicle)
        .and_then(|rest| rest.strip_prefix('-'))
        .is_some_and(is_stage_name)
}

/// A flag set when the process is asked to stop (SIGINT or SIGTERM), for stages' loops.
pub fn stop_flag() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>, TransportError> {
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let f = flag.clone();
    ctrlc::set_handler(move || f.store(true, std::sync::atomic::Ordering::SeqCst)).map_err(
        |e| TransportError::Iceoryx {
            action: "install the stop handler",
            service: "process".into(),
            message: e.to_string(),
        },
    )?;
    Ok(flag)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn live_nodes_match_the_whole_vehicle_id() {
        let vehicle = format!("lv{}", std::process::id());
        let longer = format!("{vehicle}-x");
        let _other = Link::open(&longer, "camera").expect("node of the longer id");
        assert_eq!(
            live_nodes(&vehicle).expect("node list"),
            Vec::<String>::new(),
            "vehicle {vehicle} is not vehicle {longer}"
        );
        let _own = Link::open(&vehicle, "planner").expect("node of the vehicle");
        assert_eq!(
            live_nodes(&vehicle).expect("node list"),
            vec![format!("{vehicle}-planner")]
        );
        assert_eq!(
            live_nodes(&longer).expect("node list"),
            vec![format!("{longer}-camera")]
        );
    }

    #[test]
    fn a_stage_name_with_a_dash_is_refused() {
        let e = Link::open("v1", "x-camera").err().expect("refused");
        assert!(matches!(e, TransportError::BadStageName(_)), "{e}");
    }
}
