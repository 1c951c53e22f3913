//! `swarmcore demo`: its arguments and entry point.

use super::{DemoFault, DemoOptions, DemoReport};
use crate::autopilot::Autopilot;
use crate::commander::cli::{print_report, runtime, spawn_signals};
use crate::commander::service;
use crate::files::parse_name;
use std::net::SocketAddr;
use std::path::PathBuf;
use tokio_util::sync::CancellationToken;

/// Arguments of `swarmcore demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Number of built-in vehicles.
    #[arg(long, default_value_t = 3)]
    pub vehicles: usize,
    /// Which autopilot the built-in vehicles imitate.
    #[arg(long, value_name = "ardupilot|px4", value_parser = parse_name::<Autopilot>, default_value = "ardupilot")]
    pub autopilot: Autopilot,
    /// A paper scenario to fly instead (its map, starts and targets), e.g.
    /// configs/paper/three-different-starts.toml.
    #[arg(long)]
    pub scenario: Option<PathBuf>,
    /// Fly clean: no link cut halfway.
    #[arg(long)]
    pub no_fault: bool,
    /// Simulated-time speed-up of fleet and commander together.
    #[arg(long, default_value_t = 1.0)]
    pub speedup: f64,
    /// The mission file (default configs/demo.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run folder (default `runs/<UTC timestamp>/`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// API address, over the mission file's `[api] bind` (which defaults to
    /// 127.0.0.1:8710); port 0 picks a free one.
    #[arg(long)]
    pub api: Option<SocketAddr>,
    /// No live status line.
    #[arg(long)]
    pub no_status: bool,
}

/// Where the demo's API listens: the `--api` flag when given, else the
/// mission file's `[api]` (none when it is disabled there). A flag not given
/// must not override the file.
fn api_bind(flag: Option<SocketAddr>, file: &crate::commander::config::ApiSection) -> Option<SocketAddr> {
    flag.or(file.enabled.then_some(file.bind))
}

/// Entry point of `swarmcore demo`.
pub fn demo(args: DemoArgs) -> anyhow::Result<()> {
    let out = args.out.unwrap_or_else(service::default_out_dir);
    let mut opts = DemoOptions::new(out);
    if let Some(c) = args.config {
        opts.config = c;
    }
    opts.scenario = args.scenario;
    opts.vehicles = args.vehicles;
    opts.autopilot = args.autopilot;
    opts.speedup = args.speedup;
    opts.api = api_bind(args.api, &crate::commander::config::MissionConfig::load(&opts.config)?.api);
    opts.on_api = Some(|a| eprintln!("live view: http://{a}/   (API: http://{a}/v1/status)"));
    opts.status_line = !args.no_status && std::io::IsTerminal::is_terminal(&std::io::stderr());
    let n = if opts.scenario.is_some() { 0 } else { opts.vehicles };
    opts.fault = if args.no_fault { DemoFault::None } else { DemoFault::CutHalfway(n.clamp(1, 255) as u8) };
    let wall = std::time::Instant::now();
    let rt = runtime()?;
    let report = rt.block_on(async move {
        let cancel = CancellationToken::new();
        spawn_signals(cancel.clone());
        if opts.scenario.is_some() && !args.no_fault {
            // Cut the highest sysid of the scenario.
            let s = crate::sim::scenario::Scenario::load(
                opts.scenario.as_deref().unwrap_or(std::path::Path::new("")),
            )?;
            let id = s.uavs.iter().map(|u| u.id).max().unwrap_or(1);
            opts.fault = DemoFault::CutHalfway(id as u8);
        }
        opts.stop = cancel;
        anyhow::Ok(super::run(opts).await?)
    });
    let report: DemoReport = report?;
    let fault = match report.cut_at_s {
        Some(t) => format!("fault: link cut at t = {t:.1} s"),
        None => "fault: none".to_string(),
    };
    let modes: Vec<String> = report
        .final_modes
        .iter()
        .map(|&(id, m, armed)| {
            format!("#{id} {} {}", args.autopilot.mode_name(m), if armed { "armed" } else { "disarmed" })
        })
        .collect();
    let modes = format!("final vehicle modes: {}", modes.join(", "));
    print_report(&report.run, Some(&fault), Some(&modes));
    println!("wall time: {:.1} s", wall.elapsed().as_secs_f64());
    if !report.completed {
        anyhow::bail!("the demo mission did not complete");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::commander::config::ApiSection;

    #[test]
    fn the_api_flag_wins_and_without_it_the_file_decides() {
        let at = |s: &str| s.parse::<SocketAddr>().expect("address");
        let file = ApiSection { bind: at("127.0.0.1:9123"), ..ApiSection::default() };
        assert_eq!(api_bind(None, &file), Some(at("127.0.0.1:9123")));
        assert_eq!(api_bind(Some(at("127.0.0.1:0")), &file), Some(at("127.0.0.1:0")));
        let off = ApiSection { enabled: false, ..file };
        assert_eq!(api_bind(None, &off), None);
        assert_eq!(api_bind(Some(at("127.0.0.1:7000")), &off), Some(at("127.0.0.1:7000")));
    }
}
