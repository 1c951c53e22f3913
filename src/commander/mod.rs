//! The commander: the service that flies the swarm over MAVLink. A
//! fixed-rate control loop, the mission lifecycle, the safety envelope, run
//! logs and graceful shutdown.
//!
//! - [`cluster`]: one mission from several sites over Zenoh (`[cluster]`): wire format and session.
//! - [`config`]: the mission file (TOML; errors name file, key and line).
//! - [`safety`]: the envelope every setpoint passes, and the separation monitor.
//! - [`mission`]: the lifecycle, one tick at a time, sans-I/O over [`vehicles::Vehicles`].
//! - [`service`]: the tokio loop (interval, `MissedTickBehavior::Skip`, 1 Hz GCS
//!   heartbeat), the run folder, the API, shutdown to hold modes; it opens the
//!   vehicles' endpoints on the link's one socket layer
//!   ([`crate::link::udp::Transport`]) and drives it on the mission clock.

pub mod cli;
pub mod cluster;
pub mod config;
pub mod mission;
pub mod safety;
pub mod service;
pub mod vehicles;
