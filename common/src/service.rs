//! Service names, QoS and the start-up handshake (**contract**): the one place where servo-loop
//! talks to iceoryx2 about *which* services exist and *how* they are configured.
//!
//! Every process (plant or real driver, controller, monitor, tests) builds its node, services and
//! ports here, so all of them open `{prefix}/{axis}/state` and `{prefix}/{axis}/command` with the
//! same QoS and the same layout-version attribute, in any start order (`open_or_create`).
//!
//! # Start-up handshake
//!
//! The services keep no history (history 0): a sample published before a subscriber is connected
//! is gone. The plant — the clock master — therefore waits for its peers before its first state:
//!
//! ```no_run
//! use std::time::{Duration, Instant};
//! use common::service::{PeerCounts, ServiceNames, ServoNode, CONTROLLER_BUFFER_SIZE};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // plant: command subscriber first, then wait for the controller, then the state publisher.
//! let node = ServoNode::create("plant-sim")?;
//! let services = node.open_services(&ServiceNames::for_axis("x")?)?;
//! let commands = services.command_subscriber(CONTROLLER_BUFFER_SIZE)?;
//! let need = PeerCounts { state_subscribers: 1, command_publishers: 1, ..PeerCounts::NONE };
//! let states = services.connect_state_publisher(need, Instant::now() + Duration::from_secs(10))?;
//! // the first state sent now reaches every subscriber that was counted.
//! # let _ = (commands, states);
//! # Ok(())
//! # }
//! ```
//!
//! Why the publisher is created *after* the wait, not before: iceoryx2 registers a subscriber in
//! the service's shared list in three steps — take a slot (which `number_of_subscribers()`
//! already counts), write the details, bump the list's change counter. A publisher rescans the
//! list (in `update_connections()`, which every `send()` calls) only when the change counter has
//! moved, so a publisher that exists already can miss a subscriber it has just counted and lose
//! the first sample. A publisher *created* after the count reads the whole list once, counter or
//! not, and connects to every registered subscriber. That is why [`Services::peer_counts`] counts
//! fully registered ports (`list_subscribers`), not `number_of_subscribers()`, and why
//! [`Services::connect_state_publisher`] creates the publisher last.
//!
//! Event notifiers keep their listener list the same way: the plant creates its state notifier
//! after the handshake too, and the controller creates its ports in the order state subscriber,
//! state listener (`event` strategy), command publisher, so the command publisher the plant waits
//! for proves the ports before it are fully registered.
//!
//! The subscriber side needs no such care: `receive()` reconnects to new publishers on every call.
//! Controller and monitor must create their ports *before* waiting for the plant's publisher, or
//! the two sides wait for each other.
#![allow(unsafe_code, reason = "geteuid, for the ownership check of iceoryx2's folder")]

use core::fmt;
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::node::{CleanupState, Node, NodeBuilder, NodeCreationFailure};
use iceoryx2::port::listener::{Listener, ListenerCreateError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::prelude::{
    ipc, set_log_level, set_log_level_from_env_or, AttributeVerifier, CallbackProgression, LogLevel,
    MessagingPattern, NodeName, PortFactory, SemanticStringError, Service, ServiceName, SignalHandlingMode,
};
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2::service::service_name::ServiceNameError;

use crate::sample::{CommandSample, MonitorProgress, StateSample, LAYOUT_VERSION};

/// Default first level of every service name; tests use their own, unique prefix.
pub const DEFAULT_PREFIX: &str = "servo";
/// Default axis: one servo loop per axis, several loops (an X-Y table) side by side.
pub const DEFAULT_AXIS: &str = "x";
/// Key of the service attribute carrying [`LAYOUT_VERSION`]: iceoryx2 compares only type name,
/// size and alignment, so two builds with reordered fields would otherwise connect.
pub const LAYOUT_VERSION_KEY: &str = "servo.layout_version";

/// Most publishers on the state and on the command service: one. The loop's roles are
/// exclusive (one driver, one controller per axis, `crate::role`), and iceoryx2 refuses a
/// second publisher atomically, so of two processes racing for a role exactly one gets it. A
/// dead holder's publisher is removed with its node when the next process starts
/// ([`ServoNode::create`] cleans dead nodes up before anything else).
pub const MAX_PUBLISHERS: usize = 1;
/// Most publishers on the monitor-progress service: the monitors of a lockstep run.
pub const MAX_PROGRESS_PUBLISHERS: usize = 2;
/// Most subscribers per pub/sub service: controller, monitor, plant, and room for tools.
pub const MAX_SUBSCRIBERS: usize = 8;
/// Largest buffer a subscriber may ask for: the monitor drains every millisecond or so and must
/// hold thousands of 100 µs samples across a hypervisor stall.
pub const SUBSCRIBER_MAX_BUFFER_SIZE: usize = 8192;
/// Samples a subscriber may hold at once; every process reads one sample at a time.
pub const SUBSCRIBER_MAX_BORROWED_SAMPLES: usize = 2;
/// No history: a late joiner must never act on an old state or command.
pub const HISTORY_SIZE: usize = 0;
/// A full subscriber buffer drops its oldest sample, so a slow monitor never blocks the loop.
pub const ENABLE_SAFE_OVERFLOW: bool = true;
/// Most nodes per service (iceoryx2's default, made explicit).
pub const MAX_NODES: usize = 20;
/// Samples a publisher may have loaned at once: the loop loans, writes and sends one per period.
pub const PUBLISHER_MAX_LOANED_SAMPLES: usize = 2;
/// Most notifiers per event service: one, plus a restarted one.
pub const MAX_NOTIFIERS: usize = 2;
/// Most listeners per event service.
pub const MAX_LISTENERS: usize = 8;
/// Subscriber buffer for the loop processes: they read every sample within a period, and a
/// short buffer keeps them from acting on a backlog of stale samples after a stall.
pub const CONTROLLER_BUFFER_SIZE: usize = 16;
/// Subscriber buffer for the monitor: drained about every millisecond, sized for long stalls.
pub const MONITOR_BUFFER_SIZE: usize = SUBSCRIBER_MAX_BUFFER_SIZE;
/// Subscriber buffer for monitor progress reports: only the newest matters.
pub const PROGRESS_BUFFER_SIZE: usize = 4;

/// How often the handshake polls the service's port lists (start-up only, not the loop clock).
const PEER_POLL_INTERVAL: Duration = Duration::from_micros(200);

/// The state publisher (the plant or a real driver).
pub type StatePublisher = Publisher<ipc::Service, StateSample, ()>;
/// A state subscriber (controller, monitor).
pub type StateSubscriber = Subscriber<ipc::Service, StateSample, ()>;
/// The command publisher (the controller).
pub type CommandPublisher = Publisher<ipc::Service, CommandSample, ()>;
/// A command subscriber (plant, monitor).
pub type CommandSubscriber = Subscriber<ipc::Service, CommandSample, ()>;
/// Wakes the peers waiting with the `event` strategy; notify right after `send()`.
pub type EventNotifier = Notifier<ipc::Service>;
/// Sleeps until the peer's notifier fires (the `event` wait strategy).
pub type EventListener = Listener<ipc::Service>;
/// An opened pub/sub service of the state samples.
pub type StateService = publish_subscribe::PortFactory<ipc::Service, StateSample, ()>;
/// An opened pub/sub service of the command samples.
pub type CommandService = publish_subscribe::PortFactory<ipc::Service, CommandSample, ()>;
/// An opened event service.
pub type EventService = event::PortFactory<ipc::Service>;

/// Failure to build [`ServiceNames`] from a prefix and an axis.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ServiceNamesCreateError {
    /// The prefix or the axis is empty.
    #[error("{field} must not be empty")]
    Empty {
        /// `"prefix"` or `"axis"`.
        field: &'static str,
    },
    /// The prefix or the axis contains whitespace or a control character.
    #[error("{field} {value:?} must not contain spaces or control characters")]
    Whitespace {
        /// `"prefix"` or `"axis"`.
        field: &'static str,
        /// The rejected value.
        value: String,
    },
    /// The axis contains `/`: it is one level of the service name.
    #[error("axis {value:?} must not contain '/': it is one level of the service name")]
    AxisHasSlash {
        /// The rejected axis.
        value: String,
    },
    /// The prefix starts or ends with `/` or contains `//` (an empty level).
    #[error("prefix {value:?} must not start or end with '/' nor contain an empty level \"//\"")]
    PrefixHasEmptyLevel {
        /// The rejected prefix.
        value: String,
    },
    /// iceoryx2 rejected the composed name (longer than 255 bytes, or starting with `iox2://`).
    #[error("service name {name:?} is not valid for iceoryx2 (at most 255 bytes, not \"iox2://...\")")]
    Invalid {
        /// The composed service name.
        name: String,
        /// iceoryx2's reason.
        #[source]
        source: ServiceNameError,
    },
}

