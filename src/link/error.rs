//! The link's errors: one type for the socket half and what it hands on
//! (setpoints, operations, the tlog), apart so that every part of the link
//! may name it without importing the UDP driver.

use super::session::{OperationError, SetpointError};
use super::tlog::TlogError;
use std::net::SocketAddr;

/// Errors of the link's socket half.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// An endpoint string is not `udpin:ADDR:PORT` or `udpout:ADDR:PORT`,
    /// or a udpout one names no place to send to (what is wrong, quoted).
    #[error("{0}")]
    BadEndpoint(String),
    /// The socket could not be bound.
    #[error("endpoint {endpoint}: {source}")]
    Bind {
        /// Index of the endpoint in the config.
        index: usize,
        /// The endpoint string.
        endpoint: String,
        /// The local address we tried to bind.
        addr: SocketAddr,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A udpout address refuses datagrams (nothing listens there) or is
    /// unroutable (only checked when [`TransportConfig::probe_udpout`](super::udp::TransportConfig::probe_udpout) is set).
    #[error("endpoint {endpoint}: {addr} is unreachable: {message}")]
    Unreachable {
        /// Index of the endpoint in the config.
        index: usize,
        /// The endpoint string.
        endpoint: String,
        /// The address.
        addr: SocketAddr,
        /// Why.
        message: String,
    },
    /// The receive thread could not be set up or started.
    #[error("cannot start the udp receiver: {0}")]
    Receiver(std::io::Error),
    /// One sysid listed as expected on two endpoints of one network.
    #[error("sysid {sysid} expected on two endpoints: {first} and {second}")]
    DuplicateExpectedSysid {
        /// The sysid.
        sysid: u8,
        /// One endpoint.
        first: String,
        /// The other.
        second: String,
    },
    /// No vehicle with that sysid.
    #[error("no vehicle with sysid {0}")]
    UnknownVehicle(u8),
    /// The setpoint was not sent.
    #[error("vehicle {sysid}: {source}")]
    Setpoint {
        /// The vehicle.
        sysid: u8,
        /// Why.
        source: SetpointError,
    },
    /// An operation could not start.
    #[error("vehicle {sysid}: {reason}")]
    Operation {
        /// The vehicle.
        sysid: u8,
        /// Why.
        reason: OperationError,
    },
    /// The tlog could not be created.
    #[error(transparent)]
    Tlog(#[from] TlogError),
}
