//! The one error of a loop process's start-up, before its first sample: every process (driver,
//! controller, monitor, the bench's peers, conform) creates its node, opens the axis's services,
//! checks its role is free, creates its ports and waits for its peers, and each step can fail.

use super::{NodeCreateError, PeersWaitError, PortCreateError, ServiceOpenError};
use crate::role::RoleHeld;

/// Why a loop process could not take its place on the axis.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The node could not be created.
    #[error(transparent)]
    Node(#[from] NodeCreateError),
    /// The services could not be opened (a layout version mismatch lands here).
    #[error(transparent)]
    Open(#[from] ServiceOpenError),
    /// A port could not be created.
    #[error(transparent)]
    Port(#[from] PortCreateError),
    /// The peers did not appear in time.
    #[error(transparent)]
    Wait(#[from] PeersWaitError),
    /// The role on this axis is held by another live process.
    #[error(transparent)]
    RoleHeld(#[from] RoleHeld),
}

impl SetupError {
    /// A peer of another layout version, or the role already held: the user must act first
    /// (exit 2). Everything else is a failure at run time (exit 1).
    pub fn is_input(&self) -> bool {
        matches!(self, Self::Open(e) if e.is_layout()) || matches!(self, Self::RoleHeld(_))
    }
}

impl crate::exit::Fault for SetupError {
    fn is_input(&self) -> bool {
        Self::is_input(self)
    }
}

impl From<super::PublisherConnectError> for SetupError {
    fn from(e: super::PublisherConnectError) -> Self {
        match e {
            super::PublisherConnectError::Wait(e) => Self::Wait(e),
            super::PublisherConnectError::Port(e) => Self::Port(e),
        }
    }
}

/// A loop process's place on the axis: its node, the axis's services, and — before any port,
/// so that a refused process leaves a running loop untouched — its `role` checked free.
pub fn join(
    node_name: &str,
    names: &super::ServiceNames,
    role: Option<crate::role::Role>,
) -> Result<(super::ServoNode, super::Services), SetupError> {
    let node = super::ServoNode::create(node_name)?;
    let services = node.open_services(names)?;
    if let Some(role) = role {
        crate::role::check_free(&services, role, &node)?;
    }
    Ok((node, services))
}
