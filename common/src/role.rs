//! The loop's exclusive roles (**contract**): one driver (the clock master, the state publisher)
//! and one controller (the command publisher) per axis. Monitors only subscribe and may be many.
//!
//! Built on iceoryx2's own records, not a lock file: a role is *held* by the node behind the
//! role's publisher in the service's dynamic config, and that node is alive by iceoryx2's node
//! monitoring. A node that died (SIGKILL, a crash) is cleaned up when the next process creates
//! its node ([`crate::service::ServoNode::create`]): its publisher goes with it, so a restart
//! takes the role over with no manual clean-up.
//!
//! Two checks, because a check alone cannot close the race of two processes starting at once:
//! - [`check_free`] before the process creates *any* port: a refused process leaves the running
//!   loop untouched (a new port would make the running peers connect to it, mapping its
//!   segments inside their loop);
//! - [`check_still_ours`] right after it created the role's publisher: of two publishers that
//!   got past the first check together, the younger node backs off.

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

/// The live holder among `others`, with its node's creation time (ns) for [`check_still_ours`].
/// A dead node is cleaned up here and holds nothing; a node whose state cannot be read
/// (another user's) is taken as a live holder.
fn live_holders(me: &ServoNode, others: &[Other]) -> Vec<(Holder, Option<u128>)> {
    let mut holders = Vec::new();
    let _ = Node::<ipc::Service>::list(me.node().config(), |state| {
        let id = match &state {
            NodeState::Alive(view) => *view.id(),
            NodeState::Dead(view) => *view.id(),
            NodeState::Inaccessible(id) | NodeState::Undefined(id) => *id,
        };
        if !others.iter().any(|o| o.node_id == id.value()) {
            return CallbackProgression::Continue;
        }
        let born = id.creation_time::<ipc::Service>().ok().map(|t| t.as_duration().as_nanos());
        let pid = id.pid::<ipc::Service>().ok().map(|p| p.value());
        match state {
            NodeState::Alive(view) => {
                let node_name = view.details().as_ref().map(|d| d.name().to_string());
                holders.push((Holder { node_name, pid, node_id: id.value() }, born));
            }
            NodeState::Dead(view) => {
                // Its process is gone: remove what it left (its publisher goes with it).
                let _ = view.try_remove_stale_resources();
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {
                holders.push((Holder { node_name: None, pid, node_id: id.value() }, born));
            }
        }
        CallbackProgression::Continue
    });
    holders
}

fn axis_of(services: &Services) -> String {
    format!("{}/{}", services.names().prefix(), services.names().axis())
}

/// Before any port is created: fails if a live process other than `me` holds `role` on
/// `services`.
pub fn check_free(services: &Services, role: Role, me: &ServoNode) -> Result<(), RoleHeld> {
    let others = others(services, role, me);
    if others.is_empty() {
        return Ok(());
    }
    match live_holders(me, &others).into_iter().next() {
        Some((holder, _)) => Err(RoleHeld { role, services: axis_of(services), holder }),
        None => Ok(()),
    }
}

/// Right after `me` created the role's publisher: fails if another live node holds it too and
/// is older than `me` (ties broken by node id), so that of two processes that started at once
/// exactly one keeps the role. Drop the publisher and exit on an error.
pub fn check_still_ours(services: &Services, role: Role, me: &ServoNode) -> Result<(), RoleHeld> {
    let others = others(services, role, me);
    if others.is_empty() {
        return Ok(());
    }
    let my_id = me.node().id();
    let mine =
        (my_id.creation_time::<ipc::Service>().ok().map(|t| t.as_duration().as_nanos()), my_id.value());
    let older = live_holders(me, &others).into_iter().find(|(h, born)| (*born, h.node_id) < mine);
    match older {
        Some((holder, _)) => Err(RoleHeld { role, services: axis_of(services), holder }),
        None => Ok(()),
    }
}
