//! swarmcore: a MAVLink ground-control swarm commander.
//!
//! The controller (`world`, `apf`, `swarm`) is pure and deterministic; the
//! offline simulator (`sim`) and the commander (`commander`, over `link` to
//! real autopilots or the built-in ones of `emulator`) are its two drivers;
//! `autopilot` is the MAVLink vocabulary (flight stacks, mode numbers and
//! names) both the link and `emulator` speak; `quad` is the quadrotor model
//! the offline simulator, the built-in autopilots and the commander's brake
//! share. The layers and
//! their reasons: `docs/ARCHITECTURE.md`; the MAVLink facts the link keeps:
//! `docs/PROTOCOL.md`; the controller's equations: `docs/MODEL.md`.

// Comparisons are written so that a NaN fails them (`!(x > 0.0)` is true
// for NaN, `x <= 0.0` is not): clippy's preferred forms would let a NaN
// through.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::nonminimal_bool)]

pub mod apf;
pub mod api;
pub mod autopilot;
pub mod clock;
pub mod commander;
pub mod demo;
pub mod emulator;
pub mod files;
pub mod frame;
pub mod link;
pub mod logging;
pub mod quad;
pub mod report;
pub mod sim;
pub mod swarm;
pub mod world;
