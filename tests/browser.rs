//! The live view in a real browser: `swarmcore demo` (built-in fleet, 2x)
//! serves the page, headless Chromium (driven over the W3C WebDriver
//! protocol by chromedriver) opens it, every vehicle appears in the table
//! and moves on the map, a click on Hold (confirmed in the dialog) holds
//! the vehicles as `GET /v1/status` shows, and a screenshot is saved into
//! the demo's run folder (`target/tmp/live_view_browser/run/live-view.png`).
//!
//! Chromium and chromedriver are found through `CHROMIUM` / `CHROMEDRIVER`
//! or on the PATH (Debian: `apt-get install chromium chromium-driver`;
//! `.ci/run` installs them when it runs as root). Without them the test
//! says it was skipped and why.

mod common;

use serde_json::{json, Value};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn which(env: &str, names: &[&str]) -> Option<PathBuf> {
    if let Some(p) = std::env::var_os(env).map(PathBuf::from) {
        return p.is_file().then_some(p);
    }
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path).flat_map(|d| names.iter().map(move |n| d.join(n))).find(|p| p.is_file())
}

/// A child process killed when dropped (a failing assertion leaves none).
struct Proc(Child);
impl Drop for Proc {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

fn free_port() -> u16 {
    // TCP and UDP port spaces differ, but a free UDP port is almost always
    // a free TCP one on loopback; chromedriver says so if not.
    UdpSocket::bind("127.0.0.1:0").and_then(|s| s.local_addr()).map(|a| a.port()).unwrap_or(9515)
}

/// The W3C WebDriver session of one headless Chromium.
struct Browser {
    agent: ureq::Agent,
    base: String,
    session: String,
}

impl Browser {
    fn call(&self, method: &str, path: &str, body: Option<Value>) -> Result<Value, String> {
        let url = format!("{}/session/{}{path}", self.base, self.session);
        call(&self.agent, method, &url, body)
    }
    fn script(&self, js: &str) -> Value {
        self.call("POST", "/execute/sync", Some(json!({"script": js, "args": []})))
            .unwrap_or_else(|e| panic!("script failed: {e}\n{js}"))
    }
}

fn call(agent: &ureq::Agent, method: &str, url: &str, body: Option<Value>) -> Result<Value, String> {
    let r = match (method, body) {
        ("GET", _) => agent.get(url).call(),
        ("DELETE", _) => agent.delete(url).call(),
        (_, Some(b)) => agent.post(url).send_json(b),
        (_, None) => agent.post(url).send_json(json!({})),
    };
    let mut r = r.map_err(|e| format!("{method} {url}: {e}"))?;
    let v: Value = r.body_mut().read_json().map_err(|e| format!("{method} {url}: {e}"))?;
    match v.get("value") {
        Some(val) if val.get("error").is_some() => Err(format!("{method} {url}: {val}")),
        Some(val) => Ok(val.clone()),
        None => Ok(v),
    }
}

/// Waits (bounded) until `f` returns Some.
fn wait_for<T>(what: &str, limit: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t0.elapsed() < limit, "timed out after {limit:?} waiting for {what}");
        std::thread::sleep(Duration::from_millis(250));
    }
}

fn b64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => Some(c - b'A'),
        b'a'..=b'z' => Some(c - b'a' + 26),
        b'0'..=b'9' => Some(c - b'0' + 52),
        b'+' => Some(62),
        b'/' => Some(63),
        _ => None,
    };
    let (mut out, mut acc, mut bits) = (Vec::with_capacity(s.len() * 3 / 4), 0u32, 0);
    for v in s.bytes().filter_map(val) {
        acc = (acc << 6) | u32::from(v);
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    out
}

/// Starts `swarmcore demo` at 2x into `run` (plus `extra` options) and
/// returns it, the live view's address it printed, and its stderr lines
/// (kept so the pipe is drained).
fn start_demo(
    run: &Path,
    extra: &[&str],
) -> (Proc, String, std::sync::mpsc::Receiver<common::process::Line>) {
    let mut demo = Command::new(env!("CARGO_BIN_EXE_swarmcore"))
        .args(["demo", "--speedup", "2", "--api", "127.0.0.1:0", "--no-status"])
        .args(extra)
        .arg("--out")
        .arg(run)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn swarmcore demo");
    let stderr = demo.stderr.take().expect("stderr");
    let demo = Proc(demo);
    let lines = common::process::lines_of(stderr);
    let deadline = Instant::now() + Duration::from_secs(30);
    let url = loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let line = lines.recv_timeout(left).expect("the demo prints the live view's address");
        if let Some(rest) = line.text.strip_prefix("live view: ") {
            break rest.split_whitespace().next().unwrap_or_default().to_string();
        }
    };
    assert!(url.starts_with("http://127.0.0.1:") && url.ends_with('/'), "{url}");
    (demo, url, lines)
}