/// Failure to create the process's iceoryx2 node.
#[derive(Debug, thiserror::Error)]
pub enum NodeCreateError {
    /// iceoryx2's root folder is not safe to use.
    #[error("refusing to run: iceoryx2's folder {root}: {problem}")]
    RootAccess {
        /// The folder.
        root: String,
        /// What is wrong, and the fix.
        problem: String,
    },
    /// The node name is empty or blank: iceoryx2 accepts it, but tools and logs then cannot
    /// tell the processes apart.
    #[error("node name must not be empty")]
    EmptyName,
    /// The node name is longer than iceoryx2 allows (128 bytes).
    #[error("node name {name:?} is not valid for iceoryx2 (at most 128 bytes)")]
    InvalidName {
        /// The rejected node name.
        name: String,
        /// iceoryx2's reason.
        #[source]
        source: SemanticStringError,
    },
    /// iceoryx2 could not create the node (permissions, a corrupted iceoryx2 directory, ...).
    #[error("cannot create the iceoryx2 node: {0}")]
    Node(#[from] NodeCreationFailure),
}

/// Failure to open (or create) one of the servo-loop services.
///
/// The variants carry the service name beside iceoryx2's error: iceoryx2's own messages do not
/// say which service failed, and a process opens five.
#[derive(Debug, thiserror::Error)]
pub enum ServiceOpenError {
    /// The peer that created the service speaks another sample layout.
    #[error(
        "layout version mismatch on {service}: this process speaks {ours}, \
         the service was created with {theirs}"
    )]
    LayoutVersionMismatch {
        /// The service name.
        service: String,
        /// Our [`LAYOUT_VERSION`].
        ours: u32,
        /// The version in the service's attribute.
        theirs: u32,
    },
    /// The service exists but carries no readable layout version: another program made it.
    #[error(
        "service {service} carries no readable layout version (attribute {key:?} = {found:?}); \
         this process speaks {ours}: was it created by another program?"
    )]
    LayoutVersionMissing {
        /// The service name.
        service: String,
        /// Our [`LAYOUT_VERSION`].
        ours: u32,
        /// The attribute key that was looked for ([`LAYOUT_VERSION_KEY`]).
        key: &'static str,
        /// The attribute value found, if any.
        found: Option<String>,
    },
    /// iceoryx2 refused to open or create the pub/sub service (incompatible QoS or type, too
    /// many nodes, permissions, ...).
    #[error("cannot open or create publish-subscribe service {service}: {source}")]
    PublishSubscribe {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: PublishSubscribeOpenOrCreateError,
    },
    /// iceoryx2 refused to open or create the event service.
    #[error("cannot open or create event service {service}: {source}")]
    Event {
        /// The service name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: EventOpenOrCreateError,
    },
}

impl ServiceOpenError {
    /// A peer speaks another layout version (or none): the user must rebuild one side, so the
    /// processes exit 2 for it, as for invalid input.
    pub fn is_layout(&self) -> bool {
        matches!(self, Self::LayoutVersionMismatch { .. } | Self::LayoutVersionMissing { .. })
    }
}

