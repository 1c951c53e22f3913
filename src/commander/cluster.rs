//! One mission flown from several sites over Zenoh (`[cluster]`): the wire
//! format of a site's state and of a forwarded command, and the Zenoh
//! session that carries them. Only this file knows Zenoh; the mission
//! ([`super::mission`]) takes the decoded messages as data.
//!
//! Key expressions (one Zenoh network per mission):
//!
//! - `swarmcore/<site>/state`: one [`SiteMessage`] per control tick with
//!   every vehicle the site owns (published by its owner, subscribed by
//!   every site as `swarmcore/*/state`);
//! - `swarmcore/<site>/cmd`: the owner's queryable; a command for one of
//!   its vehicles given to another site's API is a Zenoh `get` there, and
//!   the owner's reply (or error) is the API's answer.
//!
//! The messages are JSON (serde_json is already in the tree; a 1000-vehicle
//! message is about 150 kB and costs what `benches/cluster.rs` measures).

use super::config::{ClusterSection, MissionHash};
use crate::api::status::{Command, CommandError, CommandRequest, Selection};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// The key expression a site publishes its state on.
pub fn state_key(site: &str) -> String {
    format!("swarmcore/{site}/state")
}

/// The key expression of a site's command queryable.
pub fn command_key(site: &str) -> String {
    format!("swarmcore/{site}/cmd")
}

/// Every site's state (what a site subscribes to).
pub const ALL_STATES: &str = "swarmcore/*/state";

/// One vehicle in a site's state message: the owner's planning estimate
/// (dead-reckoned as it plans it) at the message's time.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SiteVehicle {
    /// Its sysid on its own site.
    pub sysid: u8,
    /// The mission's group it flies in (`[[group]] id`), while in one.
    pub group: Option<u32>,
    /// Its state as its owner's status says it (`in_swarm`, `holding`, ...).
    pub state: String,
    /// It flies in a group of the swarm (a member, in formation or still
    /// joining; `in_formation` says whether it counts toward the core).
    pub in_core: bool,
    /// Its owner counts it toward its group's core (a joiner still flying
    /// to the group does not): every site counts it as its owner does, so
    /// every site averages the same members.
    #[serde(default)]
    pub in_formation: bool,
    /// It is in the air (an obstacle for everyone).
    pub airborne: bool,
    /// Mission-frame position, NED metres.
    pub pos: [f64; 3],
    /// Mission-frame velocity, NED m/s.
    pub vel: [f64; 3],
    /// Age of the owner's telemetry of it, seconds.
    pub telemetry_age_s: f64,
    /// How long its owner runs its last report forward (ArduPilot's
    /// GUID_TIMEOUT, or `[safety] stale_telemetry_s`), seconds: the others
    /// dead-reckon it as long, counted from that report.
    pub dead_reckon_s: f64,
    /// Where it holds if its owner's setpoints stop now, when its owner
    /// knows (an ArduCopter under our setpoints: its last target run
    /// forward for GUID_TIMEOUT), with the velocity it gets there at: a
    /// silent site's vehicle is planned to overshoot it and come back.
    #[serde(default)]
    pub hold: Option<HoldPoint>,
}

/// Where a vehicle holds once its setpoints stop, when it gets there and
/// how fast it is going then (mission frame, NED).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct HoldPoint {
    /// Position, metres.
    pub pos: [f64; 3],
    /// Velocity on arrival, m/s.
    pub vel: [f64; 3],
    /// Seconds after the message's send time it gets there.
    pub in_s: f64,
}

/// One site's state, once per control tick.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SiteMessage {
    /// The site's name.
    pub site: String,
    /// This run of the site (its start, Unix microseconds): a restarted
    /// site's sequence starts again.
    pub boot_us: u64,
    /// Ascending per message: older ones arriving late are dropped.
    pub seq: u64,
    /// The site's mission time at publication, seconds.
    pub t_s: f64,
    /// Wall clock at publication, Unix microseconds (for the latency).
    pub sent_unix_us: u64,
    /// The hash of each mission section ([`super::config::MissionConfig::mission_hash`]).
    pub hash: MissionHash,
    /// Every vehicle it owns that has a position.
    pub vehicles: Vec<SiteVehicle>,
    /// Every group of the mission it knows, with its target's version
    /// (absent from a site of an older swarmcore).
    #[serde(default)]
    pub groups: Vec<SiteGroup>,
}

