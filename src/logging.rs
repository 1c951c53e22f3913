//! Logging set-up for the binary: `tracing` to stderr (text or JSON,
//! filtered by `RUST_LOG`, default `info`) and, for the commands that fly,
//! the full log as JSON lines in the run folder (`swarmcore.log`).
//!
//! An operator at a terminal watching `demo` or `run` gets a quiet stderr:
//! the status line and the events they act on (printed by the commander),
//! warnings and errors from elsewhere, not every lifecycle step. `RUST_LOG`
//! or `--log-format json` bring the whole log back to stderr.

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// How log lines are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object per line, for machines.
    Json,
}

/// What [`init`] sets up.
#[derive(Debug, Clone, Copy)]
pub struct LogSetup {
    /// The stderr format.
    pub format: LogFormat,
    /// Quiet stderr: warnings and errors only, the commander printing the
    /// operator's events itself (an interactive `demo` / `run` without
    /// `RUST_LOG`).
    pub quiet: bool,
    /// Keep the whole log for the run folder ([`open_run_log`]).
    pub run_log: bool,
}

/// Where the mission events are logged from: in quiet mode the commander
/// prints the ones an operator acts on itself, so stderr skips them.
const MISSION_EVENTS_TARGET: &str = "swarmcore::commander::service";

static QUIET: AtomicBool = AtomicBool::new(false);

/// The run log: lines are held in memory until the run folder is known,
/// then written there as they come.
enum RunLog {
    Off,
    Buffer(Vec<u8>),
    File(std::fs::File),
}

static RUN_LOG: Mutex<RunLog> = Mutex::new(RunLog::Off);

/// A `MakeWriter` for the run log.
struct RunLogWriter;

impl Write for RunLogWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let Ok(mut log) = RUN_LOG.lock() else { return Ok(buf.len()) };
        match &mut *log {
            RunLog::Off => {}
            // Bounded: a run that never opens its folder keeps the first 4 MiB.
            RunLog::Buffer(b) if b.len() < 4 << 20 => b.extend_from_slice(buf),
            RunLog::Buffer(_) => {}
            RunLog::File(f) => f.write_all(buf)?,
        }
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        match RUN_LOG.lock().as_deref_mut() {
            Ok(RunLog::File(f)) => f.flush(),
            _ => Ok(()),
        }
    }
}

impl<'a> tracing_subscriber::fmt::MakeWriter<'a> for RunLogWriter {
    type Writer = RunLogWriter;
    fn make_writer(&'a self) -> Self::Writer {
        RunLogWriter
    }
}

/// Installs the global subscriber; call once, from `main`.
pub fn init(setup: LogSetup) {
    use tracing_subscriber::filter::{filter_fn, EnvFilter, LevelFilter};
    use tracing_subscriber::prelude::*;
    use tracing_subscriber::{fmt, Layer};
    let from_env = std::env::var_os("RUST_LOG").is_some();
    let filter = || EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let quiet = setup.quiet && !from_env && setup.format == LogFormat::Text;
    QUIET.store(quiet, Ordering::Relaxed);
    let stderr = match setup.format {
        // Colour only for a terminal: a log piped to a file or a pager
        // must not carry escape codes.
        LogFormat::Text => fmt::layer()
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .with_writer(std::io::stderr)
            .boxed(),
        LogFormat::Json => fmt::layer().json().with_writer(std::io::stderr).boxed(),
    };
    let stderr = if quiet {
        stderr
            .with_filter(LevelFilter::WARN)
            .with_filter(filter_fn(|m| m.target() != MISSION_EVENTS_TARGET))
            .boxed()
    } else {
        stderr.with_filter(filter()).boxed()
    };
    let run_log = setup.run_log.then(|| {
        if let Ok(mut log) = RUN_LOG.lock() {
            *log = RunLog::Buffer(Vec::new());
        }
        fmt::layer().json().with_writer(RunLogWriter).with_filter(filter())
    });
    tracing_subscriber::registry().with(stderr).with(run_log).init();
}

/// True when stderr is quiet ([`LogSetup::quiet`]): the commander then
/// prints the events an operator acts on above its status line.
pub fn quiet() -> bool {
    QUIET.load(Ordering::Relaxed)
}

/// Sends the run log to `path` from now on, with what was logged before.
/// Does nothing unless [`init`] kept a run log (library users and tests
/// get no file). An error is the caller's to report.
pub fn open_run_log(path: &Path) -> std::io::Result<()> {
    let Ok(mut log) = RUN_LOG.lock() else { return Ok(()) };
    if matches!(*log, RunLog::Off) {
        return Ok(());
    }
    let mut f = std::fs::File::create(path)?;
    if let RunLog::Buffer(b) = &*log {
        f.write_all(b)?;
    }
    *log = RunLog::File(f);
    Ok(())
}