/// Failure to create a port on an opened service.
#[derive(Debug, thiserror::Error)]
pub enum PortCreateError {
    /// The subscriber buffer is outside what the service was created for.
    #[error("subscriber buffer size {requested} is out of range 1..={max}")]
    BufferSize {
        /// The requested buffer size.
        requested: usize,
        /// [`SUBSCRIBER_MAX_BUFFER_SIZE`].
        max: usize,
    },
    /// iceoryx2 could not create the publisher (a second live publisher, shared memory, ...).
    #[error("cannot create publisher: {0}")]
    Publisher(#[from] PublisherCreateError),
    /// iceoryx2 could not create the subscriber (too many subscribers, ...).
    #[error("cannot create subscriber: {0}")]
    Subscriber(#[from] SubscriberCreateError),
    /// iceoryx2 could not create the notifier.
    #[error("cannot create notifier: {0}")]
    Notifier(#[from] NotifierCreateError),
    /// iceoryx2 could not create the listener.
    #[error("cannot create listener: {0}")]
    Listener(#[from] ListenerCreateError),
}

/// The peers did not all connect before the deadline.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PeersWaitError {
    /// The deadline passed; `have` is what was connected at that moment.
    #[error("peers on {services}/... not connected after {waited:?}: have {have}, need {need}")]
    Timeout {
        /// The services' `{prefix}/{axis}`.
        services: String,
        /// The counts at the deadline.
        have: PeerCounts,
        /// The counts waited for.
        need: PeerCounts,
        /// How long the wait lasted.
        waited: Duration,
    },
}

/// Failure of [`Services::connect_state_publisher`].
#[derive(Debug, thiserror::Error)]
pub enum PublisherConnectError {
    /// The peers did not connect in time.
    #[error(transparent)]
    Wait(#[from] PeersWaitError),
    /// The publisher could not be created.
    #[error(transparent)]
    Port(#[from] PortCreateError),
}

impl PortCreateError {
    /// The service already has its most publishers: on the state or command service, the
    /// role's holder is there (`crate::role`).
    pub fn is_publisher_limit(&self) -> bool {
        matches!(self, Self::Publisher(PublisherCreateError::ExceedsMaxSupportedPublishers))
    }
}

impl PublisherConnectError {
    /// See [`PortCreateError::is_publisher_limit`].
    pub fn is_publisher_limit(&self) -> bool {
        matches!(self, Self::Port(e) if e.is_publisher_limit())
    }
}

/// The five iceoryx2 service names of one axis (**contract**).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    prefix: String,
    axis: String,
    state: ServiceName,
    command: ServiceName,
    state_event: ServiceName,
    command_event: ServiceName,
    progress: ServiceName,
}

impl ServiceNames {
    /// Names `{prefix}/{axis}/state`, `…/command`, `…/state_event`, `…/command_event`.
    ///
    /// Both parts are checked here, once, so a typo in `--axis` is one clear error at start-up
    /// instead of a service nobody else opens.
    pub fn new(prefix: &str, axis: &str) -> Result<Self, ServiceNamesCreateError> {
        check_part("prefix", prefix)?;
        check_part("axis", axis)?;
        if axis.contains('/') {
            return Err(ServiceNamesCreateError::AxisHasSlash { value: axis.to_owned() });
        }
        if prefix.starts_with('/') || prefix.ends_with('/') || prefix.contains("//") {
            return Err(ServiceNamesCreateError::PrefixHasEmptyLevel { value: prefix.to_owned() });
        }
        let name = |leaf: &str| {
            let name = format!("{prefix}/{axis}/{leaf}");
            ServiceName::new(&name).map_err(|source| ServiceNamesCreateError::Invalid { name, source })
        };
        Ok(Self {
            prefix: prefix.to_owned(),
            axis: axis.to_owned(),
            state: name("state")?,
            command: name("command")?,
            state_event: name("state_event")?,
            command_event: name("command_event")?,
            progress: name("monitor_progress")?,
        })
    }

    /// The names of `axis` under [`DEFAULT_PREFIX`].
    pub fn for_axis(axis: &str) -> Result<Self, ServiceNamesCreateError> {
        Self::new(DEFAULT_PREFIX, axis)
    }

    /// The prefix, e.g. `servo`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The axis, e.g. `x`.
    pub fn axis(&self) -> &str {
        &self.axis
    }

    /// `{prefix}/{axis}/state`: [`StateSample`]s, plant → controller, monitor.
    pub fn state(&self) -> &ServiceName {
        &self.state
    }

    /// `{prefix}/{axis}/command`: [`CommandSample`]s, controller → plant, monitor.
    pub fn command(&self) -> &ServiceName {
        &self.command
    }

    /// `{prefix}/{axis}/state_event`: the plant notifies after sending a state.
    pub fn state_event(&self) -> &ServiceName {
        &self.state_event
    }

    /// `{prefix}/{axis}/command_event`: the controller notifies after sending a command.
    pub fn command_event(&self) -> &ServiceName {
        &self.command_event
    }
}

impl ServiceNames {
    /// `{prefix}/{axis}/monitor_progress`: [`MonitorProgress`], monitor → plant. Lockstep only
    /// reads it, to keep a deterministic run from outrunning the monitor's buffer.
    pub fn progress(&self) -> &ServiceName {
        &self.progress
    }
}

impl Default for ServiceNames {
    /// `servo/x/…`.
    fn default() -> Self {
        // Both constants pass every check above (a unit test proves it): cannot fail.
        Self::new(DEFAULT_PREFIX, DEFAULT_AXIS).expect("default service names are valid")
    }
}

fn check_part(field: &'static str, value: &str) -> Result<(), ServiceNamesCreateError> {
    if value.is_empty() {
        return Err(ServiceNamesCreateError::Empty { field });
    }
    if value.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(ServiceNamesCreateError::Whitespace { field, value: value.to_owned() });
    }
    Ok(())
}

/// Sets iceoryx2's log level so users see only warnings and errors, and loads its config quietly.
///
/// iceoryx2 logs "No config file was loaded, a config with default values will be used." at
/// *warning* level when no `iceoryx2.toml` exists, so a warning level alone does not hide it: the
/// config is loaded here (a config file, if there is one, is still used) with the level raised to
/// errors, then the level is set to warnings. `IOX2_LOG_LEVEL=info|debug|trace` in the
/// environment overrides all of this, for debugging iceoryx2 itself. Idempotent.
pub fn quiet_iceoryx2_logging() -> &'static Config {
    if std::env::var_os("IOX2_LOG_LEVEL").is_some() {
        set_log_level_from_env_or(LogLevel::Warn);
        return Config::global_config();
    }
    set_log_level(LogLevel::Error);
    let config = Config::global_config();
    set_log_level(LogLevel::Warn);
    config
}

/// iceoryx2 keeps its services under one root folder (`/tmp/iceoryx2/` by default). Anyone who
/// can write there can create, remove or impersonate servo-loop's services, so servo-loop
/// creates it owner-only (0700) when it is first, and refuses to run when it belongs to another
/// user or others may write to it. (Any process of the *same* user can still publish on the
/// services: run the loop under a user of its own on a shared machine.) iceoryx2 itself
/// creates the folder 0750; group read access is reported but accepted.
fn check_root_access(root: &str) -> Result<(), NodeCreateError> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    let path = std::path::Path::new(root);
    if !path.exists() {
        // Another process may create it at the same moment: then the checks below judge theirs.
        let _ = std::fs::DirBuilder::new().mode(0o700).create(path);
    }
    let meta = std::fs::metadata(path)
        .map_err(|e| NodeCreateError::RootAccess { root: root.to_owned(), problem: e.to_string() })?;
    // SAFETY: geteuid has no preconditions and cannot fail.
    let uid = unsafe { libc::geteuid() };
    if meta.uid() != uid {
        return Err(NodeCreateError::RootAccess {
            root: root.to_owned(),
            problem: format!(
                "owned by uid {}, not by this user (uid {uid}): remove it or run as its owner",
                meta.uid()
            ),
        });
    }
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o022 != 0 {
        return Err(NodeCreateError::RootAccess {
            root: root.to_owned(),
            problem: format!("mode {mode:o} lets others write there: chmod 700 {root}"),
        });
    }
    Ok(())
}

/// The process's iceoryx2 node, created the one way every servo-loop process needs.
#[derive(Debug)]
pub struct ServoNode {
    node: Node<ipc::Service>,
    dead_nodes: CleanupState,
}

impl ServoNode {
    /// Creates the node `name` (e.g. `"controller"`, shown by iceoryx2's tools).
    ///
    /// - iceoryx2 logging is made quiet first ([`quiet_iceoryx2_logging`]);
    /// - `SignalHandlingMode::Disabled`: the processes handle their own signals; iceoryx2 must
    ///   not install handlers behind the loop's back;
    /// - nodes of earlier processes that died (SIGKILL, `process::exit`) are cleaned up here, so
    ///   their stale ports do not count as peers nor take a publisher slot. iceoryx2 would do it
    ///   silently on creation; we do it explicitly to report how many ([`Self::dead_nodes_cleaned`]).
    pub fn create(name: &str) -> Result<Self, NodeCreateError> {
        if name.trim().is_empty() {
            return Err(NodeCreateError::EmptyName);
        }
        let node_name = NodeName::new(name)
            .map_err(|source| NodeCreateError::InvalidName { name: name.to_owned(), source })?;
        let mut config = quiet_iceoryx2_logging().clone();
        check_root_access(&config.global.root_path().to_string())?;
        config.global.node.cleanup_dead_nodes_on_creation = false;
        let node = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .config(&config)
            .create::<ipc::Service>()?;
        let dead_nodes = node.try_cleanup_dead_nodes();
        Ok(Self { node, dead_nodes })
    }