/// One group of the mission in a site's state message: its target as
/// that site has it. Every site takes the highest version (a tie to the
/// greater `by`), so a new target given on any site reaches them all.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SiteGroup {
    /// The mission's id for it (the mission file's, or minted in flight).
    pub id: u32,
    /// Its target, `[north, east]`.
    pub target: [f64; 2],
    /// 0 as made, one up per new target.
    pub version: u64,
    /// The site that gave this version (empty: the mission file).
    pub by: String,
    /// Its cruise altitude, metres up.
    pub cruise_alt_m: f64,
}

/// A command forwarded to the owner of the vehicles it names.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ForwardedCommand {
    /// `hold`, `resume`, `release`, `land`, `rtl`, `dispatch`, `join` or `kill`.
    pub op: String,
    /// The owner's sysids.
    pub uavs: Vec<u32>,
    /// A dispatch's target, `[north, east]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target: Option<[f64; 2]>,
    /// A join's group (the mission's id; the nearest when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub group: Option<u32>,
    /// A kill's confirmation, as the operator gave it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confirm: Option<String>,
}

/// The owner's answer to a forwarded command.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ForwardedReply {
    /// The owner's answer: its result, or its refusal (of its kind).
    pub result: Result<serde_json::Value, CommandError>,
}

impl ForwardedCommand {
    /// The forwardable form of `command` (selection commands only), with
    /// the site it names; `None` for a command that names no site.
    pub fn of(command: &Command) -> Option<(String, ForwardedCommand)> {
        let carried = |op: &str, uavs: &[u32]| ForwardedCommand {
            op: op.into(),
            uavs: uavs.to_vec(),
            target: None,
            group: None,
            confirm: None,
        };
        match command {
            Command::Dispatch { uavs, target, site: Some(site) } => {
                return Some((
                    site.clone(),
                    ForwardedCommand { target: Some(*target), ..carried("dispatch", uavs) },
                ));
            }
            Command::Join { uavs, group, site: Some(site) } => {
                return Some((site.clone(), ForwardedCommand { group: *group, ..carried("join", uavs) }));
            }
            Command::Kill { uavs, confirm, site: Some(site) } => {
                let confirm = Some(confirm.clone());
                return Some((site.clone(), ForwardedCommand { confirm, ..carried("kill", uavs) }));
            }
            _ => {}
        }
        let (op, sel) = match command {
            Command::Hold(s) => ("hold", s),
            Command::Resume(s) => ("resume", s),
            Command::Release(s) => ("release", s),
            Command::Land(s) => ("land", s),
            Command::Rtl(s) => ("rtl", s),
            _ => return None,
        };
        let site = sel.site.clone()?;
        Some((site, carried(op, &sel.uavs)))
    }

    /// The command it is on the owner (its own site, so not forwarded again).
    pub fn command(&self) -> Result<Command, CommandError> {
        let sel = Selection { uavs: self.uavs.clone(), site: None };
        Ok(match self.op.as_str() {
            "hold" => Command::Hold(sel),
            "resume" => Command::Resume(sel),
            "release" => Command::Release(sel),
            "land" => Command::Land(sel),
            "rtl" => Command::Rtl(sel),
            "dispatch" => Command::Dispatch {
                uavs: self.uavs.clone(),
                target: self
                    .target
                    .ok_or_else(|| CommandError::bad("a forwarded dispatch needs its target"))?,
                site: None,
            },
            "join" => Command::Join { uavs: self.uavs.clone(), group: self.group, site: None },
            "kill" => Command::Kill {
                uavs: self.uavs.clone(),
                confirm: self.confirm.clone().unwrap_or_default(),
                site: None,
            },
            other => return Err(CommandError::bad(format!("`{other}` cannot be forwarded"))),
        })
    }
}

/// Errors of opening the cluster's Zenoh session.
#[derive(Debug, thiserror::Error)]
pub enum ClusterError {
    /// The Zenoh configuration was refused (an endpoint it cannot use).
    #[error("[cluster]: {0}")]
    Config(String),
    /// The session could not be opened (a listen address in use, ...).
    #[error("[cluster]: cannot open the Zenoh session: {0}")]
    Open(String),
    /// A publisher, subscriber or queryable could not be declared.
    #[error("[cluster]: {0}")]
    Declare(String),
}

/// A received state message and when it arrived (Unix microseconds).
#[derive(Debug, Clone)]
pub struct Received {
    /// The message.
    pub message: SiteMessage,
    /// Wall clock at arrival, Unix microseconds.
    pub received_unix_us: u64,
}

