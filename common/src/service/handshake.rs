//! The start-up handshake: count the registered ports of the peers, wait for them, and create
//! the state publisher only then (the module doc of [`crate::service`] says why).

use core::fmt;
use std::time::{Duration, Instant};

use iceoryx2::prelude::{CallbackProgression, PortFactory};

use super::{PortCreateError, Services, StatePublisher};

/// How often the handshake polls the service's port lists (start-up only, not the loop clock).
const PEER_POLL_INTERVAL: Duration = Duration::from_micros(200);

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

impl PublisherConnectError {
    /// See [`PortCreateError::is_publisher_limit`].
    pub fn is_publisher_limit(&self) -> bool {
        matches!(self, Self::Port(e) if e.is_publisher_limit())
    }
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

impl Services {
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
                    services: format!("{}/{}", self.names.prefix(), self.names.axis()),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sample::StateSample;
    use crate::service::*;
    use std::sync::{Arc, Barrier};

    fn deadline() -> Instant {
        Instant::now() + Duration::from_secs(20)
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
}
