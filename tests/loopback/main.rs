//! The tests that fly on loopback: the commander, its API and live view,
//! the built-in fleets, the UDP link, the pymavlink harness, chaos on the
//! radio and several sites over Zenoh. Every socket is a 127.0.0.1 one and
//! every process is one a test starts. One binary so the suite links once
//! (`cargo test --release --test loopback -- chaos_e2e::` runs one file's
//! tests).

#[path = "../common/mod.rs"]
mod common;

mod api_errors;
mod api_live_view;
mod chaos_e2e;
mod cluster_sites;
mod commander_config;
mod commander_demo;
mod commander_ops;
mod commander_preflight;
mod commander_signal;
mod emulator_fleet;
mod forward_gcs;
mod harness;
mod link_udp;