/// The wire latency of one other site's state messages: publication at
/// its owner to this site's callback, by the two sites' wall clocks (on
/// one machine, the transport's; across machines, that plus their skew).
/// Bounded: 0.1 ms buckets up to 1 s, and a count beyond.
#[derive(Debug, Clone)]
pub struct Latency {
    buckets: Vec<u32>,
    beyond: u64,
    messages: u64,
}

impl Latency {
    const BUCKET_US: u64 = 100;
    const BUCKETS: usize = 10_000;

    fn new() -> Self {
        Self { buckets: vec![0; Self::BUCKETS], beyond: 0, messages: 0 }
    }

    fn push(&mut self, us: u64) {
        self.messages += 1;
        match self.buckets.get_mut((us / Self::BUCKET_US) as usize) {
            Some(b) => *b = b.saturating_add(1),
            None => self.beyond += 1,
        }
    }

    /// Messages counted.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// The `q` quantile, milliseconds (a bucket's upper edge); `None`
    /// without messages or when it lies beyond 1 s.
    pub fn quantile_ms(&self, q: f64) -> Option<f64> {
        let rank = (q.clamp(0.0, 1.0) * self.messages as f64).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (k, &n) in self.buckets.iter().enumerate() {
            seen += u64::from(n);
            if seen >= rank {
                return Some(((k as u64 + 1) * Self::BUCKET_US) as f64 / 1000.0);
            }
        }
        None
    }
}

/// Wall clock now, Unix microseconds (the link's clock for tlogs too).
pub use crate::link::udp::unix_us;

/// The Zenoh configuration of a site: its mode and endpoints, and nothing
/// else reached: multicast scouting off (unless asked for) and gossip off,
/// so a site talks only to the endpoints in its file (tests stay on
/// loopback).
pub fn zenoh_config(c: &ClusterSection) -> Result<zenoh::Config, ClusterError> {
    config_of(c.mode.as_str(), &c.listen, &c.connect, c.scouting)
}

/// A Zenoh configuration in `mode` (`peer`, `client`, `router`) on these
/// endpoints only.
fn config_of(
    mode: &str,
    listen: &[String],
    connect: &[String],
    scouting: bool,
) -> Result<zenoh::Config, ClusterError> {
    let mut z = zenoh::Config::default();
    let json = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let set = |z: &mut zenoh::Config, k: &str, v: &str| {
        z.insert_json5(k, v).map_err(|e| ClusterError::Config(format!("{k} = {v}: {e}")))
    };
    set(&mut z, "mode", &format!("\"{mode}\""))?;
    set(&mut z, "listen/endpoints", &json(listen))?;
    set(&mut z, "connect/endpoints", &json(connect))?;
    set(&mut z, "scouting/multicast/enabled", if scouting { "true" } else { "false" })?;
    set(&mut z, "scouting/gossip/enabled", "false")?;
    // The admin space and its plugins are for routers, not for us.
    set(&mut z, "adminspace/enabled", "false")?;
    Ok(z)
}

/// A site's Zenoh session: its state publisher, every other site's states
/// as they arrive, its command queryable and the forwarding of commands to
/// other sites. Its tasks stop with the service's I/O token.
pub struct Cluster {
    site: String,
    session: zenoh::Session,
    outbox: watch::Sender<Option<Vec<u8>>>,
    inbox: Arc<Mutex<Vec<Received>>>,
    command_timeout: Duration,
    latency: BTreeMap<String, Latency>,
}

/// Another site's state message into the inbox (this site's own echo and
/// undecodable ones dropped).
fn take_in(sample: &zenoh::sample::Sample, own: &str, sink: &Mutex<Vec<Received>>) {
    let at = unix_us();
    let bytes = sample.payload().to_bytes();
    match serde_json::from_slice::<SiteMessage>(&bytes) {
        Ok(m) if m.site == own => {}
        Ok(message) => {
            if let Ok(mut q) = sink.lock() {
                // A stalled loop must not grow this without bound: only the
                // newest per site matters.
                if q.len() > 1024 {
                    q.drain(..512);
                }
                q.push(Received { message, received_unix_us: at });
            }
        }
        Err(e) => tracing::debug!(key = %sample.key_expr(), error = %e, "undecodable site state"),
    }
}

