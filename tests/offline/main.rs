//! The tests that need nothing but the crate: the controller, the world,
//! the offline simulator and the paper's experiments, the link's codec and
//! sans-I/O session, the built-in autopilot model, and the source tree's own
//! rules; the mission driven over a fake `Vehicles`. No socket, no process
//! beyond the `swarmcore` binary. One binary so
//! the suite links once (`cargo test --release --test offline -- world_grid::`
//! runs one file's tests).

#[path = "../common/mod.rs"]
mod common;

mod commander_commands;
mod commander_sites;
mod controller_bits;
mod controller_forces;
mod controller_scale;
mod controller_separation;
mod controller_swarm;
mod emulator_replay;
mod emulator_vehicle;
mod harness_fuzz;
mod import_circles;
mod link_codec;
mod link_replay;
mod link_session;
mod paper_experiments;
mod response_fit;
mod sim_cli;
mod sim_scenarios;
mod type_names;
mod world_geometry;
mod world_grid;
mod world_maps;
