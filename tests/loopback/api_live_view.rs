//! The live view's feed, without a browser: the page is served from the
//! binary, `GET /v1/map` rasterizes the mission's obstacles where they are,
//! and `GET /v1/events?status_hz=5` streams status snapshots in the event
//! stream (no polling), refusing a rate it will not serve.

use crate::common;

use common::commander::Running;
use serde_json::Value;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::Path;
use std::time::{Duration, Instant};
use swarmcore::commander::config::MissionConfig;

/// Vehicles that never answer (nothing behind their udpin ports), one
/// 10 m x 10 m box obstacle at north 40-50, east 20-30, and a geofence.
fn mission() -> MissionConfig {
    let text = r#"
[mission]
name = "live-view-test"
connect_timeout_s = 600.0
[api]
bind = "127.0.0.1:0"
[safety]
geofence = [[-20.0, -20.0], [-20.0, 120.0], [120.0, 120.0], [120.0, -20.0]]
[[world.obstacles]]
kind = "box"
min = [40.0, 20.0]
max = [50.0, 30.0]
[[groups]]
id = 0
target = [95.0, 97.0]
[[vehicles]]
sysid = 1
endpoint = "udpin:127.0.0.1:0"
"#;
    MissionConfig::parse(text, Path::new("live-view-test.toml")).expect("config")
}

/// One raw HTTP/1.1 GET; reads until `enough` says so, the peer closes, or
/// 64 KiB or 5 s have passed. Returns the status code and what was read.
fn get(addr: SocketAddr, path: &str, enough: impl Fn(&str) -> bool) -> (u16, String) {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_millis(500))).expect("timeout");
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").expect("request");
    let (mut text, mut buf, t0) = (String::new(), [0u8; 4096], Instant::now());
    while t0.elapsed() < Duration::from_secs(5) && text.len() < 64 * 1024 && !enough(&text) {
        match s.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => text.push_str(&String::from_utf8_lossy(&buf[..n])),
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(e) => panic!("read {path}: {e}"),
        }
    }
    let code = text.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (code, text)
}

fn body(http: &str) -> &str {
    http.split_once("\r\n\r\n").map_or("", |(_, b)| b)
}

/// `Transfer-Encoding: chunked` bodies (axum's JSON is not): the JSON
/// starts at the first `{`.
fn json_body(http: &str) -> Value {
    let b = body(http);
    let start = b.find('{').unwrap_or(0);
    let end = b.rfind('}').map_or(b.len(), |e| e + 1);
    serde_json::from_str(&b[start..end]).unwrap_or_else(|e| panic!("{e}: {b}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_the_map_and_the_status_feed() {
    let commander = Running::start(mission()).await;
    let addr = commander.api();

    let (page, map, feed, too_fast, hold, late) = tokio::task::spawn_blocking(move || {
        let page = get(addr, "/", |t| t.contains("</html>"));
        let map = get(addr, "/v1/map", |_| false);
        // Two status frames within 5 s at 5 Hz (bounded by `get`).
        let feed = get(addr, "/v1/events?status_hz=5", |t| t.matches("event: status").count() >= 2);
        let too_fast = get(addr, "/v1/events?status_hz=500", |_| false);
        // An operator command makes an event; a client joining later sees it.
        let c = swarmcore::api::cli::Client::new(&format!("http://{addr}"), None);
        let hold = c.post("/v1/hold", &serde_json::json!({})).expect("hold");
        let late = get(addr, "/v1/events?history=true", |t| t.contains("event: command"));
        (page, map, feed, too_fast, hold, late)
    })
    .await
    .expect("client");
    commander.stop().await;

    assert_eq!(page.0, 200, "{}", page.1);
    assert!(
        page.1.contains("text/html"),
        "content type: {}",
        page.1.lines().take(8).collect::<Vec<_>>().join(" | ")
    );
    assert!(body(&page.1).contains("swarmcore live view"));
    assert!(!body(&page.1).contains("https://"), "the page must load nothing from the network");
    // The page highlights the events the terminal shows, by the server's table.
    for (kind, imp) in [("breach", "alarm"), ("arrived", "notable"), ("phase", "progress")] {
        assert!(body(&page.1).contains(&format!("\"{kind}\": \"{imp}\"")), "{kind} is {imp} on the page");
    }
    assert!(!body(&page.1).contains("/*IMPORTANCE*/"), "the table is filled in");

    assert_eq!(map.0, 200, "{}", map.1);
    let m = json_body(&map.1);
    let rows = m["rows"].as_u64().expect("rows") as usize;
    let cols = m["cols"].as_u64().expect("cols") as usize;
    let cell = m["cell_m"].as_f64().expect("cell_m");
    let o = [m["raster_origin"][0].as_f64().unwrap(), m["raster_origin"][1].as_f64().unwrap()];
    let runs: Vec<usize> =
        m["blocked_runs"].as_array().expect("runs").iter().map(|r| r.as_u64().unwrap() as usize).collect();
    assert_eq!(runs.iter().sum::<usize>(), rows * cols, "runs cover the raster");
    let mut cells = Vec::with_capacity(rows * cols);
    for (k, &n) in runs.iter().enumerate() {
        cells.extend(std::iter::repeat_n(k % 2 == 1, n));
    }
    let at = |n: f64, e: f64| {
        let (i, j) = (((n - o[0]) / cell) as usize, ((e - o[1]) / cell) as usize);
        cells[i * cols + j]
    };
    assert!(at(45.0, 25.0), "the box's centre is blocked");
    assert!(!at(30.0, 25.0) && !at(45.0, 40.0) && !at(0.0, 0.0), "outside the box is free");
    let blocked = cells.iter().filter(|&&c| c).count() as f64 * cell * cell;
    assert!((blocked - 100.0).abs() < 25.0, "blocked area {blocked} m^2 for a 100 m^2 box");
    assert_eq!(m["geofence"].as_array().map(Vec::len), Some(4));

    assert_eq!(feed.0, 200, "{}", feed.1);
    let frames = feed.1.matches("event: status").count();
    assert!(frames >= 2, "status frames in the feed: {frames}\n{}", feed.1);
    assert!(feed.1.contains("\"vehicles\":[{\"sysid\":1"), "a status frame names the vehicles");

    assert_eq!(too_fast.0, 400, "{}", too_fast.1);
    assert!(body(&too_fast.1).contains("status_hz must be 1 to 20"), "{}", too_fast.1);

    assert!(
        late.1.contains("event: command") || late.1.contains("event: command_refused"),
        "a late client gets the recent events first (hold answered {hold:?}):\n{}",
        late.1
    );
}
