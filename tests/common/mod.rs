//! Helpers shared by the test binaries (each declares `mod common;`).

#![allow(dead_code)]

pub mod autopilots;
pub mod commander;
pub mod fake_vehicles;
pub mod process;
pub mod python;
pub mod src_tree;
