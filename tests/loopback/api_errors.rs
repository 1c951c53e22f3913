//! The API's refusals: every bad request gets the right status and a JSON
//! `{"error": ...}` naming what is wrong; a missing or wrong token is
//! refused; a non-loopback bind without a token does not start.

use crate::common;

use common::commander::Running;
use serde_json::{json, Value};
use std::path::Path;
use swarmcore::api::cli::Client;
use swarmcore::commander::config::MissionConfig;
use swarmcore::commander::service::{self, RunOptions};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// A mission whose vehicles never answer (nothing listens behind their
/// udpin ports): the commander waits in `connecting`, the API serves.
fn mission(token: Option<&str>) -> MissionConfig {
    let token = token.map(|t| format!("token = \"{t}\"\n")).unwrap_or_default();
    let text = format!(
        r#"
[mission]
name = "api-test"
connect_timeout_s = 600.0
[api]
bind = "127.0.0.1:0"
{token}
[safety]
geofence = [[-20.0, -20.0], [-20.0, 120.0], [120.0, 120.0], [120.0, -20.0]]
geofence_margin_m = 3.0
[[groups]]
id = 0
target = [95.0, 97.0]
[[vehicles]]
sysid = 1
endpoint = "udpin:127.0.0.1:0"
[[vehicles]]
sysid = 2
endpoint = "udpin:127.0.0.1:0"
"#
    );
    MissionConfig::parse(&text, Path::new("api-test.toml")).expect("config")
}

async fn calls(
    token: Option<&str>,
    with: Option<&str>,
    reqs: Vec<(&'static str, &'static str, Value)>,
) -> Vec<(u16, Value)> {
    let commander = Running::start(mission(token)).await;
    let base = format!("http://{}", commander.api());
    let with = with.map(str::to_string);
    let out = tokio::task::spawn_blocking(move || {
        let c = Client::new(&base, with);
        reqs.into_iter()
            .map(|(m, p, b)| if m == "GET" { c.get(p).expect("http") } else { c.post(p, &b).expect("http") })
            .collect::<Vec<_>>()
    })
    .await
    .expect("client");
    commander.stop().await;
    out
}

