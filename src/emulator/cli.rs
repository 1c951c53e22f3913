//! `swarmcore emulator`: start built-in autopilots on UDP ports.

use super::config::{FleetFile, TransportMode};
use super::fault::FaultEvent;
use super::fleet::{EmulatedFleet, EmulatedTransport};
use crate::autopilot::Autopilot;
use crate::files::parse_name;
use crate::frame::NedFrame;
use anyhow::Context;
use std::net::{IpAddr, SocketAddr};
use std::path::PathBuf;

/// Arguments of `swarmcore emulator`. Flags override the config file.
#[derive(Debug, clap::Args)]
pub struct EmulatorArgs {
    /// Fleet file (TOML); see `src/emulator/config.rs` for the keys.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Number of vehicles.
    #[arg(long)]
    pub vehicles: Option<usize>,
    /// Autopilot every vehicle imitates.
    #[arg(long, value_name = "ardupilot|px4", value_parser = parse_name::<Autopilot>)]
    pub autopilot: Option<Autopilot>,
    /// Vehicle i binds base_port + i (0: any free port).
    #[arg(long)]
    pub base_port: Option<u16>,
    /// `client`: vehicles send to --gcs (SITL udpclient; commander udpin).
    /// `listen`: vehicles wait for the GCS (commander udpout).
    #[arg(long, value_name = "client|listen", value_parser = parse_name::<TransportMode>)]
    pub mode: Option<TransportMode>,
    /// Where the GCS listens (client mode).
    #[arg(long)]
    pub gcs: Option<SocketAddr>,
    /// Client mode: vehicle i sends to the GCS port + i.
    #[arg(long)]
    pub gcs_port_per_vehicle: bool,
    /// Address the vehicles bind.
    #[arg(long)]
    pub bind_ip: Option<IpAddr>,
    /// Vehicle i has sysid base_sysid + i.
    #[arg(long)]
    pub base_sysid: Option<u8>,
    /// Field origin "lat,lon,alt_m".
    #[arg(long, value_parser = parse_origin)]
    pub origin: Option<[f64; 3]>,
    /// Home grid spacing, m.
    #[arg(long)]
    pub spacing_m: Option<f64>,
    /// Simulated-time speed-up.
    #[arg(long)]
    pub speedup: Option<f64>,
    /// Seed of home jitter and faults.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Seconds after boot before arming is allowed (real SITL ~40).
    #[arg(long)]
    pub startup_s: Option<f64>,
    /// Packet loss probability, each direction.
    #[arg(long)]
    pub loss: Option<f64>,
    /// One-way delay, ms.
    #[arg(long)]
    pub delay_ms: Option<f64>,
    /// Random extra delay up to this, ms.
    #[arg(long)]
    pub jitter_ms: Option<f64>,
    /// Duplicate probability.
    #[arg(long)]
    pub duplicate: Option<f64>,
    /// Reorder probability.
    #[arg(long)]
    pub reorder: Option<f64>,
    /// Garbage datagrams per second to the GCS.
    #[arg(long)]
    pub garbage_hz: Option<f64>,
    /// Link cut: `SYSID@T1-T2` (or `SYSID@T1` for good), fleet seconds.
    #[arg(long = "cut", value_name = "SYSID@T1-T2")]
    pub cuts: Vec<String>,
    /// Crash: `SYSID@T` (or `SYSID@T-T2` to reboot at T2).
    #[arg(long = "crash", value_name = "SYSID@T")]
    pub crashes: Vec<String>,
    /// Pilot takeover (LOITER / AUTO.LOITER): `SYSID@T`.
    #[arg(long = "pilot", value_name = "SYSID@T")]
    pub pilots: Vec<String>,
    /// GPS failure (the EKF drifts, reports it, its failsafe lands): `SYSID@T`.
    #[arg(long = "gps-loss", value_name = "SYSID@T")]
    pub gps_losses: Vec<String>,
    /// MAVLink 2 signing passphrase (key = SHA-256 of it).
    #[arg(long)]
    pub signing_passphrase: Option<String>,
    /// Stop after this many seconds of wall time (default: until Ctrl-C).
    #[arg(long)]
    pub duration_s: Option<f64>,
}

fn parse_origin(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> =
        s.split(',').map(|x| x.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| e.to_string())?;
    match v.as_slice() {
        [a, b, c] => Ok([*a, *b, *c]),
        _ => Err("expected lat,lon,alt_m".into()),
    }
}

/// `SYSID@T1` or `SYSID@T1-T2`.
fn parse_event(s: &str) -> anyhow::Result<(u8, f64, Option<f64>)> {
    let (id, t) = s.split_once('@').with_context(|| format!("`{s}`: expected SYSID@T"))?;
    let id: u8 = id.trim().parse().with_context(|| format!("`{s}`: bad sysid"))?;
    let (a, b) = match t.split_once('-') {
        Some((a, b)) => (a, Some(b)),
        None => (t, None),
    };
    let a: f64 = a.trim().parse().with_context(|| format!("`{s}`: bad time"))?;
    let b = b.map(|b| b.trim().parse::<f64>()).transpose().with_context(|| format!("`{s}`: bad end time"))?;
    Ok((id, a, b))
}

