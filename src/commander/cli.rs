//! `swarmcore run` and `swarmcore demo`: argument structs, signal handling
//! and the user-facing summary on stdout.

use super::config::{MissionConfig, StartMode};
use super::demo::{DemoFault, DemoOptions, DemoReport};
use super::service::{self, RunOptions, RunReport};
use crate::sitl::vehicle::Autopilot;
use std::net::SocketAddr;
use std::path::PathBuf;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// Arguments of `swarmcore run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// The mission file (TOML).
    #[arg(long)]
    pub config: PathBuf,
    /// Run folder (default `runs/<UTC timestamp>/`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// `auto` takes off once connected; `manual` waits for `swarmcore ctl start`.
    #[arg(long, value_enum)]
    pub start: Option<StartMode>,
    /// Override `[api] bind`.
    #[arg(long)]
    pub api: Option<SocketAddr>,
    /// No live status line on stderr.
    #[arg(long)]
    pub no_status: bool,
}

/// Arguments of `swarmcore demo`.
#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    /// Number of built-in vehicles.
    #[arg(long, default_value_t = 3)]
    pub vehicles: usize,
    /// Which autopilot the built-in vehicles imitate.
    #[arg(long, value_enum, default_value = "ardupilot")]
    pub autopilot: DemoAutopilot,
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
    /// API address (default 127.0.0.1:8710; port 0 picks a free one).
    #[arg(long, default_value = "127.0.0.1:8710")]
    pub api: SocketAddr,
    /// No live status line.
    #[arg(long)]
    pub no_status: bool,
}

/// The autopilot of the built-in fleet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DemoAutopilot {
    /// ArduPilot Copter-like.
    Ardupilot,
    /// PX4-like.
    Px4,
}

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread().enable_all().build()?)
}

/// Cancels `cancel` on the first SIGINT / SIGTERM; exits at once on the second.
fn spawn_signals(cancel: CancellationToken) {
    tokio::spawn(async move {
        let mut count = 0;
        loop {
            wait_signal().await;
            count += 1;
            if count == 1 {
                tracing::warn!(
                    "signal: putting every vehicle in its hold mode, then exiting (again to exit now)"
                );
                cancel.cancel();
            } else {
                eprintln!("second signal: exiting at once");
                std::process::exit(130);
            }
        }
    });
}

async fn wait_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// Entry point of `swarmcore run`.
pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let cfg = MissionConfig::load(&args.config)?;
    let out = args.out.unwrap_or_else(service::default_out_dir);
    let rt = runtime()?;
    let report = rt.block_on(async move {
        let cancel = CancellationToken::new();
        spawn_signals(cancel.clone());
        let tracker = TaskTracker::new();
        let mut ro = RunOptions::new(out);
        ro.start = args.start;
        ro.api_bind = args.api;
        // The status line is for people: only on a terminal (JSON logs stay clean).
        ro.status_line = !args.no_status && std::io::IsTerminal::is_terminal(&std::io::stderr());
        let h = service::start(cfg, ro, cancel.clone(), &tracker).await?;
        if let Some(a) = h.api_addr {
            eprintln!("API on http://{a}/v1/status");
        }
        let rep = h.task.await?;
        tracker.close();
        let _ = tokio::time::timeout(std::time::Duration::from_secs(3), tracker.wait()).await;
        anyhow::Ok(rep)
    })?;
    print_report(&report, None);
    if let Some(e) = report.events.iter().find(|e| e.kind == "aborted") {
        anyhow::bail!("mission aborted: {}", e.detail);
    }
    let ok = report.shutdown.iter().all(|(_, ok, _)| *ok);
    if !ok {
        anyhow::bail!("some vehicles did not confirm their hold mode (see above)");
    }
    Ok(())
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
    opts.autopilot = match args.autopilot {
        DemoAutopilot::Ardupilot => Autopilot::Ardupilot,
        DemoAutopilot::Px4 => Autopilot::Px4,
    };
    opts.speedup = args.speedup;
    opts.api = Some(args.api);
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
        anyhow::Ok(super::demo::run(opts).await?)
    });
    let report: DemoReport = report?;
    print_report(&report.run, Some(&report));
    println!("wall time: {:.1} s", wall.elapsed().as_secs_f64());
    if !report.completed {
        anyhow::bail!("the demo mission did not complete");
    }
    Ok(())
}

fn print_report(r: &RunReport, demo: Option<&DemoReport>) {
    println!();
    println!("== {} ==", r.status.mission.name);
    println!(
        "mission phase: {}   mission time: {:.1} s   ticks: {}   overruns: {}",
        r.status.mission.phase, r.duration_s, r.status.mission.ticks, r.overruns
    );
    if let Some(d) = demo {
        match d.cut_at_s {
            Some(t) => println!("fault: link cut at t = {t:.1} s"),
            None => println!("fault: none"),
        }
    }
    for e in r
        .events
        .iter()
        .filter(|e| matches!(e.kind.as_str(), "lost" | "arrived" | "breach" | "preempted" | "aborted"))
    {
        println!(
            "  t={:>6.1}s {:<10} {}{}",
            e.t_s,
            e.kind,
            e.uav.map(|u| format!("UAV {u}: ")).unwrap_or_default(),
            e.detail
        );
    }
    if let Some(s) = &r.summary {
        println!(
            "success: {}   collision: {}   time to arrive: {}   reconfigurations: {}",
            s.success,
            s.collision,
            s.time_to_arrive_s.map(|t| format!("{t:.1} s")).unwrap_or_else(|| "-".into()),
            s.reconfigurations
        );
        if let Some(m) = &s.min_separation {
            println!("closest pair: UAVs {:?} at {:.2} m (t = {:.1} s)", m.uavs, m.distance_m, m.t_s);
        }
        if let Some(c) = &s.min_obstacle_clearance {
            println!("closest obstacle approach: UAV {} at {:.2} m", c.uav, c.distance_m);
        }
        println!("{:>5} {:>6} {:>8} {:>10} {:>12}", "UAV", "live", "arrived", "path m", "to target m");
        for u in &s.uavs {
            println!(
                "{:>5} {:>6} {:>8} {:>10.1} {:>12}",
                u.id,
                u.live,
                u.arrived,
                u.path_length_m,
                u.final_distance_to_target_m.map(|d| format!("{d:.1}")).unwrap_or_else(|| "-".into())
            );
        }
    }
    println!("separation breaches: {}", r.status.mission.separation_breaches);
    for (id, ok, detail) in &r.shutdown {
        println!("shutdown: UAV {id}: {}{detail}", if *ok { "" } else { "WARNING " });
    }
    if let Some(d) = demo {
        let modes: Vec<String> =
            d.final_modes.iter().map(|(id, m, armed)| format!("#{id} mode {m} armed {armed}")).collect();
        println!("final vehicle modes: {}", modes.join(", "));
    }
    println!("run folder: {}", r.out_dir.display());
}
