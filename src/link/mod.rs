//! MAVLink over UDP, in two halves (as quinn splits quinn-proto from its
//! tokio glue): a sans-I/O codec and per-vehicle session that take bytes and
//! a time and return events and frames, and thin tokio socket tasks.
//!
//! - [`batch`]: many datagrams per system call (recvmmsg via quinn-udp, sendmmsg).
//! - [`codec`]: datagram -> checked frames, message -> MAVLink 2 frame, signing.
//! - [`tlog`]: the tlog writer and reader.
//! - [`estimator`]: the vehicle's own reports on its position estimate.
//! - mode numbers and names: [`crate::autopilot`] (shared with `emulator`).
//! - [`session`]: the sans-I/O per-vehicle state machine.
//! - [`endpoint`]: `udpin:` / `udpout:` endpoints; [`error`]: the link's one error type.
//! - [`udp`]: the one UDP socket layer ([`Transport`]): endpoints, sysid -> peer
//!   table, duplicate/unexpected sysid detection, counters, tlog; driven by the
//!   caller's `now_s` (the commander's loop uses it directly).
//! - [`net`]: [`Fleet`], a self-driving handle over that transport and the sessions
//!   (its own receive thread and wall-clock poll timer).

pub mod batch;
pub mod codec;
pub mod estimator;
pub mod tlog;

pub use codec::{
    encode_v2, DecodeCounters, Decoder, Encoder, Frame, MavMessage, SignatureStatus, SigningConfig,
    SigningKey, GCS_COMPID_DEFAULT, GCS_SYSID_DEFAULT,
};
pub use tlog::{read_tlog, TlogRecord, TlogWriter};
pub mod session;
pub use session::{
    build_setpoint_local, CommandId, CommandOutcome, Lifecycle, LocalTarget, Operation, OriginSource,
    Session, SessionConfig, SessionCounters, SessionEvent, SetpointError, Target, VehicleState,
};
pub mod endpoint;
pub mod error;
pub mod forward;
pub use forward::{ForwardError, ForwardStatus, Forwarder};
pub mod udp;
pub use udp::{Transport, TransportConfig, TransportCounters, TransportEvent};
pub mod net;
pub use net::{EndpointConfig, EndpointSpec, Fleet, FleetConfig, FleetCounters, FleetEvent, LinkError};
