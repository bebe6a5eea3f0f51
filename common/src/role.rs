//! The loop's exclusive roles (**contract**): one driver (the clock master, the state publisher)
//! and one controller (the command publisher) per axis. Monitors only listen and may be
//! several (`crate::service` says how many).
//!
//! Built on iceoryx2's own records, not a lock file: a role is *held* by the node behind the
//! role's publisher in the service's dynamic config, and that node is alive by iceoryx2's node
//! monitoring. A node that died (SIGKILL, a crash) is cleaned up when the next process creates
//! its node ([`crate::service::ServoNode::create`]): its publisher goes with it, so a restart
//! takes the role over with no manual clean-up.
//!
//! Two guards:
//! - [`check_free`] before the process creates *any* port: a refused process leaves the running
//!   loop untouched (a new port would make the running peers connect to it, mapping its
//!   segments inside their loop);
//! - the role's publisher itself: the state and command services allow one publisher
//!   ([`crate::service::MAX_PUBLISHERS`]), and iceoryx2 refuses a second one atomically. That
//!   closes the race the check cannot: a driver creates its state publisher only after its
//!   start-up handshake, so two drivers still waiting for their peers both pass the check;
//!   exactly one of them then gets the publisher, and [`held`] names it to the other.

use core::fmt;

use iceoryx2::node::{Node, NodeState, NodeView};
use iceoryx2::prelude::{ipc, CallbackProgression, PortFactory};

use crate::service::{Services, ServoNode};

/// An exclusive role on an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The clock master, publishing states: plant-sim or a real driver.
    Driver,
    /// The control law, publishing commands.
    Controller,
}

impl Role {
    /// `driver` or `controller`.
    pub fn name(self) -> &'static str {
        match self {
            Role::Driver => "driver",
            Role::Controller => "controller",
        }
    }
}

/// The process holding a role.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Holder {
    /// Its iceoryx2 node name (`plant-sim`, `controller`, `servo-driver-py`, …), if readable.
    pub node_name: Option<String>,
    /// Its pid, if readable.
    pub pid: Option<i32>,
    /// Its iceoryx2 node id.
    pub node_id: u128,
}

impl fmt::Display for Holder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.node_name {
            Some(name) => write!(f, "node '{name}'")?,
            None => write!(f, "node {:x}", self.node_id)?,
        }
        match self.pid {
            Some(pid) => write!(f, " (pid {pid})"),
            None => Ok(()),
        }
    }
}

/// A role this process wanted is held by another live process.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the {role} role on {services} is held by {holder}: one {role} per axis; stop it first, or use another --axis", role = role.name())]
pub struct RoleHeld {
    /// The role.
    pub role: Role,
    /// The axis's services, `{prefix}/{axis}`.
    pub services: String,
    /// Who holds it.
    pub holder: Holder,
}

/// A publisher of the role's service that belongs to another node.
struct Other {
    node_id: u128,
}

fn others(services: &Services, role: Role, me: &ServoNode) -> Vec<Other> {
    let mine = me.node().id().value();
    let mut found = Vec::new();
    let mut collect = |node_id: u128| {
        if node_id != mine {
            found.push(Other { node_id });
        }
        CallbackProgression::Continue
    };
    match role {
        Role::Driver => services.state().dynamic_config().list_publishers(|p| collect(p.node_id.value())),
        Role::Controller => {
            services.command().dynamic_config().list_publishers(|p| collect(p.node_id.value()))
        }
    }
    found
}

/// The live holders among `others`. A dead node is cleaned up here and holds nothing; a node
/// whose state cannot be read (another user's), or that the node list does not show, is taken
/// as a live holder: the check fails closed.
fn live_holders(me: &ServoNode, others: &[Other]) -> Vec<Holder> {
    let mut holders = Vec::new();
    let mut seen = Vec::with_capacity(others.len());
    let listed = Node::<ipc::Service>::list(me.node().config(), |state| {
        let id = match &state {
            NodeState::Alive(view) => *view.id(),
            NodeState::Dead(view) => *view.id(),
            NodeState::Inaccessible(id) | NodeState::Undefined(id) => *id,
        };
        if !others.iter().any(|o| o.node_id == id.value()) {
            return CallbackProgression::Continue;
        }
        seen.push(id.value());
        let pid = id.pid::<ipc::Service>().ok().map(|p| p.value());
        match state {
            NodeState::Alive(view) => {
                let node_name = view.details().as_ref().map(|d| d.name().to_string());
                holders.push(Holder { node_name, pid, node_id: id.value() });
            }
            NodeState::Dead(view) => {
                // Its process is gone: remove what it left (its publisher goes with it).
                let _ = view.try_remove_stale_resources();
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {
                holders.push(Holder { node_name: None, pid, node_id: id.value() });
            }
        }
        CallbackProgression::Continue
    });
    for other in others {
        if listed.is_err() || !seen.contains(&other.node_id) {
            holders.push(Holder { node_name: None, pid: None, node_id: other.node_id });
        }
    }
    holders
}

fn axis_of(services: &Services) -> String {
    format!("{}/{}", services.names().prefix(), services.names().axis())
}

/// Fails if a live process other than `me` publishes on `role`'s service. Call it before
/// creating any port.
pub fn check_free(services: &Services, role: Role, me: &ServoNode) -> Result<(), RoleHeld> {
    let others = others(services, role, me);
    if others.is_empty() {
        return Ok(());
    }
    match live_holders(me, &others).into_iter().next() {
        Some(holder) => Err(RoleHeld { role, services: axis_of(services), holder }),
        None => Ok(()),
    }
}

/// The role's publisher was refused (the service has its one publisher already): who holds
/// the role, for the error line.
pub fn held(services: &Services, role: Role, me: &ServoNode) -> RoleHeld {
    match check_free(services, role, me) {
        Err(held) => held,
        // Gone between the refusal and this look: say so rather than name nobody.
        Ok(()) => RoleHeld {
            role,
            services: axis_of(services),
            holder: Holder { node_name: Some("(gone since)".into()), pid: None, node_id: 0 },
        },
    }
}
