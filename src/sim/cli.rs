//! `swarmcore sim`, `swarmcore experiments`, `swarmcore check`.

use super::experiments::{self, Variant};
use super::runner::{run, scenario_bounds, SimRunOptions};
use super::scale;
use super::scenario::Scenario;
use crate::world::World;
use std::path::PathBuf;

/// Arguments of `swarmcore sim`.
#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
    /// Run folder (default `runs/sim-<scenario name>[-<variant>]`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Turn off inter-UAV repulsion.
    #[arg(long)]
    pub no_uav_repulsion: bool,
    /// Turn off the virtual-core attraction.
    #[arg(long)]
    pub no_core: bool,
    /// Turn off backtracking-filling.
    #[arg(long)]
    pub no_fill: bool,
    /// Turn off the disturbance mu_t.
    #[arg(long)]
    pub no_disturbance: bool,
    /// Seed (start jitter, k-means); overrides the scenario's `sim.seed`.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Do not write state.jsonl.
    #[arg(long)]
    pub no_state: bool,
}

/// Entry point of `swarmcore sim`: runs the scenario, prints summary.json.
pub fn sim(args: SimArgs) -> anyhow::Result<()> {
    let mut s = Scenario::load(&args.scenario)?;
    let v = Variant {
        uav_repulsion: !args.no_uav_repulsion,
        core: !args.no_core,
        fill: !args.no_fill,
        disturbance: !args.no_disturbance,
    };
    v.apply(&mut s);
    if let Some(seed) = args.seed {
        s.sim.seed = seed;
    }
    let out = args.out.unwrap_or_else(|| {
        let suffix = if v == Variant::FULL { String::new() } else { format!("-{}", v.slug()) };
        PathBuf::from("runs").join(format!("sim-{}{suffix}", s.name))
    });
    let opts = SimRunOptions { write_state: !args.no_state, ..SimRunOptions::default() };
    let summary = run(&s, &out, &opts)?;
    println!("{}", serde_json::to_string_pretty(&summary)?);
    eprintln!(
        "{}: {} (time to arrive {}), run folder {}",
        s.name,
        if summary.success { "success" } else { "FAILED" },
        summary.time_to_arrive_s.map_or("-".into(), |t| format!("{t:.1} s")),
        out.display()
    );
    Ok(())
}

/// Arguments of `swarmcore experiments`.
#[derive(Debug, clap::Args)]
pub struct ExperimentsArgs {
    /// Which matrix: `paper` (every experiment of the paper's section IV)
    /// or `scale` (one group of 3, 10, 30, 100 and 200 UAVs across each of
    /// the paper's maps, several seeds).
    pub matrix: String,
    /// Output folder (default `runs/experiments-<matrix>`); each run gets a
    /// sub-folder and the table goes to `experiments.md`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Folder of the paper scenarios (default `configs/paper`).
    #[arg(long)]
    pub configs: Option<PathBuf>,
    /// Run only the rows whose scenario name contains this.
    #[arg(long)]
    pub only: Option<String>,
    /// Do not write state.jsonl files (faster, smaller).
    #[arg(long)]
    pub no_state: bool,
    /// `scale`: seeds per map and size (start jitter and k-means).
    #[arg(long, default_value_t = 5)]
    pub seeds: u64,
    /// `scale`: the controller's minimum separation, metres (default: the
    /// offline 2 m; live flight brakes at `[safety] min_separation_m` + 1).
    #[arg(long)]
    pub min_separation: Option<f64>,
    /// `scale`: fly the far mark instead (10 groups of 100 crossing the
    /// urban map; `cargo bench --bench far_mark` times its ticks).
    #[arg(long)]
    pub far_mark: bool,
}

/// Entry point of `swarmcore experiments`: runs the matrix and prints one
/// Markdown table beside the paper's figures.
pub fn experiments(args: ExperimentsArgs) -> anyhow::Result<()> {
    match args.matrix.as_str() {
        "paper" => {}
        "scale" => return scale_experiments(args),
        m => anyhow::bail!("unknown experiment matrix `{m}` (known: paper, scale)"),
    }
    let configs = args.configs.unwrap_or_else(experiments::default_configs_dir);
    let out = args.out.unwrap_or_else(|| PathBuf::from("runs/experiments-paper"));
    let rows: Vec<_> = experiments::paper_matrix()
        .into_iter()
        .filter(|r| args.only.as_deref().is_none_or(|o| r.scenario.contains(o)))
        .collect();
    let opts = SimRunOptions { write_state: !args.no_state, ..SimRunOptions::default() };
    let mut results = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        eprintln!("[{}/{}] {} ({})", i + 1, rows.len(), row.scenario, row.variant.label());
        let summary = experiments::run_row(&configs, &out, row, &opts)?;
        results.push((row.clone(), summary));
    }
    let table = experiments::markdown_table(&results);
    std::fs::create_dir_all(&out)?;
    let path = out.join("experiments.md");
    std::fs::write(&path, format!("# swarmcore: the paper's experiments\n\n{table}"))?;
    println!("{table}");
    eprintln!("wrote {} and one run folder per row under {}", path.display(), out.display());
    Ok(())
}

