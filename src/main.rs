//! swarmcore command line: each subcommand is a thin call into the library.

use clap::{Parser, Subcommand};

/// A MAVLink ground-control swarm commander (virtual-core APF).
#[derive(Parser)]
#[command(name = "swarmcore", version, about)]
struct Cli {
    /// Log format on stderr (`json`, or `RUST_LOG`, shows the whole log
    /// there; an interactive `demo` / `run` otherwise shows only the status
    /// line and the events an operator acts on, the whole log going to the
    /// run folder's `swarmcore.log`).
    #[arg(long, global = true, value_enum, default_value = "text")]
    log_format: swarmcore::logging::LogFormat,
    #[command(subcommand)]
    command: Command,
}

// Parsed once per process: the size of the largest arguments costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand)]
enum Command {
    /// Run one offline simulation of a scenario file.
    Sim(swarmcore::sim::cli::SimArgs),
    /// Run an experiment matrix (`paper`: every experiment of the paper).
    Experiments(swarmcore::sim::cli::ExperimentsArgs),
    /// Validate a scenario file and print its resolved parameters.
    Check(swarmcore::sim::cli::CheckArgs),
    /// Re-render the plots and summary of a run folder.
    Report(swarmcore::report::cli::ReportArgs),
    /// Start built-in autopilots (ArduPilot-like, PX4-like) on UDP ports
    /// (`sitl` is its former name).
    #[command(visible_alias = "sitl")]
    Emulator(swarmcore::emulator::cli::EmulatorArgs),
    /// Fly a mission against real or SITL autopilots.
    Run(swarmcore::commander::cli::RunArgs),
    /// Fly the built-in demo: simulated autopilots over loopback UDP.
    Demo(swarmcore::demo::cli::DemoArgs),
    /// Talk to a running commander's API.
    Ctl(swarmcore::api::cli::CtlArgs),
    /// Route the sites of a mission (`[cluster] mode = "client"`): a Zenoh router.
    Relay(swarmcore::commander::cli::RelayArgs),
}

/// A failed command prints its error chain on one line and exits 1; never a
/// stack trace (RUST_BACKTRACE is often set on development machines, and a
/// bad file is the user's to fix, not a crash).
fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // The commands that fly keep their whole log in the run folder; at a
    // terminal they show the status line and the operator's events only.
    let flies = matches!(cli.command, Command::Run(_) | Command::Demo(_));
    swarmcore::logging::init(swarmcore::logging::LogSetup {
        format: cli.log_format,
        quiet: flies && std::io::IsTerminal::is_terminal(&std::io::stderr()),
        run_log: flies,
    });
    match run(cli.command) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            std::process::ExitCode::FAILURE
        }
    }
}

/// The error and its causes, `: `-joined, leaving out a cause whose text
/// the message already carries (our errors name their cause in their own
/// text, as a user reads them in logs too).
fn one_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if !line.contains(&text) {
            if !line.is_empty() {
                line.push_str(": ");
            }
            line.push_str(&text);
        }
    }
    line
}

fn run(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Sim(a) => swarmcore::sim::cli::sim(a),
        Command::Experiments(a) => swarmcore::sim::cli::experiments(a),
        Command::Check(a) => swarmcore::sim::cli::check(a),
        Command::Report(a) => swarmcore::report::cli::report(a),
        Command::Emulator(a) => swarmcore::emulator::cli::run(a),
        Command::Run(a) => swarmcore::commander::cli::run(a),
        Command::Demo(a) => swarmcore::demo::cli::demo(a),
        Command::Ctl(a) => swarmcore::api::cli::ctl(a),
        Command::Relay(a) => swarmcore::commander::cli::relay(a),
    }
}
