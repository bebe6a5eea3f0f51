//! The opened services of one axis and the ports servo-loop builds on them.

use iceoryx2::port::listener::ListenerCreateError;
use iceoryx2::port::notifier::NotifierCreateError;
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};

use super::port::{EventListener, EventNotifier, Receiver};
use iceoryx2::prelude::ipc;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use super::qos::{
    PROGRESS_BUFFER_SIZE, PUBLISHER_MAX_LOANED_SAMPLES, STATUS_BUFFER_SIZE, SUBSCRIBER_MAX_BUFFER_SIZE,
};
use super::ServiceNames;
use crate::sample::{CommandSample, MonitorProgress, StateSample, StatusSample};

/// The state publisher (the plant or a real driver).
pub type StatePublisher = Publisher<ipc::Service, StateSample, ()>;
/// A state subscriber (controller, monitor).
pub type StateSubscriber = Receiver<StateSample>;
/// The command publisher (the controller).
pub type CommandPublisher = Publisher<ipc::Service, CommandSample, ()>;
/// A command subscriber (plant, monitor).
pub type CommandSubscriber = Receiver<CommandSample>;
/// An opened pub/sub service of the state samples.
pub type StateService = publish_subscribe::PortFactory<ipc::Service, StateSample, ()>;
/// An opened pub/sub service of the command samples.
pub type CommandService = publish_subscribe::PortFactory<ipc::Service, CommandSample, ()>;
/// An opened event service.
pub type EventService = event::PortFactory<ipc::Service>;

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

impl PortCreateError {
    /// The service already has its most publishers: on the state or command service, the
    /// role's holder is there (`crate::role`).
    pub fn is_publisher_limit(&self) -> bool {
        matches!(self, Self::Publisher(PublisherCreateError::ExceedsMaxSupportedPublishers))
    }
}

/// The opened services of one axis, and the only way servo-loop builds ports on them.
#[derive(Debug)]
pub struct Services {
    pub(super) names: ServiceNames,
    pub(super) state: StateService,
    pub(super) command: CommandService,
    pub(super) state_event: EventService,
    pub(super) command_event: EventService,
    pub(super) progress: ProgressService,
    pub(super) status: StatusService,
}

/// The status pub/sub service.
pub type StatusService = publish_subscribe::PortFactory<ipc::Service, StatusSample, ()>;
/// A loop process's status publisher.
pub type StatusPublisher = Publisher<ipc::Service, StatusSample, ()>;
/// The monitor's status subscriber.
pub type StatusSubscriber = Subscriber<ipc::Service, StatusSample, ()>;

/// The monitor-progress pub/sub service.
pub type ProgressService = publish_subscribe::PortFactory<ipc::Service, MonitorProgress, ()>;
/// The monitor's progress publisher.
pub type ProgressPublisher = Publisher<ipc::Service, MonitorProgress, ()>;
/// The plant's progress subscriber.
pub type ProgressSubscriber = Receiver<MonitorProgress>;

impl Services {
    /// A loop process's status publisher. Create it after the handshake: no peer waits for it.
    pub fn status_publisher(&self) -> Result<StatusPublisher, PortCreateError> {
        Ok(self.status.publisher_builder().max_loaned_samples(PUBLISHER_MAX_LOANED_SAMPLES).create()?)
    }

    /// The monitor's status subscriber; it gets the reports published before it joined.
    pub fn status_subscriber(&self) -> Result<StatusSubscriber, PortCreateError> {
        Ok(self.status.subscriber_builder().buffer_size(STATUS_BUFFER_SIZE).create()?)
    }

    /// The monitor's progress publisher.
    pub fn progress_publisher(&self) -> Result<ProgressPublisher, PortCreateError> {
        Ok(self.progress.publisher_builder().max_loaned_samples(PUBLISHER_MAX_LOANED_SAMPLES).create()?)
    }

    /// A progress subscriber (the lockstep plant), holding only the latest few reports.
    pub fn progress_subscriber(&self) -> Result<ProgressSubscriber, PortCreateError> {
        Ok(Receiver::new(self.progress.subscriber_builder().buffer_size(PROGRESS_BUFFER_SIZE).create()?))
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
    ///
    /// [`CONTROLLER_BUFFER_SIZE`]: super::CONTROLLER_BUFFER_SIZE
    /// [`MONITOR_BUFFER_SIZE`]: super::MONITOR_BUFFER_SIZE
    pub fn state_subscriber(&self, buffer_size: usize) -> Result<StateSubscriber, PortCreateError> {
        check_buffer_size(buffer_size)?;
        Ok(Receiver::new(self.state.subscriber_builder().buffer_size(buffer_size).create()?))
    }

    /// The command publisher (the controller). Create it *after* the state subscriber: the
    /// plant's handshake waits for it.
    pub fn command_publisher(&self) -> Result<CommandPublisher, PortCreateError> {
        Ok(self.command.publisher_builder().max_loaned_samples(PUBLISHER_MAX_LOANED_SAMPLES).create()?)
    }

    /// A command subscriber holding up to `buffer_size` samples.
    pub fn command_subscriber(&self, buffer_size: usize) -> Result<CommandSubscriber, PortCreateError> {
        check_buffer_size(buffer_size)?;
        Ok(Receiver::new(self.command.subscriber_builder().buffer_size(buffer_size).create()?))
    }

    /// Notifier on `state_event`: the plant calls `notify()` right after sending a state.
    /// Create it after [`Self::connect_state_publisher`] returns (module doc: a notifier created
    /// earlier can miss a listener registered during the handshake).
    pub fn state_notifier(&self) -> Result<EventNotifier, PortCreateError> {
        Ok(EventNotifier::new(self.state_event.notifier_builder().create()?))
    }

    /// Listener on `state_event`: the controller's `event` wait strategy. Create it before the
    /// command publisher.
    pub fn state_listener(&self) -> Result<EventListener, PortCreateError> {
        Ok(EventListener::new(self.state_event.listener_builder().create()?))
    }

    /// Notifier on `command_event`: the controller calls `notify()` right after sending.
    pub fn command_notifier(&self) -> Result<EventNotifier, PortCreateError> {
        Ok(EventNotifier::new(self.command_event.notifier_builder().create()?))
    }

    /// Listener on `command_event`: the plant's `event` wait in lockstep mode.
    pub fn command_listener(&self) -> Result<EventListener, PortCreateError> {
        Ok(EventListener::new(self.command_event.listener_builder().create()?))
    }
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
    use crate::service::*;
    use std::time::Duration;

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
    fn events_wake_the_listener() {
        let names = ServiceNames::new(&unique_prefix("event"), "x").unwrap();
        let services = ServoNode::create("plant").unwrap().open_services(&names).unwrap();
        let listener = services.state_listener().unwrap();
        let notifier = services.state_notifier().unwrap();
        notifier.notify().unwrap();
        let mut woken = 0;
        listener.inner().timed_wait(|_| woken += 1, Duration::from_secs(20)).unwrap();
        assert_eq!(woken, 1);
        let command_listener = services.command_listener().unwrap();
        services.command_notifier().unwrap().notify().unwrap();
        let mut woken = 0;
        command_listener.inner().timed_wait(|_| woken += 1, Duration::from_secs(20)).unwrap();
        assert_eq!(woken, 1);
    }
}
