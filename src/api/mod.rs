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
use status::{Command, CommandError, CommandRequest, MissionEvent, Selection, Status};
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
    /// Commands to the control loop.
    pub commands: mpsc::Sender<CommandRequest>,
    /// The latest status snapshot.
    pub status: watch::Receiver<Status>,
    /// Mission events, for SSE.
    pub events: broadcast::Sender<MissionEvent>,
    /// Bearer token mutating calls need, if any.
    pub token: Option<String>,
}

/// A JSON error response.
fn error(status: u16, message: impl Into<String>) -> Response {
    let code = StatusCode::from_u16(status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    (code, Json(serde_json::json!({ "error": message.into() }))).into_response()
}

impl IntoResponse for CommandError {
    fn into_response(self) -> Response {
        error(self.status, self.message)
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
        .fallback(|| async {
            error(404, "no such endpoint (see GET /v1/status, POST /v1/start, /v1/dispatch, ...)")
        })
        .with_state(state)
}

async fn status(State(s): State<ApiState>) -> Response {
    let snap = s.status.borrow().clone();
    Json(snap).into_response()
}

async fn events(
    State(s): State<ApiState>,
) -> Sse<impl futures::Stream<Item = Result<Event, std::convert::Infallible>>> {
    use futures::StreamExt;
    let rx = tokio_stream::wrappers::BroadcastStream::new(s.events.subscribe());
    let stream = rx.filter_map(|item| async move {
        let ev = item.ok()?;
        let data = serde_json::to_string(&ev).ok()?;
        Some(Ok(Event::default().event(ev.kind.as_str()).data(data)))
    });
    Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(5)))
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
    send(&s, &h, Command::Dispatch { uavs: d.uavs, target: d.target }).await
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
    send(&s, &h, Command::Join { uavs: j.uavs, group: j.group }).await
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