    /// The iceoryx2 node, for what this module does not wrap (WaitSets, listing nodes).
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// How many dead nodes of earlier processes were cleaned up (and failed to be) at creation.
    pub fn dead_nodes_cleaned(&self) -> CleanupState {
        self.dead_nodes
    }

    /// Opens (or creates) the five services of `names` with the servo-loop QoS.
    pub fn open_services(&self, names: &ServiceNames) -> Result<Services, ServiceOpenError> {
        Ok(Services {
            names: names.clone(),
            state: self.open_pub_sub::<StateSample>(names.state(), MAX_PUBLISHERS)?,
            command: self.open_pub_sub::<CommandSample>(names.command(), MAX_PUBLISHERS)?,
            state_event: self.open_event(names.state_event())?,
            command_event: self.open_event(names.command_event())?,
            progress: self.open_pub_sub::<MonitorProgress>(names.progress(), MAX_PROGRESS_PUBLISHERS)?,
        })
    }

    /// The one place where the pub/sub QoS is set: every process asks for the same values, so
    /// whoever comes first creates the service and the others open it.
    fn open_pub_sub<T>(
        &self,
        name: &ServiceName,
        max_publishers: usize,
    ) -> Result<publish_subscribe::PortFactory<ipc::Service, T, ()>, ServiceOpenError>
    where
        T: core::fmt::Debug + iceoryx2::prelude::ZeroCopySend + 'static,
    {
        let result = self
            .node
            .service_builder(name)
            .publish_subscribe::<T>()
            .max_publishers(max_publishers)
            .max_subscribers(MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(SUBSCRIBER_MAX_BUFFER_SIZE)
            .subscriber_max_borrowed_samples(SUBSCRIBER_MAX_BORROWED_SAMPLES)
            .history_size(HISTORY_SIZE)
            .enable_safe_overflow(ENABLE_SAFE_OVERFLOW)
            .max_nodes(MAX_NODES)
            .open_or_create_with_attributes(&layout_verifier());
        match result {
            Ok(service) => Ok(service),
            Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                PublishSubscribeOpenError::IncompatibleAttributes,
            )) => Err(self.layout_error(name)),
            Err(source) => Err(ServiceOpenError::PublishSubscribe { service: name.to_string(), source }),
        }
    }