/// chromedriver, and the Chromium it started: dropping it ends both, the
/// browser found by its own profile folder (a driver killed while its
/// browser is still closing would leave the browser running).
struct Driver {
    profile: PathBuf,
    _proc: Proc,
}
impl Drop for Driver {
    fn drop(&mut self) {
        let _ = Command::new("pkill")
            .arg("-f")
            .arg(format!("--user-data-dir={}", self.profile.display()))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
    }
}

/// Starts chromedriver and a headless Chromium session on `url`.
fn open_page(chromium: &Path, driver: &Path, profile: &Path, url: &str) -> (Driver, Browser) {
    let port = free_port();
    let driver = Proc(
        Command::new(driver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn chromedriver"),
    );
    let driver = Driver { profile: profile.to_path_buf(), _proc: driver };
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .timeout_global(Some(Duration::from_secs(30)))
        .http_status_as_error(false)
        .build()
        .into();
    let base = format!("http://127.0.0.1:{port}");
    wait_for("chromedriver", Duration::from_secs(15), || {
        call(&agent, "GET", &format!("{base}/status"), None).ok().filter(|v| v["ready"] == json!(true))
    });
    let caps = json!({"capabilities": {"alwaysMatch": {"goog:chromeOptions": {
        "binary": chromium,
        "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--window-size=1400,900", format!("--user-data-dir={}", profile.display())]
    }}}});
    let session = call(&agent, "POST", &format!("{base}/session"), Some(caps)).expect("a Chromium session");
    let session = session["sessionId"].as_str().expect("sessionId").to_string();
    let b = Browser { agent, base, session };
    b.call("POST", "/url", Some(json!({"url": url}))).expect("open the page");
    (driver, b)
}

/// Chromium and chromedriver, or None after saying the test is skipped.
fn browser_tools(test: &str) -> Option<(PathBuf, PathBuf)> {
    match (
        which("CHROMIUM", &["chromium", "chromium-browser", "google-chrome"]),
        which("CHROMEDRIVER", &["chromedriver"]),
    ) {
        (Some(c), Some(d)) => Some((c, d)),
        _ => {
            eprintln!(
                "SKIPPED {test}: no Chromium and chromedriver (set CHROMIUM and CHROMEDRIVER, or install \
                 Debian's chromium and chromium-driver)"
            );
            None
        }
    }
}

#[test]
fn the_live_view_shows_the_fleet_and_holds_it_on_a_click() {
    let Some((chromium, driver)) = browser_tools("live_view_browser") else {
        return;
    };
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("live_view_browser");
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).expect("out dir");
    let run = out.join("run");

    // The demo, as a user starts it (built-in fleet, real UDP), at 2x.
    let (demo, url, _lines) = start_demo(&run, &[]);
    let (_driver, b) = open_page(&chromium, &driver, &out.join("chromium-profile"), &url);
    let agent = b.agent.clone();

    // Every vehicle appears in the table and on the map.
    let n = wait_for("3 vehicles in the table", Duration::from_secs(30), || {
        let n = b.script("return document.querySelectorAll('#rows tr').length").as_u64()?;
        (n >= 3).then_some(n)
    });
    assert_eq!(n, 3, "the demo flies 3 vehicles");
    let positions = |b: &Browser| -> Option<Vec<(f64, f64)>> {
        let v = b.script(
            "return S.status && S.status.mission.phase === 'flying' ? \
             S.status.vehicles.filter(v => v.pos).map(v => [v.pos[0], v.pos[1]]) : null",
        );
        let v = v.as_array()?;
        let p: Vec<(f64, f64)> = v.iter().filter_map(|p| Some((p[0].as_f64()?, p[1].as_f64()?))).collect();
        (p.len() == 3).then_some(p)
    };
    let p0 = wait_for("the mission flying", Duration::from_secs(60), || positions(&b));
    let moved = wait_for("the vehicles moving on the page", Duration::from_secs(20), || {
        let p1 = positions(&b)?;
        let d = p0.iter().zip(&p1).map(|(a, c)| (a.0 - c.0).hypot(a.1 - c.1)).fold(f64::INFINITY, f64::min);
        (d > 1.0).then_some(d)
    });
    let painted = b.script(
        "const c = document.getElementById('map'), d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; \
         let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n;",
    );
    assert!(painted.as_u64().unwrap_or(0) > 1000, "the map canvas is drawn: {painted} pixels");

    // Hold, confirmed in the page's dialog; the answer is shown.
    let hold = b
        .call(
            "POST",
            "/element",
            Some(json!({"using": "css selector", "value": "button[data-cmd=\"hold\"]"})),
        )
        .expect("the Hold button");
    let hold = hold.as_object().and_then(|o| o.values().next()).and_then(Value::as_str).expect("element id");
    b.call("POST", &format!("/element/{hold}/click"), None).expect("click Hold");
    let dialog = wait_for("the confirmation dialog", Duration::from_secs(10), || {
        b.call("GET", "/alert/text", None).ok()
    });
    assert!(dialog.as_str().unwrap_or_default().contains("HOLD all vehicles"), "dialog: {dialog}");
    b.call("POST", "/alert/accept", None).expect("confirm");
    let answer = wait_for("the API's answer on the page", Duration::from_secs(10), || {
        let a = b.script("return document.getElementById('answer').textContent");
        a.as_str().filter(|a| !a.is_empty()).map(str::to_string)
    });
    assert!(answer.contains(": ok"), "the page shows the API's answer: {answer}");

    // The vehicles hold, as the API says, and slow to a stop.
    let api = url.trim_end_matches('/').to_string();
    let held = wait_for("every vehicle holding and stopped", Duration::from_secs(20), || {
        let st = call(&agent, "GET", &format!("{api}/v1/status"), None).ok()?;
        let vs = st["vehicles"].as_array()?.clone();
        let all = vs.iter().all(|v| {
            let speed = v["vel"]
                .as_array()
                .map_or(f64::INFINITY, |a| a[0].as_f64().unwrap_or(9.0).hypot(a[1].as_f64().unwrap_or(9.0)));
            v["state"] == json!("holding") && speed < 0.5
        });
        all.then_some(vs.len())
    });
    assert_eq!(held, 3);

    std::thread::sleep(Duration::from_millis(600));
    let shot = b.call("GET", "/screenshot", None).expect("screenshot");
    let png = b64_decode(shot.as_str().expect("base64"));
    assert!(png.starts_with(b"\x89PNG"), "a PNG screenshot");
    let shot_path = run.join("live-view.png");
    std::fs::write(&shot_path, &png).expect("write the screenshot");
    let _ = b.call("DELETE", "", None);

    // Stop the demo as an operator does (SIGINT: every vehicle to its hold mode).
    let pid = demo.0.id().to_string();
    let _ = Command::new("kill").args(["-INT", &pid]).status();
    let mut demo = demo;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(20) && matches!(demo.0.try_wait(), Ok(None)) {
        std::thread::sleep(Duration::from_millis(200));
    }
    eprintln!(
        "live view: 3 vehicles shown, moved {moved:.1} m on the page, held on a click; screenshot {}",
        shot_path.display()
    );
}

