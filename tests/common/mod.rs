//! Helpers shared by integration tests (each test file that needs them
//! declares `mod common;`).

#![allow(dead_code)]

pub mod autopilots;
pub mod commander;
pub mod process;
pub mod python;