    /// The verifier said the attribute does not match: read the service's attributes without
    /// opening it, to name the version the other side speaks.
    fn layout_error(&self, name: &ServiceName) -> ServiceOpenError {
        let details = ipc::Service::details(name, self.node.config(), MessagingPattern::PublishSubscribe);
        let found = details.ok().flatten().and_then(|details| {
            details.static_details.attributes().key_value(&layout_key(), 0).map(|value| value.to_string())
        });
        match found.as_deref().map(str::parse::<u32>) {
            Some(Ok(theirs)) => ServiceOpenError::LayoutVersionMismatch {
                service: name.to_string(),
                ours: LAYOUT_VERSION,
                theirs,
            },
            _ => ServiceOpenError::LayoutVersionMissing {
                service: name.to_string(),
                ours: LAYOUT_VERSION,
                key: LAYOUT_VERSION_KEY,
                found,
            },
        }
    }

    /// The one place where the event QoS is set. Events carry no payload, so no layout check.
    fn open_event(&self, name: &ServiceName) -> Result<EventService, ServiceOpenError> {
        self.node
            .service_builder(name)
            .event()
            .max_notifiers(MAX_NOTIFIERS)
            .max_listeners(MAX_LISTENERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|source| ServiceOpenError::Event { service: name.to_string(), source })
    }
}

fn layout_key() -> AttributeKey {
    // A constant of 20 ASCII bytes, well within the 64-byte key limit: cannot fail.
    AttributeKey::try_from(LAYOUT_VERSION_KEY).expect("layout version key is a valid attribute key")
}

/// Requires `servo.layout_version = LAYOUT_VERSION`; when `open_or_create` creates the service,
/// iceoryx2 defines the required attributes on it, so the creator stamps its version.
fn layout_verifier() -> AttributeVerifier {
    // Decimal u32 (at most 10 bytes, limit 256) and one attribute (limit 8): cannot fail.
    let value = AttributeValue::try_from(LAYOUT_VERSION.to_string().as_str())
        .expect("layout version is a valid attribute value");
    AttributeVerifier::new().require(&layout_key(), &value).expect("one attribute is within iceoryx2's limit")
}

/// How many ports of each kind are registered on the two pub/sub services of an axis.
///
/// Counts include this process's own ports. Only fully registered ports are counted (see the
/// module doc), and a port of a peer that died counts until its node is cleaned up.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PeerCounts {
    /// Publishers on `state` (the plant; 2 briefly after a restart).
    pub state_publishers: usize,
    /// Subscribers on `state` (controller, monitor).
    pub state_subscribers: usize,
    /// Publishers on `command` (the controller).
    pub command_publishers: usize,
    /// Subscribers on `command` (plant, monitor).
    pub command_subscribers: usize,
}

impl PeerCounts {
    /// No requirement: all zero (use as `..PeerCounts::NONE`).
    pub const NONE: Self =
        Self { state_publishers: 0, state_subscribers: 0, command_publishers: 0, command_subscribers: 0 };

    /// Whether every count is at least the one in `need`.
    pub fn satisfies(&self, need: &Self) -> bool {
        self.state_publishers >= need.state_publishers
            && self.state_subscribers >= need.state_subscribers
            && self.command_publishers >= need.command_publishers
            && self.command_subscribers >= need.command_subscribers
    }
}

impl fmt::Display for PeerCounts {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "state {} pub/{} sub, command {} pub/{} sub",
            self.state_publishers, self.state_subscribers, self.command_publishers, self.command_subscribers
        )
    }
}

/// The opened services of one axis, and the only way servo-loop builds ports on them.
#[derive(Debug)]
pub struct Services {
    names: ServiceNames,
    state: StateService,
    command: CommandService,
    state_event: EventService,
    command_event: EventService,
    progress: ProgressService,
}

/// The monitor-progress pub/sub service.
pub type ProgressService = publish_subscribe::PortFactory<ipc::Service, MonitorProgress, ()>;
/// The monitor's progress publisher.
pub type ProgressPublisher = Publisher<ipc::Service, MonitorProgress, ()>;
/// The plant's progress subscriber.
pub type ProgressSubscriber = Subscriber<ipc::Service, MonitorProgress, ()>;

impl Services {
    /// The monitor's progress publisher.
    pub fn progress_publisher(&self) -> Result<ProgressPublisher, PortCreateError> {
        Ok(self.progress.publisher_builder().max_loaned_samples(PUBLISHER_MAX_LOANED_SAMPLES).create()?)
    }

    /// A progress subscriber (the lockstep plant), holding only the latest few reports.
    pub fn progress_subscriber(&self) -> Result<ProgressSubscriber, PortCreateError> {
        Ok(self.progress.subscriber_builder().buffer_size(PROGRESS_BUFFER_SIZE).create()?)
    }

    /// The names these services were opened with.
    pub fn names(&self) -> &ServiceNames {
        &self.names
    }

    /// The state pub/sub service (for what this module does not wrap).
    pub fn state(&self) -> &StateService {
        &self.state
    }

    /// The command pub/sub service (for what this module does not wrap).
    pub fn command(&self) -> &CommandService {
        &self.command
    }

    /// The monitor-progress pub/sub service (for what this module does not wrap).
    pub fn progress(&self) -> &ProgressService {
        &self.progress
    }

    /// The state publisher, created now. The plant should use
    /// [`Self::connect_state_publisher`] instead, so its first state is not lost.
    pub fn state_publisher(&self) -> Result<StatePublisher, PortCreateError> {
        Ok(self.state.publisher_builder().max_loaned_samples(PUBLISHER_MAX_LOANED_SAMPLES).create()?)
    }