/// A hundred vehicles on the page: every one in the table and on the map,
/// and what drawing them costs (reported, not asserted: the machine is
/// shared). The page keeps drawing at the status rate.
#[test]
fn a_hundred_vehicles_draw_on_the_page() {
    let Some((chromium, driver)) = browser_tools("live_view_browser (100 vehicles)") else {
        return;
    };
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("live_view_browser_100");
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).expect("out dir");
    let run = out.join("run");
    let (_demo, url, _lines) = start_demo(&run, &["--vehicles", "100", "--no-fault"]);
    let (_driver, b) = open_page(&chromium, &driver, &out.join("chromium-profile"), &url);
    let n = wait_for("100 vehicles in the table", Duration::from_secs(60), || {
        let n = b.script("return document.querySelectorAll('#rows tr').length").as_u64()?;
        (n >= 100).then_some(n)
    });
    assert_eq!(n, 100, "the demo flies 100 vehicles");
    wait_for("the mission flying", Duration::from_secs(120), || {
        b.script("return S.status && S.status.mission.phase === 'flying'").as_bool().filter(|f| *f)
    });
    let perf = |b: &Browser| b.script("return JSON.parse(JSON.stringify(window.swarmcorePerf))");
    let p0 = perf(&b);
    std::thread::sleep(Duration::from_secs(10));
    let p1 = perf(&b);
    let count = |p: &Value, k: &str| p[k]["n"].as_f64().unwrap_or(0.0);
    let ms = |p: &Value, k: &str| p[k]["ms"].as_f64().unwrap_or(0.0);
    let (draws, statuses) =
        (count(&p1, "draw") - count(&p0, "draw"), count(&p1, "status") - count(&p0, "status"));
    assert!(statuses >= 20.0, "status frames keep arriving at 5 Hz: {statuses} in 10 s");
    assert!(draws >= 20.0, "the map keeps being redrawn: {draws} draws in 10 s");
    let shot = b.call("GET", "/screenshot", None).expect("screenshot");
    let png = b64_decode(shot.as_str().expect("base64"));
    std::fs::write(run.join("live-view-100.png"), &png).expect("write the screenshot");
    let _ = b.call("DELETE", "", None);
    eprintln!(
        "live view, 100 vehicles: {draws:.0} draws and {statuses:.0} status frames in 10 s; draw {:.2} ms mean \
         ({:.1} ms worst), status update {:.2} ms mean ({:.1} ms worst); screenshot {}",
        (ms(&p1, "draw") - ms(&p0, "draw")) / draws.max(1.0),
        p1["draw"]["max_ms"].as_f64().unwrap_or(0.0),
        (ms(&p1, "status") - ms(&p0, "status")) / statuses.max(1.0),
        p1["status"]["max_ms"].as_f64().unwrap_or(0.0),
        run.join("live-view-100.png").display()
    );
}
