//! Built-in simulated autopilots (ArduPilot-like and PX4-like) speaking
//! MAVLink over UDP, with fault injection.
//!
//! Split like the link: a pure, sans-I/O [`vehicle::EmulatedVehicle`] (frames and
//! time in, frames out: the autopilot logic, testable without sockets) and
//! thin tokio glue ([`fleet::EmulatedFleet`]) that owns one UDP socket per vehicle.
//! All timing goes through [`crate::clock::ScaledClock`] so a fleet and a commander can
//! share one scaled clock.
pub mod cli;
pub mod config;
pub mod fault;
pub mod fleet;
pub mod vehicle;
