//! `swarmcore run`: its arguments, signal handling and the user-facing
//! summary on stdout (the demo's CLI reuses the last two).

use super::config::{MissionConfig, StartMode};
use super::service::{self, RunOptions, RunReport};
use crate::api::status::MissionEventKind;
use crate::files::parse_name;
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
    #[arg(long, value_name = "auto|manual", value_parser = parse_name::<StartMode>)]
    pub start: Option<StartMode>,
    /// Override `[api] bind`.
    #[arg(long)]
    pub api: Option<SocketAddr>,
    /// No live status line on stderr.
    #[arg(long)]
    pub no_status: bool,
}

/// Arguments of `swarmcore relay`.
#[derive(Debug, clap::Args)]
pub struct RelayArgs {
    /// A Zenoh endpoint to listen on for the sites (`tcp/ADDR:PORT`);
    /// give it again for several.
    #[arg(long, default_value = "tcp/0.0.0.0:7447", value_parser = parse_endpoint)]
    pub listen: Vec<String>,
    /// Another relay to connect to (`tcp/ADDR:PORT`), e.g. the one of
    /// another network; give it again for several.
    #[arg(long, value_parser = parse_endpoint)]
    pub connect: Vec<String>,
}

fn parse_endpoint(s: &str) -> Result<String, String> {
    super::config::check_zenoh_endpoint(s).map(|()| s.to_string())
}

/// Entry point of `swarmcore relay`: the router until SIGINT / SIGTERM.
pub fn relay(args: RelayArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async move {
        let cancel = CancellationToken::new();
        let stop = cancel.clone();
        tokio::spawn(async move {
            wait_signal().await;
            stop.cancel();
        });
        super::cluster::relay(&args.listen, &args.connect, cancel).await
    })?;
    Ok(())
}

/// The multi-threaded tokio runtime the commands run on.
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread().enable_all().build()?)
}

/// Cancels `cancel` on the first SIGINT / SIGTERM; exits at once on the second.
pub fn spawn_signals(cancel: CancellationToken) {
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
            eprintln!("live view: http://{a}/   (API: http://{a}/v1/status)");
        }
        let rep = h.task.await?;
        tracker.close();
        let _ = tokio::time::timeout(std::time::Duration::from_secs(3), tracker.wait()).await;
        anyhow::Ok(rep)
    })?;
    print_report(&report, None, None);
    if let Some(e) = report.events.iter().find(|e| e.kind == MissionEventKind::Aborted) {
        anyhow::bail!("mission aborted: {}", e.detail);
    }
    let ok = report.shutdown.iter().all(|(_, ok, _)| *ok);
    if !ok {
        anyhow::bail!("some vehicles did not confirm their hold mode (see above)");
    }
    Ok(())
}

/// Prints a run's report on stdout. `fault` is a line said after the
/// mission line, `final_modes` one said before the run folder (the demo
/// knows both; a real run knows neither).
pub fn print_report(r: &RunReport, fault: Option<&str>, final_modes: Option<&str>) {
    println!();
    println!("== {} ==", r.status.mission.name);
    println!(
        "mission phase: {}   mission time: {:.1} s   ticks: {}   overruns: {}",
        r.status.mission.phase, r.duration_s, r.status.mission.ticks, r.overruns
    );
    if let Some(f) = fault {
        println!("{f}");
    }
    // The events an operator is shown, but the shutdown hold's: the
    // `shutdown:` lines below give each vehicle's.
    let listed = |k: MissionEventKind| {
        k.importance().shown() && !matches!(k, MissionEventKind::HoldConfirmed | MissionEventKind::HoldFailed)
    };
    for e in r.events.iter().filter(|e| listed(e.kind)) {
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
            "success: {}   collision: {}   time to arrive: {}   reconfigurations: {}   stalls: {}   fills: {}",
            s.success,
            s.collision,
            s.time_to_arrive_s.map(|t| format!("{t:.1} s")).unwrap_or_else(|| "-".into()),
            s.reconfigurations,
            s.stalls,
            s.fills_placed
        );
        if let Some(m) = &s.min_separation {
            println!("closest pair: UAVs {:?} at {:.2} m (t = {:.1} s)", m.uavs, m.distance_m, m.t_s);
        }
        if let Some(m) = &s.min_separation_cross_site {
            println!(
                "closest cross-site pair: UAV {} and {} at {:.2} m (t = {:.1} s, as planned here)",
                m.uav, m.remote, m.distance_m, m.t_s
            );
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
    if let Some(m) = final_modes {
        println!("{m}");
    }
    println!("run folder: {}", r.out_dir.display());
}
