//! Offline driver: kinematic quadrotors, a fixed step, scheduled events, and
//! per-run outputs.

pub mod quad;
pub mod cli;
