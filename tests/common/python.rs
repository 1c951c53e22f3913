//! The pymavlink harness's virtualenv (`target/harness-venv`, from
//! `sitl/harness/requirements.txt`) and bounded child processes, for every
//! test that runs Python against swarmcore.

use sha2::{Digest, Sha256};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Time allowed for creating the venv and installing the pinned packages.
pub const INSTALL_TIMEOUT: Duration = Duration::from_secs(600);
/// Time allowed for the whole pytest run.
pub const PYTEST_TIMEOUT: Duration = Duration::from_secs(900);

/// One line on the uncaptured stderr.
pub fn say(line: &str) {
    // Written to the raw stderr handle, which libtest does not capture: the
    // skip notice and the summary show even when the test passes.
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// The crate's root.
pub fn manifest_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Cargo's target folder (CARGO_TARGET_DIR or `target/`).
pub fn target_dir() -> PathBuf {
    match std::env::var_os("CARGO_TARGET_DIR") {
        Some(d) => {
            let d = PathBuf::from(d);
            if d.is_absolute() {
                d
            } else {
                manifest_dir().join(d)
            }
        }
        None => manifest_dir().join("target"),
    }
}

/// Outcome of a bounded child process.
pub struct Ran {
    pub ok: bool,
    pub code: Option<i32>,
    pub output: String,
    pub timed_out: bool,
}

/// Run `cmd`, collecting stdout+stderr, killing it after `timeout`.
pub fn run_bounded(mut cmd: Command, timeout: Duration) -> Result<Ran, String> {
    let shown = format!("{cmd:?}");
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start {shown}: {e}"))?;
    let mut out = child.stdout.take();
    let mut err = child.stderr.take();
    let t_out = std::thread::spawn(move || {
        let mut s = String::new();
        if let Some(o) = out.as_mut() {
            let _ = o.read_to_string(&mut s);
        }
        s
    });
    let t_err = std::thread::spawn(move || {
        let mut s = String::new();
        if let Some(e) = err.as_mut() {
            let _ = e.read_to_string(&mut s);
        }
        s
    });
    let start = Instant::now();
    let mut timed_out = false;
    let status = loop {
        match child.try_wait() {
            Ok(Some(st)) => break Some(st),
            Ok(None) if start.elapsed() > timeout => {
                timed_out = true;
                let _ = child.kill();
                break child.wait().ok();
            }
            Ok(None) => std::thread::sleep(Duration::from_millis(100)),
            Err(e) => return Err(format!("waiting for {shown}: {e}")),
        }
    };
    let mut output = t_out.join().unwrap_or_default();
    output.push_str(&t_err.join().unwrap_or_default());
    Ok(Ran {
        ok: !timed_out && status.map(|s| s.success()).unwrap_or(false),
        code: status.and_then(|s| s.code()),
        output,
        timed_out,
    })
}

/// The last `lines` lines of `s`.
pub fn tail(s: &str, lines: usize) -> String {
    let v: Vec<&str> = s.lines().collect();
    v[v.len().saturating_sub(lines)..].join("\n")
}

/// A lock directory so two test binaries never build the venv at once.
pub struct DirLock(PathBuf);

impl DirLock {
    /// Takes the lock (waiting, bounded; a stale one is removed).
    pub fn acquire(path: PathBuf) -> Result<Self, String> {
        let start = Instant::now();
        loop {
            match std::fs::create_dir(&path) {
                Ok(()) => return Ok(DirLock(path)),
                Err(_) if start.elapsed() < INSTALL_TIMEOUT => {
                    // A lock older than the install timeout is stale (a killed run).
                    let stale = std::fs::metadata(&path)
                        .and_then(|m| m.modified())
                        .ok()
                        .and_then(|m| m.elapsed().ok())
                        .map(|age| age > INSTALL_TIMEOUT)
                        .unwrap_or(false);
                    if stale {
                        let _ = std::fs::remove_dir(&path);
                    }
                    std::thread::sleep(Duration::from_millis(250));
                }
                Err(e) => return Err(format!("cannot take lock {}: {e}", path.display())),
            }
        }
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir(&self.0);
    }
}

/// Create (or reuse) the venv; returns its python.
pub fn bootstrap_venv(requirements: &Path) -> Result<PathBuf, String> {
    let reqs =
        std::fs::read(requirements).map_err(|e| format!("cannot read {}: {e}", requirements.display()))?;
    let hash = format!("{:x}", Sha256::digest(&reqs));
    let target = target_dir();
    std::fs::create_dir_all(&target).map_err(|e| format!("cannot create {}: {e}", target.display()))?;
    let venv = target.join("harness-venv");
    let stamp = venv.join(".requirements.sha256");
    let python = venv.join("bin").join("python");
    let _lock = DirLock::acquire(target.join("harness-venv.lock"))?;
    if python.exists() && std::fs::read_to_string(&stamp).ok().as_deref() == Some(hash.as_str()) {
        return Ok(python);
    }
    say(&format!(
        "harness: creating {} from {} (first run, or the requirements changed)",
        venv.display(),
        requirements.display()
    ));
    if venv.exists() {
        std::fs::remove_dir_all(&venv).map_err(|e| format!("cannot remove stale {}: {e}", venv.display()))?;
    }
    let system_python = std::env::var("SWARMCORE_PYTHON").unwrap_or_else(|_| "python3".into());
    let mut mk = Command::new(&system_python);
    mk.arg("-m").arg("venv").arg(&venv);
    let r = run_bounded(mk, INSTALL_TIMEOUT)
        .map_err(|e| format!("Python is needed for the pymavlink harness: {e}"))?;
    if !r.ok {
        return Err(format!(
            "`{system_python} -m venv {}` failed (exit {:?}, timed out: {}). On Debian/Ubuntu \
             install python3-venv. Output:\n{}",
            venv.display(),
            r.code,
            r.timed_out,
            tail(&r.output, 40)
        ));
    }
    let mut pip = Command::new(&python);
    pip.args(["-m", "pip", "install", "--disable-pip-version-check", "--no-input", "-q", "-r"])
        .arg(requirements);
    let r = run_bounded(pip, INSTALL_TIMEOUT)?;
    if !r.ok {
        return Err(format!(
            "pip install -r {} failed (exit {:?}, timed out: {}). Output:\n{}",
            requirements.display(),
            r.code,
            r.timed_out,
            tail(&r.output, 60)
        ));
    }
    std::fs::write(&stamp, &hash).map_err(|e| format!("cannot write {}: {e}", stamp.display()))?;
    Ok(python)
}