fn error_of(v: &Value) -> &str {
    v.get("error").and_then(Value::as_str).unwrap_or_else(|| panic!("no {{\"error\"}} in {v}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_get_the_right_status_and_a_message_naming_the_fault() {
    let r = calls(
        None,
        None,
        vec![
            ("GET", "/v1/status", json!(null)),
            ("POST", "/v1/dispatch", json!({"uavs": [9], "target": [10.0, 10.0]})),
            ("POST", "/v1/dispatch", json!({"uavs": [1], "target": [500.0, 10.0]})),
            ("POST", "/v1/dispatch", json!({"uavs": [1]})),
            ("POST", "/v1/dispatch", json!({"uavs": [], "target": [1.0, 1.0]})),
            ("POST", "/v1/groups/7/target", json!({"target": [10.0, 10.0]})),
            ("POST", "/v1/groups/abc/target", json!({"target": [10.0, 10.0]})),
            ("POST", "/v1/hold", json!({"uavs": [42]})),
            ("POST", "/v1/dispatch", json!({"uavs": [1], "target": [10.0, 10.0]})),
            ("POST", "/v1/nothing", json!({})),
            ("POST", "/v1/land", json!({"uav": [1]})),
        ],
    )
    .await;
    assert_eq!(r[0].0, 200);
    assert_eq!(r[0].1["mission"]["phase"], "connecting");
    assert_eq!(r[0].1["vehicles"].as_array().map(Vec::len), Some(2));
    assert_eq!(r[1].0, 404);
    assert!(error_of(&r[1].1).contains("unknown UAV 9"), "{}", r[1].1);
    assert_eq!(r[2].0, 400);
    assert!(error_of(&r[2].1).contains("outside the geofence"), "{}", r[2].1);
    assert_eq!(r[3].0, 400);
    assert!(error_of(&r[3].1).contains("target"), "{}", r[3].1);
    assert_eq!(r[4].0, 400);
    assert!(error_of(&r[4].1).contains("at least one UAV"), "{}", r[4].1);
    assert_eq!(r[5].0, 404);
    assert!(error_of(&r[5].1).contains("unknown group 7"), "{}", r[5].1);
    assert_eq!(r[6].0, 400);
    assert!(error_of(&r[6].1).contains("abc"), "{}", r[6].1);
    assert_eq!(r[7].0, 404);
    assert!(error_of(&r[7].1).contains("unknown UAV 42"), "{}", r[7].1);
    assert_eq!(r[8].0, 409, "dispatch before the mission flies");
    assert!(error_of(&r[8].1).contains("connecting"), "{}", r[8].1);
    assert_eq!(r[9].0, 404);
    error_of(&r[9].1);
    assert_eq!(r[10].0, 400);
    assert!(error_of(&r[10].1).contains("uav"), "{}", r[10].1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn missing_or_wrong_token_is_refused_and_the_right_one_accepted() {
    let no = calls(
        Some("s3cret"),
        None,
        vec![("POST", "/v1/hold", json!({})), ("GET", "/v1/status", json!(null))],
    )
    .await;
    assert_eq!(no[0].0, 401);
    assert!(error_of(&no[0].1).contains("Bearer"), "{}", no[0].1);
    assert_eq!(no[1].0, 200, "status is readable without a token");
    let wrong = calls(Some("s3cret"), Some("guess"), vec![("POST", "/v1/start", json!({}))]).await;
    assert_eq!(wrong[0].0, 403);
    assert!(error_of(&wrong[0].1).contains("token"));
    let right = calls(Some("s3cret"), Some("s3cret"), vec![("POST", "/v1/start", json!({}))]).await;
    assert_eq!(right[0].0, 200, "{}", right[0].1);
}

#[tokio::test]
async fn non_loopback_api_without_token_does_not_start() {
    let mut cfg = mission(None);
    cfg.api.bind = ([0, 0, 0, 0], 0).into();
    let dir = tempfile::tempdir().unwrap();
    let mut ro = RunOptions::new(dir.path().to_path_buf());
    ro.status_line = false;
    let tracker = TaskTracker::new();
    let e = match service::start(cfg, ro, CancellationToken::new(), &tracker).await {
        Ok(_) => panic!("started without a token on 0.0.0.0"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("non-loopback") && e.contains("token"), "{e}");
    // And the mission file says so before anything opens.
    let text = "[api]\nbind = \"0.0.0.0:8710\"\n[[groups]]\nid = 0\ntarget = [1.0, 1.0]\n[[vehicles]]\nsysid = 1\nendpoint = \"udpin:127.0.0.1:0\"\n";
    let e = MissionConfig::parse(text, Path::new("m.toml")).unwrap_err().to_string();
    assert!(e.contains("m.toml") && e.contains("api.token"), "{e}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_stream_over_sse_carries_the_command() {
    let commander = Running::start(mission(None)).await;
    let addr = commander.api();
    let reader = tokio::task::spawn_blocking(move || {
        use std::io::{BufRead, BufReader, Write};
        let mut s = std::net::TcpStream::connect(addr).expect("connect");
        s.set_read_timeout(Some(std::time::Duration::from_secs(10))).expect("timeout");
        write!(s, "GET /v1/events HTTP/1.1\r\nHost: {addr}\r\nAccept: text/event-stream\r\n\r\n")
            .expect("write");
        let mut lines = Vec::new();
        for line in BufReader::new(s).lines().take(200) {
            let Ok(line) = line else { break };
            let done = line.starts_with("data:") && line.contains("\"kind\":\"command\"");
            lines.push(line);
            if done {
                break;
            }
        }
        lines
    });
    // Give the stream a moment to subscribe, then act.
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    let base = format!("http://{addr}");
    let (code, _) = tokio::task::spawn_blocking(move || {
        Client::new(&base, None).post("/v1/start", &json!({})).expect("http")
    })
    .await
    .expect("client");
    assert_eq!(code, 200);
    let lines = reader.await.expect("reader");
    assert!(lines.iter().any(|l| l.contains("text/event-stream")), "{lines:?}");
    assert!(lines.iter().any(|l| l == "event: command"), "{lines:?}");
    assert!(lines.iter().any(|l| l.starts_with("data:") && l.contains("Start")), "{lines:?}");
    commander.stop().await;
}
