//! The commander: the service that flies the swarm over MAVLink. A
//! fixed-rate control loop, the mission lifecycle, the safety envelope, run
//! logs and graceful shutdown.

pub mod cli;
pub mod config;
pub mod demo;
pub mod mission;
pub mod safety;
pub mod service;
pub mod status;
pub mod transport;
pub mod vehicles;
