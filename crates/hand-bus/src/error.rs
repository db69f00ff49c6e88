//! Errors of the bus, worded for the operator: each says what happened and
//! what to do about it.

use thiserror::Error;

/// What the supervisor's cleanup is called in the messages below.
const CLEANUP_HINT: &str = "run the supervisor's cleanup (hand_bus::cleanup_stale_resources)";

/// An error of the transport layer.
#[derive(Debug, Error)]
pub enum BusError {
    /// The instance name cannot be part of a service name.
    #[error(
        "invalid instance name {instance:?}: {reason}; use 1 to 64 characters of [A-Za-z0-9_-], e.g. \"hand\""
    )]
    InvalidInstance {
        /// The name given.
        instance: String,
        /// Why it was refused.
        reason: String,
    },

    /// The iceoryx2 node of this process could not be created.
    #[error(
        "cannot create the iceoryx2 node {node:?}: {detail}; check that /tmp/iceoryx2 is writable by this user, or {CLEANUP_HINT}"
    )]
    Node {
        /// Name of the node.
        node: String,
        /// iceoryx2's error.
        detail: String,
    },

    /// A service of this name exists but was made for another sample type,
    /// layout, QoS or iceoryx2 version: another stack built from a different
    /// version runs with the same instance, or one left its resources behind.
    #[error(
        "service {service:?} exists but is incompatible ({detail}); this process expects samples of type {expected_type} ({expected_size} bytes). \
         Another stack built from a different version is probably running with the same instance: stop it, or start this one with another --instance. \
         If no other stack is running, {CLEANUP_HINT}"
    )]
    IncompatibleService {
        /// The service name.
        service: String,
        /// The iceoryx2 type name expected, with its layout version.
        expected_type: String,
        /// Size of the expected sample type.
        expected_size: usize,
        /// What did not match.
        detail: String,
    },

    /// A service is left half-made or broken by a process that died.
    #[error(
        "service {service:?} is in a broken or stale state ({detail}); stop every process of this instance and {CLEANUP_HINT}"
    )]
    StaleService {
        /// The service name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },

    /// The service belongs to another user or the files are not accessible.
    #[error(
        "no permission to open service {service:?} ({detail}); run every process of the stack as the same user, or use another --instance"
    )]
    Permission {
        /// The service name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },

    /// The service has no room for another port or node.
    #[error(
        "service {service:?} is full ({detail}); too many processes of this instance are running: stop the extra ones or use another --instance"
    )]
    Capacity {
        /// The service name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },

    /// Another process holds this role of the instance: a stack with this
    /// instance name is already running.
    #[error(
        "stack instance {instance:?} is already running: its {role} is {} (lock {}); stop that stack first, or give this one another --instance",
        pid.map_or("another process".to_string(), |p| format!("process {p}")),
        path.display()
    )]
    InstanceBusy {
        /// The instance name.
        instance: String,
        /// The role asked for (`supervisor`, `plant`, `vision`, `controller`).
        role: String,
        /// The holder's pid, as its lock file says.
        pid: Option<u32>,
        /// The lock file.
        path: std::path::PathBuf,
    },

    /// The lock file of a role could not be made or taken.
    #[error("cannot use the stack's lock file {}: {detail}", path.display())]
    Lock {
        /// The file or its directory.
        path: std::path::PathBuf,
        /// What went wrong.
        detail: String,
    },

    /// Any other failure to open, create or use a service or port.
    #[error("{action} on service {service:?} failed: {detail}")]
    Transport {
        /// What was being done.
        action: &'static str,
        /// The service name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },
}

impl BusError {
    /// True when the error says a stale or foreign service is in the way, so
    /// that a caller (the supervisor) can offer the cleanup.
    pub fn needs_cleanup(&self) -> bool {
        matches!(
            self,
            BusError::IncompatibleService { .. } | BusError::StaleService { .. }
        )
    }
}