    /// A state subscriber holding up to `buffer_size` samples ([`CONTROLLER_BUFFER_SIZE`],
    /// [`MONITOR_BUFFER_SIZE`]); when full, the oldest sample is dropped.
    pub fn state_subscriber(&self, buffer_size: usize) -> Result<StateSubscriber, PortCreateError> {
        check_buffer_size(buffer_size)?;
        Ok(self.state.subscriber_builder().buffer_size(buffer_size).create()?)
    }

    /// The command publisher (the controller). Create it *after* the state subscriber: the
    /// plant's handshake waits for it.
    pub fn command_publisher(&self) -> Result<CommandPublisher, PortCreateError> {
        Ok(self.command.publisher_builder().max_loaned_samples(PUBLISHER_MAX_LOANED_SAMPLES).create()?)
    }

    /// A command subscriber holding up to `buffer_size` samples.
    pub fn command_subscriber(&self, buffer_size: usize) -> Result<CommandSubscriber, PortCreateError> {
        check_buffer_size(buffer_size)?;
        Ok(self.command.subscriber_builder().buffer_size(buffer_size).create()?)
    }

    /// Notifier on `state_event`: the plant calls `notify()` right after sending a state.
    /// Create it after [`Self::connect_state_publisher`] returns (module doc: a notifier created
    /// earlier can miss a listener registered during the handshake).
    pub fn state_notifier(&self) -> Result<EventNotifier, PortCreateError> {
        Ok(self.state_event.notifier_builder().create()?)
    }

    /// Listener on `state_event`: the controller's `event` wait strategy. Create it before the
    /// command publisher.
    pub fn state_listener(&self) -> Result<EventListener, PortCreateError> {
        Ok(self.state_event.listener_builder().create()?)
    }

    /// Notifier on `command_event`: the controller calls `notify()` right after sending.
    pub fn command_notifier(&self) -> Result<EventNotifier, PortCreateError> {
        Ok(self.command_event.notifier_builder().create()?)
    }

    /// Listener on `command_event`: the plant's `event` wait in lockstep mode.
    pub fn command_listener(&self) -> Result<EventListener, PortCreateError> {
        Ok(self.command_event.listener_builder().create()?)
    }

    /// The ports registered now on both pub/sub services (start-up use: it allocates).
    pub fn peer_counts(&self) -> PeerCounts {
        let state = self.state.dynamic_config();
        let command = self.command.dynamic_config();
        let mut counts = PeerCounts::NONE;
        state.list_publishers(|_| count(&mut counts.state_publishers));
        state.list_subscribers(|_| count(&mut counts.state_subscribers));
        command.list_publishers(|_| count(&mut counts.command_publishers));
        command.list_subscribers(|_| count(&mut counts.command_subscribers));
        counts
    }

    /// Polls [`Self::peer_counts`] until it [`satisfies`](PeerCounts::satisfies) `need` or
    /// `deadline` passes. Start-up only: it sleeps between polls.
    ///
    /// The controller and the monitor use it to see the plant's state publisher; the plant
    /// uses [`Self::connect_state_publisher`].
    pub fn wait_for_peers(&self, need: PeerCounts, deadline: Instant) -> Result<PeerCounts, PeersWaitError> {
        let start = Instant::now();
        loop {
            let have = self.peer_counts();
            if have.satisfies(&need) {
                return Ok(have);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(PeersWaitError::Timeout {
                    services: format!("{}/{}", self.names.prefix, self.names.axis),
                    have,
                    need,
                    waited: now - start,
                });
            }
            std::thread::sleep(PEER_POLL_INTERVAL.min(deadline - now));
        }
    }

    /// Waits for `need` (e.g. one state subscriber and one command publisher), *then* creates
    /// the state publisher, which is thereby connected to every subscriber counted: a state
    /// sent right after this returns reaches them (see the module doc for why the order matters).
    pub fn connect_state_publisher(
        &self,
        need: PeerCounts,
        deadline: Instant,
    ) -> Result<StatePublisher, PublisherConnectError> {
        self.wait_for_peers(need, deadline)?;
        Ok(self.state_publisher()?)
    }
}

fn count(n: &mut usize) -> CallbackProgression {
    *n += 1;
    CallbackProgression::Continue
}