impl Cluster {
    /// Opens the session and declares the publisher, the subscriber and the
    /// queryable. Commands that arrive for this site's vehicles go to
    /// `commands`, as the API's do.
    pub async fn open(
        c: &ClusterSection,
        commands: mpsc::Sender<CommandRequest>,
        cancel: CancellationToken,
        tracker: &TaskTracker,
    ) -> Result<Self, ClusterError> {
        let session = zenoh::open(zenoh_config(c)?).await.map_err(|e| ClusterError::Open(e.to_string()))?;
        let publisher = session
            .declare_publisher(state_key(&c.site))
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .await
            .map_err(|e| ClusterError::Declare(format!("publisher: {e}")))?;
        let inbox: Arc<Mutex<Vec<Received>>> = Arc::default();
        let own = c.site.clone();
        let sink = inbox.clone();
        let subscriber = session
            .declare_subscriber(ALL_STATES)
            .callback(move |sample| take_in(&sample, &own, &sink))
            .await
            .map_err(|e| ClusterError::Declare(format!("subscriber: {e}")))?;
        let queryable = session
            .declare_queryable(command_key(&c.site))
            .await
            .map_err(|e| ClusterError::Declare(format!("queryable: {e}")))?;
        let (outbox, mut out_rx) = watch::channel::<Option<Vec<u8>>>(None);
        let stop = cancel.clone();
        tracker.spawn(async move {
            // Holds the subscriber for the session's life.
            let _subscriber = subscriber;
            loop {
                tokio::select! {
                    _ = stop.cancelled() => break,
                    r = out_rx.changed() => if r.is_err() { break },
                }
                let bytes = out_rx.borrow_and_update().clone();
                if let Some(b) = bytes {
                    if let Err(e) = publisher.put(b).await {
                        tracing::debug!(error = %e, "site state not published");
                    }
                }
            }
        });
        let stop = cancel.clone();
        tracker.spawn(async move {
            loop {
                let q = tokio::select! {
                    _ = stop.cancelled() => break,
                    q = queryable.recv_async() => match q { Ok(q) => q, Err(_) => break },
                };
                let reply = answer(q.payload().map(|p| p.to_bytes().to_vec()), &commands).await;
                let body = serde_json::to_vec(&reply).unwrap_or_default();
                if let Err(e) = q.reply(q.key_expr().clone(), body).await {
                    tracing::debug!(error = %e, "forwarded command's reply not sent");
                }
            }
        });
        tracing::info!(site = %c.site, listen = ?c.listen, connect = ?c.connect, "cluster session open");
        Ok(Self {
            site: c.site.clone(),
            session,
            outbox,
            inbox,
            command_timeout: Duration::from_secs_f64(c.command_timeout_s),
            latency: BTreeMap::new(),
        })
    }

    /// This site's name.
    pub fn site(&self) -> &str {
        &self.site
    }

    /// Publishes this tick's state (never waits: the publisher task sends
    /// the newest, a slower network skips older ones).
    pub fn publish(&self, m: &SiteMessage) {
        match serde_json::to_vec(m) {
            Ok(b) => {
                let _ = self.outbox.send(Some(b));
            }
            Err(e) => tracing::warn!(error = %e, "site state not encoded"),
        }
    }

    /// Every state message received since the last call, in arrival order
    /// (each counted in its site's [`Latency`]).
    pub fn drain(&mut self) -> Vec<Received> {
        let got = self.inbox.lock().map(|mut q| std::mem::take(&mut *q)).unwrap_or_default();
        for r in &got {
            let l = self.latency.entry(r.message.site.clone()).or_insert_with(Latency::new);
            l.push(r.received_unix_us.saturating_sub(r.message.sent_unix_us));
        }
        got
    }

    /// The wire latency of each other site's state messages so far.
    pub fn latency(&self) -> &BTreeMap<String, Latency> {
        &self.latency
    }

    /// Forwards `cmd` to `site`'s owner and answers `reply` with the
    /// owner's answer, or `NoAnswer` when none comes within
    /// `[cluster] command_timeout_s`.
    pub fn forward(
        &self,
        site: String,
        cmd: ForwardedCommand,
        reply: oneshot::Sender<Result<serde_json::Value, CommandError>>,
        tracker: &TaskTracker,
    ) {
        let session = self.session.clone();
        let timeout = self.command_timeout;
        tracker.spawn(async move {
            let r = forward_get(&session, &site, &cmd, timeout).await;
            let _ = reply.send(r);
        });
    }

    /// Closes the Zenoh session (the others see this site go).
    pub async fn close(self) {
        if let Err(e) = self.session.close().await {
            tracing::debug!(error = %e, "cluster session close");
        }
    }
}

