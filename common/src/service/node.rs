//! The process's iceoryx2 node: quiet logging, the root-folder access check, dead-node
//! cleanup, and opening the five services of an axis with the servo-loop QoS.
#![allow(unsafe_code, reason = "geteuid, for the ownership check of iceoryx2's folder")]

use iceoryx2::config::Config;
use iceoryx2::node::{CleanupState, Node, NodeBuilder, NodeCreationFailure};
use iceoryx2::prelude::{
    ipc, set_log_level, set_log_level_from_env_or, LogLevel, NodeName, SemanticStringError, ServiceName,
    SignalHandlingMode,
};
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::publish_subscribe;

use super::layout::{layout_error, layout_verifier};
use super::qos::{
    ENABLE_SAFE_OVERFLOW, HISTORY_SIZE, MAX_LISTENERS, MAX_NODES, MAX_NOTIFIERS, MAX_PROGRESS_PUBLISHERS,
    MAX_PUBLISHERS, MAX_STATUS_PUBLISHERS, MAX_SUBSCRIBERS, STATUS_BUFFER_SIZE, STATUS_HISTORY_SIZE,
    SUBSCRIBER_MAX_BORROWED_SAMPLES, SUBSCRIBER_MAX_BUFFER_SIZE,
};
use super::{EventService, ServiceNames, Services};
use crate::sample::{CommandSample, MonitorProgress, StateSample, StatusSample};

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
        /// Our [`LAYOUT_VERSION`](crate::sample::LAYOUT_VERSION).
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
        /// Our [`LAYOUT_VERSION`](crate::sample::LAYOUT_VERSION).
        ours: u32,
        /// The attribute key that was looked for ([`LAYOUT_VERSION_KEY`](super::LAYOUT_VERSION_KEY)).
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
            state: self.open_pub_sub::<StateSample>(
                names.state(),
                MAX_PUBLISHERS,
                SUBSCRIBER_MAX_BUFFER_SIZE,
                HISTORY_SIZE,
            )?,
            command: self.open_pub_sub::<CommandSample>(
                names.command(),
                MAX_PUBLISHERS,
                SUBSCRIBER_MAX_BUFFER_SIZE,
                HISTORY_SIZE,
            )?,
            state_event: self.open_event(names.state_event())?,
            command_event: self.open_event(names.command_event())?,
            progress: self.open_pub_sub::<MonitorProgress>(
                names.progress(),
                MAX_PROGRESS_PUBLISHERS,
                SUBSCRIBER_MAX_BUFFER_SIZE,
                HISTORY_SIZE,
            )?,
            status: self.open_pub_sub::<StatusSample>(
                names.status(),
                MAX_STATUS_PUBLISHERS,
                STATUS_BUFFER_SIZE,
                STATUS_HISTORY_SIZE,
            )?,
        })
    }

    /// The one place where the pub/sub QoS is set: every process asks for the same values, so
    /// whoever comes first creates the service and the others open it.
    fn open_pub_sub<T>(
        &self,
        name: &ServiceName,
        max_publishers: usize,
        max_buffer_size: usize,
        history_size: usize,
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
            .subscriber_max_buffer_size(max_buffer_size)
            .subscriber_max_borrowed_samples(SUBSCRIBER_MAX_BORROWED_SAMPLES)
            .history_size(history_size)
            .enable_safe_overflow(ENABLE_SAFE_OVERFLOW)
            .max_nodes(MAX_NODES)
            .open_or_create_with_attributes(&layout_verifier());
        match result {
            Ok(service) => Ok(service),
            Err(PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
                PublishSubscribeOpenError::IncompatibleAttributes,
            )) => Err(layout_error(&self.node, name)),
            Err(source) => Err(ServiceOpenError::PublishSubscribe { service: name.to_string(), source }),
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sample::LAYOUT_VERSION;
    use crate::service::layout::layout_key;
    use crate::service::*;
    use iceoryx2::prelude::PortFactory;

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
}
