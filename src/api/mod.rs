//! The HTTP + JSON API that field scripts steer a mission with (axum), and
//! its client (`swarmcore ctl`, in [`cli`]).
//!
//! The server owns no mission state: `GET /v1/status` reads the snapshot the
//! control loop publishes each tick on a `watch` channel, `GET /v1/events`
//! streams the loop's events, and every `POST` becomes a
//! [`Command`] sent to the control loop, which applies it at its next tick
//! and answers on a oneshot channel. So a command is applied between two
//! ticks, never in the middle of one, and the loop stays the only writer.
//!
//! Every error is a 4xx/5xx with `{"error": "..."}` naming what is wrong.

pub mod cli;
pub mod status;

use axum::body::Bytes;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use status::{Command, CommandError, CommandRequest, MapView, MissionEvent, Selection, Status};
use std::net::SocketAddr;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;

/// Default API address: loopback only.
pub const DEFAULT_BIND: &str = "127.0.0.1:8710";

/// Errors of starting the API server.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// Binding to a non-loopback address without a token is refused: anyone
    /// on the network could steer the vehicles.
    #[error("refusing to serve the API on non-loopback {0} without a token (set [api] token)")]
    NeedsToken(SocketAddr),
    /// The address could not be bound.
    #[error("cannot bind the API to {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
}

/// What the handlers share.
#[derive(Clone)]
pub struct ApiState {
    /// The mission's fixed picture for the live view.
    pub map: std::sync::Arc<MapView>,
    /// Commands to the control loop.
    pub commands: mpsc::Sender<CommandRequest>,
    /// The latest status snapshot.
    pub status: watch::Receiver<Status>,
    /// Mission events, for SSE.
    pub events: broadcast::Sender<MissionEvent>,
    /// Bearer token mutating calls need, if any.
    pub token: Option<String>,
    /// The recent events, for a client that joins late (the live view);
    /// filled once [`serve`] runs.
    pub history: EventHistory,
}

/// The last [`EventHistory::CAPACITY`] mission events, and a stream that
/// continues them without a gap or a repeat: one task is the only reader of
/// the mission's events, and it records and forwards each under one lock.
#[derive(Clone, Default)]
pub struct EventHistory {
    inner: std::sync::Arc<std::sync::Mutex<HistoryInner>>,
}

#[derive(Default)]
struct HistoryInner {
    recent: std::collections::VecDeque<MissionEvent>,
    forward: Option<broadcast::Sender<MissionEvent>>,
}

impl EventHistory {
    /// Events kept.
    pub const CAPACITY: usize = 500;