/// A relay counts a site silent after this long without its state, seconds.
pub const RELAY_SILENT_S: f64 = 3.0;

/// What the relay reads of a state message passing through it.
#[derive(serde::Deserialize)]
struct Header {
    site: String,
    boot_us: u64,
    #[serde(default)]
    vehicles: Vec<serde::de::IgnoredAny>,
}

/// One site as the relay has heard it.
struct Heard {
    boot_us: u64,
    at: std::time::Instant,
    silent: bool,
}

/// `swarmcore relay`: a Zenoh router on `listen` for sites in `mode =
/// "client"` (a deployment across networks: one relay for all, or one per
/// network connected to the others' through `connect`). It routes the
/// sites' states and forwarded commands, and says each site it hears, each
/// that falls silent for [`RELAY_SILENT_S`] and each heard again or
/// restarted, until `cancel`.
pub async fn relay(
    listen: &[String],
    connect: &[String],
    cancel: CancellationToken,
) -> Result<(), ClusterError> {
    let session = zenoh::open(config_of("router", listen, connect, false)?)
        .await
        .map_err(|e| ClusterError::Open(e.to_string()))?;
    let heard: Arc<Mutex<std::collections::BTreeMap<String, Heard>>> = Arc::default();
    let sink = heard.clone();
    let subscriber = session
        .declare_subscriber(ALL_STATES)
        .callback(move |sample| {
            let Ok(h) = serde_json::from_slice::<Header>(&sample.payload().to_bytes()) else { return };
            let Ok(mut sites) = sink.lock() else { return };
            let now = std::time::Instant::now();
            match sites.get_mut(&h.site) {
                None => tracing::info!(site = %h.site, "relay: site {} heard ({} vehicles)", h.site, h.vehicles.len()),
                Some(s) if s.boot_us != h.boot_us => {
                    tracing::info!(site = %h.site, "relay: site {} restarted (a new run)", h.site)
                }
                Some(s) if s.silent => tracing::info!(
                    site = %h.site,
                    "relay: site {} heard again after {:.1} s silent",
                    h.site,
                    now.duration_since(s.at).as_secs_f64()
                ),
                Some(_) => {}
            }
            sites.insert(h.site, Heard { boot_us: h.boot_us, at: now, silent: false });
        })
        .await
        .map_err(|e| ClusterError::Declare(format!("subscriber: {e}")))?;
    tracing::info!(listen = ?listen, "relay: Zenoh router listening on {}", listen.join(", "));
    let mut every = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            _ = cancel.cancelled() => break,
            _ = every.tick() => {}
        }
        if let Ok(mut sites) = heard.lock() {
            for (name, s) in sites.iter_mut() {
                let quiet = s.at.elapsed().as_secs_f64();
                if !s.silent && quiet > RELAY_SILENT_S {
                    s.silent = true;
                    tracing::warn!(site = %name, "relay: site {name} silent for {quiet:.1} s");
                }
            }
        }
    }
    drop(subscriber);
    if let Err(e) = session.close().await {
        tracing::debug!(error = %e, "relay session close");
    }
    Ok(())
}

/// One forwarded command as a Zenoh query, its reply decoded.
async fn forward_get(
    session: &zenoh::Session,
    site: &str,
    cmd: &ForwardedCommand,
    timeout: Duration,
) -> Result<serde_json::Value, CommandError> {
    let gone = || {
        CommandError::NoAnswer(format!(
            "site {site} did not answer within {:.1} s (its commander is gone or unreachable)",
            timeout.as_secs_f64()
        ))
    };
    let payload = serde_json::to_vec(cmd).map_err(|e| CommandError::bad(e.to_string()))?;
    let replies = session
        .get(command_key(site))
        .payload(payload)
        .timeout(timeout)
        .await
        .map_err(|e| CommandError::Forwarding(format!("forwarding to site {site}: {e}")))?;
    // The query ends (the channel closes) at its timeout or once answered.
    let Ok(reply) = tokio::time::timeout(timeout + Duration::from_millis(500), replies.recv_async()).await
    else {
        return Err(gone());
    };
    let Ok(reply) = reply else { return Err(gone()) };
    let sample = reply.result().map_err(|e| {
        CommandError::Forwarding(format!(
            "site {site} answered with an error: {}",
            String::from_utf8_lossy(&e.payload().to_bytes())
        ))
    })?;
    let r: ForwardedReply = serde_json::from_slice(&sample.payload().to_bytes())
        .map_err(|e| CommandError::Forwarding(format!("site {site}'s reply is unreadable: {e}")))?;
    let mut done = r.result.map_err(|e| e.prefixed(&format!("site {site}: ")))?;
    if let Some(o) = done.as_object_mut() {
        o.insert("site".into(), serde_json::Value::String(site.to_string()));
    }
    Ok(done)
}

