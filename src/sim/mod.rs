//! Offline driver: kinematic quadrotors, a fixed step, scheduled events, and
//! per-run outputs (a `report::RunRecorder` folder).
//!
//! [`scenario`] reads a scenario file, [`runner::run`] flies it, and
//! [`experiments`] runs the paper's matrix, [`scale`] one group of 3 to
//! 200 UAVs across each of its maps.

pub mod adapter;
pub mod cli;
pub mod experiments;
pub mod runner;
pub mod scale;
pub mod scenario;

pub use runner::{run, SimError, SimRunOptions};
pub use scenario::{Scenario, ScenarioError};