    /// Starts recording `events` until `cancel`.
    fn spawn(
        events: &broadcast::Sender<MissionEvent>,
        cancel: CancellationToken,
        tracker: &tokio_util::task::TaskTracker,
    ) -> Self {
        let history = Self::default();
        let (forward, _) = broadcast::channel(1024);
        if let Ok(mut h) = history.inner.lock() {
            h.forward = Some(forward);
        }
        let mut rx = events.subscribe();
        let inner = history.inner.clone();
        tracker.spawn(async move {
            loop {
                let ev = tokio::select! {
                    _ = cancel.cancelled() => break,
                    ev = rx.recv() => ev,
                };
                match ev {
                    Ok(ev) => {
                        let Ok(mut h) = inner.lock() else { break };
                        if h.recent.len() == Self::CAPACITY {
                            h.recent.pop_front();
                        }
                        h.recent.push_back(ev.clone());
                        if let Some(f) = &h.forward {
                            let _ = f.send(ev);
                        }
                    }
                    Err(broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(broadcast::error::RecvError::Closed) => break,
                }
            }
        });
        history
    }

    /// The recent events and a receiver of the ones after them (None
    /// before [`serve`] started the recorder).
    fn subscribe(&self) -> Option<(Vec<MissionEvent>, broadcast::Receiver<MissionEvent>)> {
        let h = self.inner.lock().ok()?;
        let rx = h.forward.as_ref()?.subscribe();
        Some((h.recent.iter().cloned().collect(), rx))
    }
}

/// A JSON error response.
fn error(status: u16, message: impl Into<String>) -> Response {
    let code = StatusCode::from_u16(status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    (code, Json(serde_json::json!({ "error": message.into() }))).into_response()
}

/// The HTTP status a refusal is answered with.
pub fn http_status(e: &CommandError) -> u16 {
    match e {
        CommandError::Invalid(_) => 400,
        CommandError::Unknown(_) => 404,
        CommandError::Conflict(_) => 409,
        CommandError::Forwarding(_) => 502,
        CommandError::Unavailable(_) => 503,
        CommandError::NoAnswer(_) => 504,
    }
}

impl IntoResponse for CommandError {
    fn into_response(self) -> Response {
        error(http_status(&self), self.message())
    }
}

/// Binds the API and serves it until `cancel` fires. Returns the bound
/// address (useful with port 0) once listening.
pub async fn serve(
    addr: SocketAddr,
    state: ApiState,
    cancel: CancellationToken,
    tracker: &tokio_util::task::TaskTracker,
) -> Result<SocketAddr, ApiError> {
    if !addr.ip().is_loopback() && state.token.as_deref().is_none_or(str::is_empty) {
        return Err(ApiError::NeedsToken(addr));
    }
    let listener =
        tokio::net::TcpListener::bind(addr).await.map_err(|source| ApiError::Bind { addr, source })?;
    let local = listener.local_addr().map_err(|source| ApiError::Bind { addr, source })?;
    let mut state = state;
    state.history = EventHistory::spawn(&state.events, cancel.clone(), tracker);
    let app = router(state);
    tracker.spawn(async move {
        let r =
            axum::serve(listener, app).with_graceful_shutdown(async move { cancel.cancelled().await }).await;
        if let Err(e) = r {
            tracing::warn!(error = %e, "API server stopped");
        }
    });
    tracing::info!(%local, "API listening");
    Ok(local)
}

/// The API's routes.
pub fn router(state: ApiState) -> Router {
    Router::new()
        .route("/", get(live_view))
        .route(
            "/v1/map",
            get(|s: State<ApiState>| async move { Json(s.map.as_ref().clone()).into_response() }),
        )
        .route("/v1/status", get(status))
        .route("/v1/events", get(events))
        .route(
            "/v1/start",
            post(|s: State<ApiState>, h: HeaderMap| async move { send(&s, &h, Command::Start).await }),
        )
        .route("/v1/dispatch", post(dispatch))
        .route("/v1/groups/{id}/target", post(set_target))
        .route("/v1/join", post(join))
        .route(
            "/v1/release",
            post(|s: State<ApiState>, h: HeaderMap, b: Bytes| selection(s, h, b, Command::Release)),
        )
        .route(
            "/v1/hold",
            post(|s: State<ApiState>, h: HeaderMap, b: Bytes| selection(s, h, b, Command::Hold)),
        )
        .route(
            "/v1/resume",
            post(|s: State<ApiState>, h: HeaderMap, b: Bytes| selection(s, h, b, Command::Resume)),
        )
        .route(
            "/v1/land",
            post(|s: State<ApiState>, h: HeaderMap, b: Bytes| selection(s, h, b, Command::Land)),
        )
        .route("/v1/rtl", post(|s: State<ApiState>, h: HeaderMap, b: Bytes| selection(s, h, b, Command::Rtl)))
        .route("/v1/kill", post(kill))
        .fallback(|| async {
            error(404, "no such endpoint (see GET /v1/status, POST /v1/start, /v1/dispatch, ...)")
        })
        .with_state(state)
}

async fn status(State(s): State<ApiState>) -> Response {
    let snap = s.status.borrow().clone();
    Json(snap).into_response()
}

/// The live view: one page, built into the binary (operators fly where
/// there is no network: no CDN, no tiles).
async fn live_view() -> Response {
    (
        [
            (axum::http::header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (axum::http::header::CACHE_CONTROL, "no-cache"),
        ],
        live_view_html(),
    )
        .into_response()
}

/// The live view's page, with each event kind's importance written into
/// it, so the page highlights the same events the terminal shows.
fn live_view_html() -> &'static str {
    static PAGE: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    PAGE.get_or_init(|| {
        let table = status::MissionEventKind::ALL
            .iter()
            .map(|k| format!("\"{}\": \"{}\"", k.as_str(), k.importance().as_str()))
            .collect::<Vec<_>>()
            .join(", ");
        include_str!("live_view.html").replacen("/*IMPORTANCE*/{}", &format!("{{{table}}}"), 1)
    })
}

/// `GET /v1/events` query.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EventsQuery {
    /// Also stream the status snapshot this many times a second (1-20), as
    /// `event: status` frames: the live view's only feed, no polling.
    status_hz: Option<f64>,
    /// Start with the recent events (up to [`EventHistory::CAPACITY`]).
    #[serde(default)]
    history: bool,
}

async fn events(
    State(s): State<ApiState>,
    query: Result<axum::extract::Query<EventsQuery>, axum::extract::rejection::QueryRejection>,
) -> Response {
    use futures::StreamExt;
    let (status_hz, history) = match query {
        Ok(q) => (q.0.status_hz, q.0.history),
        Err(e) => return error(400, format!("bad query: {e} (known: status_hz, history)")),
    };
    let period = match status_hz {
        None => None,
        Some(hz) if hz.is_finite() && (1.0..=20.0).contains(&hz) => Some(Duration::from_secs_f64(1.0 / hz)),
        Some(hz) => return error(400, format!("status_hz must be 1 to 20, not {hz}")),
    };
    let frame = |ev: &MissionEvent| {
        let data = serde_json::to_string(ev).ok()?;
        Some(Ok::<_, std::convert::Infallible>(Event::default().event(ev.kind.as_str()).data(data)))
    };
    let (recent, rx) = match history.then(|| s.history.subscribe()).flatten() {
        Some((recent, rx)) => (recent, rx),
        None => (Vec::new(), s.events.subscribe()),
    };
    let recent: Vec<_> = recent.iter().filter_map(frame).collect();
    let live = tokio_stream::wrappers::BroadcastStream::new(rx).filter_map(move |item| {
        // A lagging client loses the oldest events, never the stream.
        let f = item.ok().and_then(|ev| frame(&ev));
        async move { f }
    });
    let events = futures::stream::iter(recent).chain(live).boxed();
    let stream = match period {
        None => events,
        Some(period) => {
            let status = s.status.clone();
            let mut every = tokio::time::interval(period);
            every.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            let snapshots = tokio_stream::wrappers::IntervalStream::new(every)
                .filter_map(move |_| {
                    let data = serde_json::to_string(&*status.borrow()).ok();
                    async move { data.map(|d| Ok(Event::default().event("status").data(d))) }
                })
                .boxed();
            futures::stream::select(events, snapshots).boxed()
        }
    };
    Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(5))).into_response()
}