/// The owner's side: a forwarded command applied by its control loop, as
/// its API applies one.
async fn answer(payload: Option<Vec<u8>>, commands: &mpsc::Sender<CommandRequest>) -> ForwardedReply {
    let err = |e: CommandError| ForwardedReply { result: Err(e) };
    let Some(bytes) = payload else { return err(CommandError::bad("a forwarded command needs a body")) };
    let cmd: ForwardedCommand = match serde_json::from_slice(&bytes) {
        Ok(c) => c,
        Err(e) => return err(CommandError::bad(format!("bad forwarded command: {e}"))),
    };
    let command = match cmd.command() {
        Ok(c) => c,
        Err(e) => return err(e),
    };
    let (reply, rx) = oneshot::channel();
    if commands.send(CommandRequest { command, reply }).await.is_err() {
        return err(CommandError::Unavailable("the control loop is not running".into()));
    }
    match tokio::time::timeout(Duration::from_secs(10), rx).await {
        Ok(Ok(result)) => ForwardedReply { result },
        _ => err(CommandError::NoAnswer("the control loop did not answer".into())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_quantiles_are_bucket_edges_and_beyond_a_second_is_none() {
        let mut l = Latency::new();
        assert_eq!(l.quantile_ms(0.5), None);
        // 98 at 0.25 ms, one at 7.05 ms, one at 2 s.
        (0..98).for_each(|_| l.push(250));
        l.push(7050);
        l.push(2_000_000);
        assert_eq!(l.messages(), 100);
        assert_eq!(l.quantile_ms(0.5), Some(0.3));
        assert_eq!(l.quantile_ms(0.99), Some(7.1));
        assert_eq!(l.quantile_ms(1.0), None);
    }

    #[test]
    fn selection_commands_with_a_site_forward_and_come_back_the_same() {
        let sel = Selection { uavs: vec![1, 2], site: Some("B".into()) };
        let (site, f) = ForwardedCommand::of(&Command::Hold(sel)).expect("forwardable");
        assert_eq!(site, "B");
        assert_eq!(f.command().unwrap(), Command::Hold(Selection { uavs: vec![1, 2], site: None }));
        assert!(ForwardedCommand::of(&Command::Hold(Selection::default())).is_none());
        assert!(ForwardedCommand::of(&Command::Start).is_none());
        let bad =
            ForwardedCommand { op: "takeoff".into(), uavs: vec![], target: None, group: None, confirm: None };
        assert!(matches!(bad.command().unwrap_err(), CommandError::Invalid(_)));
        // A dispatch carries its target, and one without is refused.
        let d = Command::Dispatch { uavs: vec![2], target: [10.0, -5.0], site: Some("B".into()) };
        let (site, f) = ForwardedCommand::of(&d).expect("forwardable");
        assert_eq!(site, "B");
        let back = Command::Dispatch { uavs: vec![2], target: [10.0, -5.0], site: None };
        assert_eq!(f.command().unwrap(), back);
        let no_target = ForwardedCommand { target: None, ..f };
        assert!(matches!(no_target.command().unwrap_err(), CommandError::Invalid(_)));
        let j = Command::Join { uavs: vec![3], group: Some(1), site: Some("B".into()) };
        let (_, f) = ForwardedCommand::of(&j).expect("forwardable");
        assert_eq!(f.command().unwrap(), Command::Join { uavs: vec![3], group: Some(1), site: None });
        // A kill carries its confirmation, to be checked by the owner.
        let k = Command::Kill { uavs: vec![3, 4], confirm: "3,4".into(), site: Some("B".into()) };
        let (_, f) = ForwardedCommand::of(&k).expect("forwardable");
        assert_eq!(
            f.command().unwrap(),
            Command::Kill { uavs: vec![3, 4], confirm: "3,4".into(), site: None }
        );
        // A new group target names no site: every site takes it from the broadcast.
        assert!(ForwardedCommand::of(&Command::SetTarget { group: 1, target: [1.0, 2.0] }).is_none());
    }
}