/// Merges the config file and the flags into one fleet file.
pub fn resolve(args: &EmulatorArgs) -> anyhow::Result<FleetFile> {
    let mut f = match &args.config {
        Some(p) => FleetFile::load(p)?,
        None => FleetFile::default(),
    };
    macro_rules! set {
        ($($field:ident),*) => { $( if let Some(v) = args.$field.clone() { f.$field = v; } )* };
    }
    set!(vehicles, autopilot, base_port, mode, gcs, bind_ip, base_sysid, origin, spacing_m, speedup, seed);
    if args.gcs_port_per_vehicle {
        f.gcs_port_per_vehicle = true;
    }
    if args.signing_passphrase.is_some() {
        f.signing_passphrase = args.signing_passphrase.clone();
    }
    if let Some(s) = args.startup_s {
        let mut p =
            f.params.clone().unwrap_or_else(|| super::vehicle::AutopilotParams::for_autopilot(f.autopilot));
        p.startup_s = s;
        p.origin_set_s = p.origin_set_s.min(s);
        f.params = Some(p);
    }
    macro_rules! fault {
        ($($field:ident),*) => { $( if let Some(v) = args.$field { f.faults.$field = v; } )* };
    }
    fault!(loss, delay_ms, jitter_ms, duplicate, reorder, garbage_hz);
    // Targeted events become per-vehicle fault overrides.
    let mut targeted: Vec<(u8, FaultEvent)> = Vec::new();
    for c in &args.cuts {
        let (id, at_s, until_s) = parse_event(c)?;
        targeted.push((id, FaultEvent::Cut { at_s, until_s }));
    }
    for c in &args.crashes {
        let (id, at_s, restart_s) = parse_event(c)?;
        targeted.push((id, FaultEvent::Crash { at_s, restart_s }));
    }
    for c in &args.pilots {
        let (id, at_s, _) = parse_event(c)?;
        targeted.push((id, FaultEvent::Pilot { at_s }));
    }
    for c in &args.gps_losses {
        let (id, at_s, _) = parse_event(c)?;
        targeted.push((id, FaultEvent::GpsLoss { at_s }));
    }
    for (sysid, ev) in targeted {
        let index = (0..f.vehicles)
            .find(|&i| {
                let ov = f.vehicle.iter().find(|o| o.index == i);
                ov.and_then(|o| o.sysid).unwrap_or(f.base_sysid.wrapping_add(i as u8)) == sysid
            })
            .with_context(|| format!("no vehicle has sysid {sysid}"))?;
        let base = f.faults.clone();
        let pos = match f.vehicle.iter().position(|o| o.index == index) {
            Some(p) => p,
            None => {
                f.vehicle.push(super::config::VehicleOverride { index, ..Default::default() });
                f.vehicle.len() - 1
            }
        };
        f.vehicle[pos].faults.get_or_insert(base).events.push(ev);
    }
    Ok(f)
}

/// Entry point of `swarmcore emulator`.
pub fn run(args: EmulatorArgs) -> anyhow::Result<()> {
    let file = resolve(&args)?;
    let config = file.build()?;
    let rt = tokio::runtime::Runtime::new().context("tokio runtime")?;
    rt.block_on(async move {
        let cancel = tokio_util::sync::CancellationToken::new();
        let fleet = EmulatedFleet::spawn(config.clone(), cancel.clone()).await?;
        let first = NedFrame::new(fleet.handles()[0].home);
        println!(
            "{:>5}  {:<9}  {:<21}  {:<21}  {:>12}  {:>12}  {:>8}  {:>8}",
            "sysid", "autopilot", "vehicle udp", "gcs", "home lat", "home lon", "north_m", "east_m"
        );
        for (h, v) in fleet.handles().iter().zip(&config.vehicles) {
            let gcs = match v.transport {
                EmulatedTransport::Client { gcs, .. } => gcs.to_string(),
                EmulatedTransport::Listen { .. } => "(listens)".into(),
            };
            let d = first.to_ned(h.home);
            println!(
                "{:>5}  {:<9}  {:<21}  {:<21}  {:>12.7}  {:>12.7}  {:>8.2}  {:>8.2}",
                h.sysid,
                format!("{:?}", h.autopilot).to_lowercase(),
                h.local_addr.to_string(),
                gcs,
                h.home.lat_deg,
                h.home.lon_deg,
                d.x,
                d.y
            );
        }
        match args.duration_s {
            Some(s) if s.is_finite() && s >= 0.0 => {
                tokio::select! {
                    _ = tokio::time::sleep(std::time::Duration::from_secs_f64(s)) => {}
                    _ = tokio::signal::ctrl_c() => {}
                }
            }
            _ => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
        cancel.cancel();
        fleet.join().await;
        anyhow::Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        args: EmulatorArgs,
    }

    #[test]
    fn flags_become_targeted_fault_events() {
        let w = Wrap::try_parse_from([
            "x",
            "--vehicles",
            "4",
            "--autopilot",
            "px4",
            "--loss",
            "0.1",
            "--cut",
            "2@10-20",
            "--crash",
            "3@5",
            "--pilot",
            "2@30",
        ])
        .expect("parses");
        let f = resolve(&w.args).expect("resolves");
        let c = f.build().expect("builds");
        assert_eq!(c.vehicles.len(), 4);
        assert!(c.vehicles.iter().all(|v| v.spec.autopilot == Autopilot::Px4));
        let v2 = &c.vehicles[1].faults;
        assert!(v2.is_cut(15.0) && !v2.is_cut(25.0) && v2.loss == 0.1);
        assert_eq!(v2.pilot_times(), vec![30.0]);
        assert!(c.vehicles[2].faults.is_crashed(100.0));
        assert!(!c.vehicles[0].faults.is_cut(15.0));
        let bad = Wrap::try_parse_from(["x", "--cut", "9@1-2"]).expect("parses");
        assert!(resolve(&bad.args).is_err(), "no vehicle has sysid 9");
    }
}