fn authorize(s: &ApiState, headers: &HeaderMap) -> Result<(), Response> {
    let Some(token) = s.token.as_deref().filter(|t| !t.is_empty()) else { return Ok(()) };
    let got = headers.get(axum::http::header::AUTHORIZATION).and_then(|v| v.to_str().ok());
    match got.and_then(|v| v.strip_prefix("Bearer ")) {
        Some(t) if t.trim() == token => Ok(()),
        Some(_) => Err(error(403, "wrong bearer token")),
        None => Err(error(401, "missing `Authorization: Bearer TOKEN` header (this API needs a token)")),
    }
}

/// Parses a JSON body; an empty body is `{}`.
fn body<T: for<'de> Deserialize<'de>>(b: &Bytes) -> Result<T, Response> {
    let text: &[u8] = if b.iter().all(|c| c.is_ascii_whitespace()) { b"{}" } else { b };
    serde_json::from_slice(text).map_err(|e| error(400, format!("bad request body: {e}")))
}

async fn send(s: &ApiState, headers: &HeaderMap, command: Command) -> Response {
    if let Err(r) = authorize(s, headers) {
        return r;
    }
    let (reply, rx) = oneshot::channel();
    if s.commands.send(CommandRequest { command, reply }).await.is_err() {
        return error(503, "the control loop is not running");
    }
    match tokio::time::timeout(Duration::from_secs(10), rx).await {
        Ok(Ok(Ok(v))) => Json(v).into_response(),
        Ok(Ok(Err(e))) => e.into_response(),
        Ok(Err(_)) => error(503, "the control loop stopped before answering"),
        Err(_) => error(504, "the control loop did not answer within 10 s"),
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DispatchBody {
    uavs: Vec<u32>,
    target: [f64; 2],
    #[serde(default)]
    site: Option<String>,
}

async fn dispatch(State(s): State<ApiState>, h: HeaderMap, b: Bytes) -> Response {
    if let Err(r) = authorize(&s, &h) {
        return r;
    }
    let d: DispatchBody = match body(&b) {
        Ok(d) => d,
        Err(r) => return r,
    };
    if d.uavs.is_empty() {
        return error(400, "dispatch needs at least one UAV in \"uavs\"");
    }
    send(&s, &h, Command::Dispatch { uavs: d.uavs, target: d.target, site: d.site }).await
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct TargetBody {
    target: [f64; 2],
}

async fn set_target(State(s): State<ApiState>, Path(id): Path<String>, h: HeaderMap, b: Bytes) -> Response {
    if let Err(r) = authorize(&s, &h) {
        return r;
    }
    let Ok(group) = id.parse::<u32>() else { return error(400, format!("group id `{id}` is not a number")) };
    let t: TargetBody = match body(&b) {
        Ok(t) => t,
        Err(r) => return r,
    };
    send(&s, &h, Command::SetTarget { group, target: t.target }).await
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JoinBody {
    uavs: Vec<u32>,
    #[serde(default)]
    group: Option<u32>,
    #[serde(default)]
    site: Option<String>,
}

async fn join(State(s): State<ApiState>, h: HeaderMap, b: Bytes) -> Response {
    if let Err(r) = authorize(&s, &h) {
        return r;
    }
    let j: JoinBody = match body(&b) {
        Ok(j) => j,
        Err(r) => return r,
    };
    if j.uavs.is_empty() {
        return error(400, "join needs at least one UAV in \"uavs\"");
    }
    send(&s, &h, Command::Join { uavs: j.uavs, group: j.group, site: j.site }).await
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct KillBody {
    uavs: Vec<u32>,
    #[serde(default)]
    confirm: String,
    #[serde(default)]
    site: Option<String>,
}

/// `POST /v1/kill`: refused here, before the control loop hears of it,
/// unless `confirm` repeats the sysids.
async fn kill(State(s): State<ApiState>, h: HeaderMap, b: Bytes) -> Response {
    if let Err(r) = authorize(&s, &h) {
        return r;
    }
    let k: KillBody = match body(&b) {
        Ok(k) => k,
        Err(r) => return r,
    };
    if let Err(e) = Command::check_kill(&k.uavs, &k.confirm) {
        return e.into_response();
    }
    send(&s, &h, Command::Kill { uavs: k.uavs, confirm: k.confirm, site: k.site }).await
}

async fn selection(
    State(s): State<ApiState>,
    h: HeaderMap,
    b: Bytes,
    make: fn(Selection) -> Command,
) -> Response {
    if let Err(r) = authorize(&s, &h) {
        return r;
    }
    match body::<Selection>(&b) {
        Ok(sel) => send(&s, &h, make(sel)).await,
        Err(r) => r,
    }
}