fn check_buffer_size(requested: usize) -> Result<(), PortCreateError> {
    if requested == 0 || requested > SUBSCRIBER_MAX_BUFFER_SIZE {
        return Err(PortCreateError::BufferSize { requested, max: SUBSCRIBER_MAX_BUFFER_SIZE });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::{Arc, Barrier};

    /// A prefix no other test, test run or engineer on this machine uses.
    fn unique_prefix(test: &str) -> String {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let t = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        format!("servo-test/{}-{t}-{n}/{test}", std::process::id())
    }

    fn deadline() -> Instant {
        Instant::now() + Duration::from_secs(20)
    }

    #[test]
    fn the_root_folder_must_be_ours_and_closed_to_writers() {
        use std::os::unix::fs::PermissionsExt;
        let base = std::env::temp_dir().join(unique_prefix("root").replace('/', "_"));
        let fresh = base.join("iceoryx2");
        std::fs::create_dir_all(&base).unwrap();
        check_root_access(fresh.to_str().unwrap()).expect("a missing folder is created");
        let mode = std::fs::metadata(&fresh).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o700);
        std::fs::set_permissions(&fresh, std::fs::Permissions::from_mode(0o777)).unwrap();
        let err = check_root_access(fresh.to_str().unwrap()).unwrap_err().to_string();
        assert!(err.contains("chmod 700") && err.contains("777"), "{err}");
        std::fs::set_permissions(&fresh, std::fs::Permissions::from_mode(0o750)).unwrap();
        assert!(check_root_access(fresh.to_str().unwrap()).is_ok(), "iceoryx2's own 0750 is accepted");
        std::fs::remove_dir_all(&base).unwrap();
    }

    #[test]
    fn names_follow_the_contract() {
        let names = ServiceNames::new("servo", "y").unwrap();
        assert_eq!(names.state().as_str(), "servo/y/state");
        assert_eq!(names.command().as_str(), "servo/y/command");
        assert_eq!(names.state_event().as_str(), "servo/y/state_event");
        assert_eq!(names.command_event().as_str(), "servo/y/command_event");
        assert_eq!((names.prefix(), names.axis()), ("servo", "y"));
        let default = ServiceNames::default();
        assert_eq!(default.state().as_str(), "servo/x/state");
        assert_eq!(ServiceNames::for_axis("x").unwrap(), default);
        assert!(ServiceNames::new("test/run-7", "x").is_ok());
    }

    #[test]
    fn invalid_names_are_refused_with_the_field_named() {
        let err = ServiceNames::new("", "x").unwrap_err();
        assert_eq!(err, ServiceNamesCreateError::Empty { field: "prefix" });
        assert_eq!(err.to_string(), "prefix must not be empty");
        let err = ServiceNames::new("servo", "").unwrap_err();
        assert_eq!(err, ServiceNamesCreateError::Empty { field: "axis" });
        let err = ServiceNames::new("servo", "x y").unwrap_err();
        assert_eq!(err.to_string(), "axis \"x y\" must not contain spaces or control characters");
        assert!(matches!(
            ServiceNames::new("my servo", "x"),
            Err(ServiceNamesCreateError::Whitespace { field: "prefix", .. })
        ));
        assert!(matches!(
            ServiceNames::new("servo", "a\tb"),
            Err(ServiceNamesCreateError::Whitespace { .. })
        ));
        assert!(matches!(
            ServiceNames::new("servo", "x/y"),
            Err(ServiceNamesCreateError::AxisHasSlash { .. })
        ));
        for prefix in ["/servo", "servo/", "a//b"] {
            assert!(matches!(
                ServiceNames::new(prefix, "x"),
                Err(ServiceNamesCreateError::PrefixHasEmptyLevel { .. })
            ));
        }
        let long = "p".repeat(300);
        let err = ServiceNames::new(&long, "x").unwrap_err();
        assert!(matches!(err, ServiceNamesCreateError::Invalid { .. }));
        assert!(std::error::Error::source(&err).is_some());
    }

    #[test]
    fn node_names_are_checked() {
        let err = ServoNode::create("").unwrap_err();
        assert!(matches!(err, NodeCreateError::EmptyName), "{err}");
        let err = ServoNode::create(&"n".repeat(200)).unwrap_err();
        assert!(matches!(err, NodeCreateError::InvalidName { .. }), "{err}");
        let node = ServoNode::create("servo-test-node").unwrap();
        assert_eq!(node.node().name().as_str(), "servo-test-node");
        assert_eq!(node.node().signal_handling_mode(), SignalHandlingMode::Disabled);
    }

    #[test]
    fn layout_attribute_constants_are_valid() {
        let _ = layout_key();
        let _ = layout_verifier();
    }

    #[test]
    fn processes_open_the_same_services_in_any_order() {
        let names = ServiceNames::new(&unique_prefix("open"), "x").unwrap();
        let a = ServoNode::create("a").unwrap();
        let b = ServoNode::create("b").unwrap();
        let sa = a.open_services(&names).unwrap();
        let sb = b.open_services(&names).unwrap();
        assert_eq!(sa.names(), sb.names());
        let static_config = sb.state().static_config();
        assert_eq!(static_config.max_publishers(), MAX_PUBLISHERS);
        assert_eq!(static_config.max_subscribers(), MAX_SUBSCRIBERS);
        assert_eq!(static_config.subscriber_max_buffer_size(), SUBSCRIBER_MAX_BUFFER_SIZE);
        assert_eq!(static_config.history_size(), HISTORY_SIZE);
        assert_eq!(static_config.has_safe_overflow(), ENABLE_SAFE_OVERFLOW);
        let version = sb.state().attributes().key_value(&layout_key(), 0).unwrap().to_string();
        assert_eq!(version, LAYOUT_VERSION.to_string());
    }

    /// A peer that created the service with `version` as its layout attribute (or none).
    fn foreign_state_service(node: &ServoNode, name: &ServiceName, version: Option<&str>) -> StateService {
        let builder = node
            .node()
            .service_builder(name)
            .publish_subscribe::<StateSample>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(SUBSCRIBER_MAX_BUFFER_SIZE)
            .history_size(HISTORY_SIZE)
            .enable_safe_overflow(ENABLE_SAFE_OVERFLOW);
        let mut spec = iceoryx2::prelude::AttributeSpecifier::new();
        if let Some(version) = version {
            spec = spec.define(&layout_key(), &AttributeValue::try_from(version).unwrap()).unwrap();
        }
        builder.create_with_attributes(&spec).unwrap()
    }

    #[test]
    fn a_peer_with_another_layout_version_is_refused_naming_both() {
        let names = ServiceNames::new(&unique_prefix("layout"), "x").unwrap();
        let other = ServoNode::create("other-build").unwrap();
        let _peer = foreign_state_service(&other, names.state(), Some("2"));
        let node = ServoNode::create("controller").unwrap();
        let err = node.open_services(&names).unwrap_err();
        assert!(matches!(err, ServiceOpenError::LayoutVersionMismatch { ours: 1, theirs: 2, .. }), "{err:?}");
        assert_eq!(
            err.to_string(),
            format!(
                "layout version mismatch on {}: this process speaks 1, \
                 the service was created with 2",
                names.state()
            )
        );
    }

    #[test]
    fn a_service_without_layout_version_is_refused() {
        let names = ServiceNames::new(&unique_prefix("nolayout"), "x").unwrap();
        let other = ServoNode::create("other-program").unwrap();
        let _peer = foreign_state_service(&other, names.state(), None);
        let node = ServoNode::create("controller").unwrap();
        let err = node.open_services(&names).unwrap_err();
        assert!(matches!(err, ServiceOpenError::LayoutVersionMissing { found: None, .. }), "{err:?}");
    }

    #[test]
    fn a_service_with_other_qos_is_refused_with_its_name() {
        let names = ServiceNames::new(&unique_prefix("qos"), "x").unwrap();
        let other = ServoNode::create("other-qos").unwrap();
        let _peer = other
            .node()
            .service_builder(names.command())
            .publish_subscribe::<CommandSample>()
            .subscriber_max_buffer_size(2)
            .open_or_create_with_attributes(&layout_verifier())
            .unwrap();
        let err = ServoNode::create("plant").unwrap().open_services(&names).unwrap_err();
        assert!(matches!(err, ServiceOpenError::PublishSubscribe { .. }), "{err:?}");
        assert!(err.to_string().contains(names.command().as_str()), "{err}");
    }

    #[test]
    fn subscriber_buffer_size_is_checked() {
        let names = ServiceNames::new(&unique_prefix("buffer"), "x").unwrap();
        let services = ServoNode::create("monitor").unwrap().open_services(&names).unwrap();
        for bad in [0, SUBSCRIBER_MAX_BUFFER_SIZE + 1] {
            let err = services.state_subscriber(bad).unwrap_err();
            assert!(matches!(err, PortCreateError::BufferSize { .. }), "{err}");
        }
        assert!(services.state_subscriber(MONITOR_BUFFER_SIZE).is_ok());
        assert!(services.command_subscriber(CONTROLLER_BUFFER_SIZE).is_ok());
    }

    #[test]
    fn peer_counts_see_ports_of_other_nodes() {
        let names = ServiceNames::new(&unique_prefix("counts"), "x").unwrap();
        let plant = ServoNode::create("plant").unwrap().open_services(&names).unwrap();
        let controller = ServoNode::create("controller").unwrap().open_services(&names).unwrap();
        assert_eq!(plant.peer_counts(), PeerCounts::NONE);
        let _state_rx = controller.state_subscriber(CONTROLLER_BUFFER_SIZE).unwrap();
        let _command_tx = controller.command_publisher().unwrap();
        let _command_rx = plant.command_subscriber(CONTROLLER_BUFFER_SIZE).unwrap();
        let want = PeerCounts {
            state_publishers: 0,
            state_subscribers: 1,
            command_publishers: 1,
            command_subscribers: 1,
        };
        assert_eq!(plant.peer_counts(), want);
        let _state_tx = plant.connect_state_publisher(want, deadline()).unwrap();
        let seen = controller
            .wait_for_peers(PeerCounts { state_publishers: 1, ..PeerCounts::NONE }, deadline())
            .unwrap();
        assert_eq!(seen.state_publishers, 1);
    }

    #[test]
    fn waiting_for_absent_peers_times_out_with_the_counts() {
        let names = ServiceNames::new(&unique_prefix("timeout"), "x").unwrap();
        let services = ServoNode::create("plant").unwrap().open_services(&names).unwrap();
        let need = PeerCounts { state_subscribers: 1, ..PeerCounts::NONE };
        let err =
            services.connect_state_publisher(need, Instant::now() + Duration::from_millis(5)).unwrap_err();
        match err {
            PublisherConnectError::Wait(PeersWaitError::Timeout { have, need: n, .. }) => {
                assert_eq!(have, PeerCounts::NONE);
                assert_eq!(n, need);
            }
            other => panic!("unexpected {other:?}"),
        }
    }

    /// The handshake's promise: with history 0, a state sent right after
    /// `connect_state_publisher` returns still reaches the subscriber that was counted, however
    /// the two threads interleave. Repeated, with both sides released at the same instant, to
    /// hit the window where the subscriber is registering while the plant polls.
    #[test]
    fn no_first_sample_is_lost_after_the_handshake() {
        for round in 0..25 {
            let names = ServiceNames::new(&unique_prefix(&format!("first-{round}")), "x").unwrap();
            let start = Arc::new(Barrier::new(2));

            let subscriber = {
                let (names, start) = (names.clone(), Arc::clone(&start));
                std::thread::spawn(move || {
                    let node = ServoNode::create("controller").unwrap();
                    let services = node.open_services(&names).unwrap();
                    start.wait();
                    let states = services.state_subscriber(CONTROLLER_BUFFER_SIZE).unwrap();
                    let until = deadline();
                    loop {
                        if let Some(sample) = states.receive().unwrap() {
                            return sample.seq;
                        }
                        assert!(Instant::now() < until, "round {round}: no state received");
                        std::thread::yield_now();
                    }
                })
            };

            let node = ServoNode::create("plant-sim").unwrap();
            let services = node.open_services(&names).unwrap();
            start.wait();
            let need = PeerCounts { state_subscribers: 1, ..PeerCounts::NONE };
            let publisher = services.connect_state_publisher(need, deadline()).unwrap();
            let mut first = StateSample::zeroed();
            first.seq = 0;
            let delivered = publisher.loan_uninit().unwrap().write_payload(first).send().unwrap();
            assert_eq!(delivered, 1, "round {round}: first state delivered to nobody");
            // A second state, so a lost first one would show as seq 1 rather than as a hang.
            let mut second = StateSample::zeroed();
            second.seq = 1;
            publisher.loan_uninit().unwrap().write_payload(second).send().unwrap();
            assert_eq!(subscriber.join().unwrap(), 0, "round {round}: first state lost");
        }
    }

    #[test]
    fn events_wake_the_listener() {
        let names = ServiceNames::new(&unique_prefix("event"), "x").unwrap();
        let services = ServoNode::create("plant").unwrap().open_services(&names).unwrap();
        let listener = services.state_listener().unwrap();
        let notifier = services.state_notifier().unwrap();
        notifier.notify().unwrap();
        let mut woken = 0;
        listener.timed_wait(|_| woken += 1, Duration::from_secs(20)).unwrap();
        assert_eq!(woken, 1);
        let command_listener = services.command_listener().unwrap();
        services.command_notifier().unwrap().notify().unwrap();
        let mut woken = 0;
        command_listener.timed_wait(|_| woken += 1, Duration::from_secs(20)).unwrap();
        assert_eq!(woken, 1);
    }
}