/// `swarmcore experiments scale`: the matrix of [`super::scale`], one line
/// of progress per run, one Markdown table at the end.
fn scale_experiments(args: ExperimentsArgs) -> anyhow::Result<()> {
    if let Some(m) = args.min_separation.filter(|m| !(m.is_finite() && *m > 0.0)) {
        anyhow::bail!("--min-separation {m}: must be a positive number of metres");
    }
    if args.seeds == 0 {
        anyhow::bail!("--seeds 0: at least one seed");
    }
    let configs = args.configs.unwrap_or_else(experiments::default_configs_dir);
    let maps = configs.parent().map(|p| p.join("maps")).unwrap_or_else(|| PathBuf::from("configs/maps"));
    let out = args.out.unwrap_or_else(|| PathBuf::from("runs/experiments-scale"));
    let opts = SimRunOptions { write_state: !args.no_state, ..SimRunOptions::default() };
    if args.far_mark {
        let s = scale::far_mark(&maps, 10, 100)?;
        let summary = super::run(&s, &out.join("far-mark"), &opts)?;
        let arrived = summary.uavs.iter().filter(|u| u.arrived).count();
        println!(
            "far mark: {} of {} UAVs arrived ({}), closest pair {}, run folder {}",
            arrived,
            summary.uavs.len(),
            summary.time_to_arrive_s.map_or("not every group".into(), |t| format!("every group by {t:.0} s")),
            summary.min_separation.as_ref().map_or("-".into(), |m| format!("{:.2} m", m.distance_m)),
            out.join("far-mark").display()
        );
        return Ok(());
    }
    let runs: Vec<_> = scale::scale_matrix(args.seeds, args.min_separation)
        .into_iter()
        .filter(|r| args.only.as_deref().is_none_or(|o| r.slug().contains(o)))
        .collect();
    if runs.is_empty() {
        anyhow::bail!("--only {:?} matches no run (runs are named like irregular-100-s3)", args.only);
    }
    let mut results = Vec::new();
    for (i, r) in runs.iter().enumerate() {
        let started = std::time::Instant::now();
        let summary = scale::run_scale(&maps, &out, r, &opts)?;
        eprintln!(
            "[{}/{}] {}: {} in {:.1} s of wall time",
            i + 1,
            runs.len(),
            r.slug(),
            match summary.time_to_arrive_s {
                Some(t) if summary.success => format!("arrived at {t:.0} s"),
                _ => "FAILED".into(),
            },
            started.elapsed().as_secs_f64()
        );
        results.push((*r, summary));
    }
    let table = scale::markdown_table(&results);
    std::fs::create_dir_all(&out)?;
    let path = out.join("experiments.md");
    std::fs::write(
        &path,
        format!("# swarmcore: one group of 3 to 200 UAVs across the paper's maps\n\n{table}"),
    )?;
    println!("{table}");
    eprintln!("wrote {} and one run folder per run under {}", path.display(), out.display());
    Ok(())
}

/// Arguments of `swarmcore check`.
#[derive(Debug, clap::Args)]
pub struct CheckArgs {
    /// Scenario file (TOML).
    #[arg(long)]
    pub scenario: PathBuf,
}

/// Entry point of `swarmcore check`: validates a scenario, prints the
/// resolved parameters (every default filled in) and any warnings.
pub fn check(args: CheckArgs) -> anyhow::Result<()> {
    let s = Scenario::load(&args.scenario)?;
    let world = World::from_config_at(&s.world, &s.path, s.base_dir(), None)?;
    let warnings = super::scenario::warnings(&s, &world);
    println!("# {} resolved: every default filled in", args.scenario.display());
    println!("{}", toml::to_string(&s)?);
    println!(
        "# obstacles: {}; bounds [min_n, min_e, max_n, max_e] = {:?}",
        world.len(),
        scenario_bounds(&s, &world)
    );
    if warnings.is_empty() {
        println!("# no warnings");
    } else {
        for w in &warnings {
            println!("warning: {w}");
        }
    }
    Ok(())
}
