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
//!
//! # Where each part lives
//!
//! Names in `names.rs`, every QoS value in `qos.rs`, the layout-version attribute in `layout.rs`,
//! the node and the opening of services in `node.rs`, the ports in `ports.rs` (the wrappers a
//! loop polls, whose calls fail with [`PortIoError`], in `port.rs`), the handshake in
//! `handshake.rs` and the one start-up error in `setup.rs`; all of it is used from here,
//! `common::service::…`.

mod handshake;
mod io;
mod layout;
mod loaned;
mod names;
mod node;
mod port;
mod ports;
mod qos;
mod setup;

use std::sync::atomic::{AtomicUsize, Ordering};

pub use handshake::{PeerCounts, PeersWaitError, PublisherConnectError};
pub use io::PortIoError;
pub use layout::LAYOUT_VERSION_KEY;
pub use loaned::LoanedPublisher;
pub use names::{ServiceNames, ServiceNamesCreateError, DEFAULT_AXIS, DEFAULT_PREFIX};
pub use node::{quiet_iceoryx2_logging, NodeCreateError, ServiceOpenError, ServoNode};
pub use port::{EventListener, EventNotifier, Receiver};
pub use ports::{
    CommandPublisher, CommandService, CommandSubscriber, EventService, PortCreateError, ProgressPublisher,
    ProgressService, ProgressSubscriber, Services, StatePublisher, StateService, StateSubscriber,
    StatusPublisher, StatusService, StatusSubscriber,
};
pub use qos::{
    CONTROLLER_BUFFER_SIZE, ENABLE_SAFE_OVERFLOW, HISTORY_SIZE, MAX_LISTENERS, MAX_NODES, MAX_NOTIFIERS,
    MAX_PROGRESS_PUBLISHERS, MAX_PUBLISHERS, MAX_STATUS_PUBLISHERS, MAX_SUBSCRIBERS, MONITOR_BUFFER_SIZE,
    PROGRESS_BUFFER_SIZE, PUBLISHER_MAX_LOANED_SAMPLES, STATUS_BUFFER_SIZE, STATUS_HISTORY_SIZE,
    SUBSCRIBER_MAX_BORROWED_SAMPLES, SUBSCRIBER_MAX_BUFFER_SIZE,
};
pub use setup::{join, SetupError};

/// A service prefix no other test, run or user on this machine uses (`servo-test/{test}-…`), for
/// tests and tools that need a private set of services; also usable as a folder name once its
/// `/` are replaced. Unique within the process by a counter, across processes by the process id
/// and the clock.
pub fn unique_prefix(test: &str) -> String {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("servo-test/{test}-{}-{nanos}-{n}", std::process::id())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unique_prefixes_differ_and_make_valid_service_names() {
        let (a, b) = (unique_prefix("same"), unique_prefix("same"));
        assert_ne!(a, b);
        assert!(a.starts_with("servo-test/same-"), "{a}");
        assert!(ServiceNames::new(&a, DEFAULT_AXIS).is_ok(), "{a}");
    }
}
