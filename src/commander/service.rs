//! The running commander: opens the endpoints, the run folder and the API,
//! then runs the fixed-rate control loop until the mission is finished or
//! the service is cancelled (SIGINT / SIGTERM), putting every controlled
//! vehicle in its hold mode on the way out.
//!
//! The loop is a tokio interval with `MissedTickBehavior::Skip`: a tick that
//! runs late is counted as an overrun and the ticks it overlapped are
//! skipped, never run in a burst (a burst would send stale setpoints). The
//! GCS heartbeat is sent from the loop itself at 1 Hz of mission time, so a
//! stalled loop stops it and the autopilots' own GCS failsafes can act.

use super::cluster::{Cluster, ForwardedCommand, SiteMessage};
use super::config::{Endpoint, MissionConfig, MissionHash, StartMode};
use super::mission::{Mission, Phase};
use super::vehicles::Vehicles;
use crate::api::status::{CommandRequest, Importance, MapView, MissionEvent, Status};
use crate::clock::ScaledClock;
use crate::frame::Vec2;
use crate::link::codec::{SigningConfig, SigningKey};
use crate::link::session::{Session, SessionConfig};
use crate::link::tlog::TlogWriter;
use crate::link::udp::{EndpointConfig, LinkError, Transport, TransportConfig};
use crate::report::{RecorderOptions, RunRecorder, Summary};
use crate::swarm::Swarm;
use crate::world::{Aabb, World};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::sync::{broadcast, mpsc, watch};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// Errors that stop the commander before or while it flies.
#[derive(Debug, thiserror::Error)]
pub enum CommanderError {
    /// A vehicle endpoint could not be opened.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The `[world]` map could not be built.
    #[error("{0}")]
    World(#[from] crate::world::MapError),
    /// The run folder or its files could not be written.
    #[error("{0}")]
    Report(#[from] crate::report::ReportError),
    /// The tlog could not be created.
    #[error("{path}: {message}")]
    Tlog {
        /// The tlog path.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// The API could not start.
    #[error(transparent)]
    Api(#[from] crate::api::ApiError),
    /// The signing key could not be read.
    #[error("[signing] key_file: {0}")]
    Signing(String),
    /// A `[[forward]]` endpoint could not be opened.
    #[error(transparent)]
    Forward(#[from] crate::link::forward::ForwardError),
    /// The `[cluster]` Zenoh session could not be opened.
    #[error(transparent)]
    Cluster(#[from] super::cluster::ClusterError),
}

/// Errors of opening the vehicles' endpoints; each names the vehicle's key
/// and the endpoint.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A udpin address cannot be bound (in use, not local, privileged).
    #[error("{key} = \"{endpoint}\": cannot bind {addr}: {source}")]
    Bind {
        /// The config key, e.g. `uav[1].endpoint`.
        key: String,
        /// The endpoint as configured.
        endpoint: Endpoint,
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// A udpout address refuses datagrams (nothing listens there) or is
    /// unroutable.
    #[error("{key} = \"{endpoint}\": {addr} is unreachable: {message}")]
    Unreachable {
        /// The config key.
        key: String,
        /// The endpoint.
        endpoint: Endpoint,
        /// The address.
        addr: SocketAddr,
        /// Why.
        message: String,
    },
    /// Any other refusal of the link's socket layer.
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// Opens the link's UDP transport for the configured vehicles: one socket
/// per distinct endpoint, the vehicles configured on it as its expected
/// sysids, udpout peers probed; errors name the first vehicle's config key.
async fn open_transport(cfg: &MissionConfig, tlog: TlogWriter) -> Result<Transport, TransportError> {
    let mut endpoints: Vec<EndpointConfig> = Vec::new();
    // Per endpoint: (configured endpoint, index of the first vehicle on it).
    let mut first: Vec<(Endpoint, usize)> = Vec::new();
    for (i, v) in cfg.vehicles.iter().enumerate() {
        let idx = match first.iter().position(|(e, _)| *e == v.endpoint) {
            Some(idx) => idx,
            None => {
                endpoints.push(EndpointConfig { spec: v.endpoint, expected_sysids: Vec::new() });
                first.push((v.endpoint, i));
                endpoints.len() - 1
            }
        };
        endpoints[idx].expected_sysids.push(v.sysid);
    }
    let tc =
        TransportConfig { endpoints, gcs_sysid: cfg.mission.gcs_sysid, tlog: Some(tlog), probe_udpout: true };
    let key_of = |index: usize| first.get(index).map(|&(e, i)| (format!("uav[{i}].endpoint"), e));
    Transport::open(tc).await.map_err(|e| match e {
        LinkError::Bind { index, addr, source, .. } => match key_of(index) {
            Some((key, endpoint)) => TransportError::Bind { key, endpoint, addr, source },
            None => TransportError::Link(LinkError::Bind { index, endpoint: String::new(), addr, source }),
        },
        LinkError::Unreachable { index, addr, message, endpoint } => match key_of(index) {
            Some((key, ep)) => TransportError::Unreachable { key, endpoint: ep, addr, message },
            None => TransportError::Link(LinkError::Unreachable { index, endpoint, addr, message }),
        },
        other => TransportError::Link(other),
    })
}

/// How one run of the service is set up (beyond the mission file).
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The run folder (mission.tlog, state/events jsonl, summary, plots).
    pub out_dir: PathBuf,
    /// Overrides `[mission] start`.
    pub start: Option<StartMode>,
    /// The mission clock (a sped-up one for the demo and tests).
    pub clock: ScaledClock,
    /// Overrides `[api] bind` (port 0 picks a free port); `None` keeps the config's.
    pub api_bind: Option<SocketAddr>,
    /// Print a live status line on stderr.
    pub status_line: bool,
    /// How long to wait for hold-mode confirmations at shutdown (mission time), seconds.
    pub shutdown_timeout_s: f64,
    /// Render SVG plots at the end.
    pub plots: bool,
}

impl RunOptions {
    /// Defaults: `runs/<UTC timestamp>/`, wall clock, status line on.
    pub fn new(out_dir: PathBuf) -> Self {
        Self {
            out_dir,
            start: None,
            clock: ScaledClock::wall(),
            api_bind: None,
            status_line: true,
            shutdown_timeout_s: 8.0,
            plots: true,
        }
    }
}

/// The default run folder: `runs/<UTC timestamp>/`.
pub fn default_out_dir() -> PathBuf {
    PathBuf::from("runs").join(chrono::Utc::now().format("%Y%m%dT%H%M%SZ").to_string())
}

/// What a finished run reports.
#[derive(Debug, Clone)]
pub struct RunReport {
    /// The recorder's summary (same metrics as an offline simulation).
    pub summary: Option<Summary>,
    /// The last status published.
    pub status: Status,
    /// Every mission event.
    pub events: Vec<MissionEvent>,
    /// Shutdown: (sysid, hold confirmed, detail) per vehicle put in hold mode.
    pub shutdown: Vec<(u8, bool, String)>,
    /// Ticks that overran their period.
    pub overruns: u64,
    /// The run folder.
    pub out_dir: PathBuf,
    /// Mission time at the end, seconds.
    pub duration_s: f64,
}

/// A started commander.
pub struct Handle {
    /// Send operator commands (as the API does).
    pub commands: mpsc::Sender<CommandRequest>,
    /// The latest status, once per tick.
    pub status: watch::Receiver<Status>,
    /// Mission events.
    pub events: broadcast::Sender<MissionEvent>,
    /// Where the API listens, when enabled.
    pub api_addr: Option<SocketAddr>,
    /// The control loop; resolves when the run is over.
    pub task: JoinHandle<RunReport>,
}

fn session_configs(
    cfg: &MissionConfig,
    signing: &Option<SigningConfig>,
    unix_us: u64,
) -> BTreeMap<u8, Session> {
    let setup_on_vehicle = cfg.signing.as_ref().is_some_and(|s| s.setup_on_vehicle);
    cfg.vehicles
        .iter()
        .map(|v| {
            let mut sc = SessionConfig::new(v.sysid);
            sc.gcs_sysid = cfg.mission.gcs_sysid;
            sc.telemetry_rate_hz = cfg.mission.rate_hz;
            sc.link_timeout_s = cfg.safety.link_timeout_s;
            sc.takeoff_timeout_s = cfg.mission.takeoff_timeout_s;
            sc.mission_origin = cfg.mission.origin.map(|o| o.geodetic());
            sc.signing = signing.clone();
            sc.setup_signing_on_vehicle = setup_on_vehicle && signing.is_some();
            sc.unix_us_at_start = unix_us;
            sc.auto_rejoin = false;
            (v.sysid, Session::new(sc, 0.0))
        })
        .collect()
}

/// The signing of `[signing]`, its key from the passphrase or the key file
/// (relative to the mission file's folder).
fn signing_config(cfg: &MissionConfig, base_dir: &Path) -> Result<Option<SigningConfig>, CommanderError> {
    let Some(s) = &cfg.signing else { return Ok(None) };
    let key = match (&s.passphrase, &s.key_file) {
        (Some(p), _) => SigningKey::from_passphrase(p),
        (None, Some(f)) => {
            SigningKey::from_file(&base_dir.join(f)).map_err(|e| CommanderError::Signing(e.to_string()))?
        }
        (None, None) => return Err(CommanderError::Signing("give passphrase or key_file".into())),
    };
    let mut sc = SigningConfig::new(key);
    sc.require_signed = s.require_signed;
    Ok(Some(sc))
}

/// The run folder, its log (a warning when it cannot be written) and its
/// tlog (an error: the frames are the record of the flight).
fn open_run_files(out_dir: &Path) -> Result<TlogWriter, CommanderError> {
    std::fs::create_dir_all(out_dir)
        .map_err(|e| CommanderError::Tlog { path: out_dir.to_path_buf(), message: e.to_string() })?;
    let log_path = out_dir.join("swarmcore.log");
    if let Err(e) = crate::logging::open_run_log(&log_path) {
        tracing::warn!(path = %log_path.display(), error = %e, "cannot write the run log");
    }
    let tlog_path = out_dir.join("mission.tlog");
    TlogWriter::create(&tlog_path)
        .map_err(|e| CommanderError::Tlog { path: tlog_path.clone(), message: e.to_string() })
}

/// The run folder's recorder: every state, arrival by the controller's
/// radius, a collision below the separation minimum (at most 1 m).
fn run_recorder(
    cfg: &MissionConfig,
    opts: &RunOptions,
    world: &World,
    bounds: [f64; 4],
    raster_alt: f64,
) -> Result<RunRecorder, CommanderError> {
    let rec_opts = RecorderOptions {
        arrival_radius_m: cfg.controller.arrival_radius_m,
        collision_m: cfg.safety.min_separation_m.min(1.0),
        settle_s: 0.0,
        state_every_s: Some(0.0),
        plots: opts.plots,
        ..RecorderOptions::default()
    };
    Ok(RunRecorder::create(&opts.out_dir, &cfg.mission.name, rec_opts, world, bounds, raster_alt)?)
}

/// Opens everything and starts the control loop. Errors here (an endpoint
/// that cannot be bound or reached, a bad map, an API that cannot start)
/// are reported before anything flies.
pub async fn start(
    cfg: MissionConfig,
    opts: RunOptions,
    cancel: CancellationToken,
    tracker: &TaskTracker,
) -> Result<Handle, CommanderError> {
    let base_dir = cfg.path.parent().map(PathBuf::from).unwrap_or_default();
    let origin = cfg.mission.origin.map(|o| o.geodetic());
    let world = World::from_config_at(&cfg.world, &cfg.path, &base_dir, origin)?;
    let swarm = Swarm::new(cfg.controller.clone(), world.clone());
    let signing = signing_config(&cfg, &base_dir)?;
    let tlog = open_run_files(&opts.out_dir)?;
    let io_cancel = CancellationToken::new();
    let mut transport = open_transport(&cfg, tlog).await?;
    transport.attach_forwarder(crate::link::forward::Forwarder::open(&cfg.forwards).await?);
    transport.spawn_receivers(tracker, io_cancel.clone());
    let sessions = session_configs(&cfg, &signing, transport.unix_us_at_start());

    let bounds = recorder_bounds(&cfg, &world);
    let raster_alt = cfg.groups.first().map(|g| g.cruise_alt_m).unwrap_or(10.0);
    let recorder = run_recorder(&cfg, &opts, &world, bounds, raster_alt)?;

    let (cmd_tx, cmd_rx) = mpsc::channel(64);
    let now0 = opts.clock.now_s();
    let start_mode = opts.start.unwrap_or(cfg.mission.start);
    let mission = Mission::new(cfg.clone(), swarm, start_mode, now0);
    let (status_tx, status_rx) = watch::channel(mission.status());
    let (events_tx, _) = broadcast::channel(1024);
    let cluster = match &cfg.cluster {
        Some(c) => Some(Cluster::open(c, cmd_tx.clone(), io_cancel.clone(), tracker).await?),
        None => None,
    };
    let hash = cfg.mission_hash();

    let mut api_addr = None;
    if cfg.api.enabled {
        let state = crate::api::ApiState {
            map: std::sync::Arc::new(map_view(&cfg, &world, bounds, raster_alt)),
            commands: cmd_tx.clone(),
            status: status_rx.clone(),
            events: events_tx.clone(),
            token: cfg.api.token.clone(),
            history: Default::default(),
        };
        let bind = opts.api_bind.unwrap_or(cfg.api.bind);
        api_addr = Some(crate::api::serve(bind, state, io_cancel.clone(), tracker).await?);
    }
    let lp = Loop {
        cfg,
        opts,
        mission,
        sessions,
        transport,
        recorder: Some(recorder),
        world,
        cmd_rx,
        status_tx,
        events_tx: events_tx.clone(),
        cancel,
        io_cancel,
        events: Vec::new(),
        cluster,
        hash,
        boot_us: super::cluster::unix_us(),
        seq: 0,
        tracker: tracker.clone(),
    };
    let task = tokio::spawn(lp.run());
    Ok(Handle { commands: cmd_tx, status: status_rx, events: events_tx, api_addr, task })
}

/// The live view's fixed picture: the world rasterized at the cruise
/// altitude over the recorder's bounds, at most about 400 cells a side
/// (and no finer than 0.5 m), so any map is a few kilobytes.
fn map_view(cfg: &MissionConfig, world: &World, bounds: [f64; 4], alt_m: f64) -> MapView {
    let bbox = Aabb::new(Vec2::new(bounds[0], bounds[1]), Vec2::new(bounds[2], bounds[3]));
    let size = bbox.size();
    let cell_m = (size.x.max(size.y) / 400.0).max(0.5);
    let raster = world.rasterize(bbox, cell_m, alt_m, 0.0);
    MapView {
        name: cfg.mission.name.clone(),
        bounds,
        cell_m: raster.cell_m,
        rows: raster.rows,
        cols: raster.cols,
        raster_origin: [raster.origin.x, raster.origin.y],
        blocked_runs: MapView::encode_runs(&raster.cells),
        geofence: cfg.safety.geofence.clone(),
        min_separation_m: cfg.safety.min_separation_m,
        arrival_radius_m: cfg.controller.arrival_radius_m,
    }
}

fn recorder_bounds(cfg: &MissionConfig, world: &World) -> [f64; 4] {
    let mut pts: Vec<[f64; 2]> = cfg.safety.geofence.clone();
    if pts.is_empty() {
        if let Some(b) = world.bounds() {
            pts.push([b.min.x, b.min.y]);
            pts.push([b.max.x, b.max.y]);
        }
        pts.push([0.0, 0.0]);
        for g in &cfg.groups {
            pts.push([g.target.x, g.target.y]);
        }
    }
    let (mut a, mut b) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in &pts {
        for k in 0..2 {
            a[k] = a[k].min(p[k]);
            b[k] = b[k].max(p[k]);
        }
    }
    let pad = if cfg.safety.geofence.is_empty() { 10.0 } else { 0.0 };
    [a[0] - pad, a[1] - pad, b[0] + pad, b[1] + pad]
}

struct Loop {
    cfg: MissionConfig,
    opts: RunOptions,
    mission: Mission,
    sessions: BTreeMap<u8, Session>,
    transport: Transport,
    recorder: Option<RunRecorder>,
    world: World,
    cmd_rx: mpsc::Receiver<CommandRequest>,
    status_tx: watch::Sender<Status>,
    events_tx: broadcast::Sender<MissionEvent>,
    cancel: CancellationToken,
    io_cancel: CancellationToken,
    events: Vec<MissionEvent>,
    /// The other sites (`[cluster]`).
    cluster: Option<Cluster>,
    hash: MissionHash,
    boot_us: u64,
    seq: u64,
    tracker: TaskTracker,
}

impl Loop {
    async fn run(mut self) -> RunReport {
        let clock = self.opts.clock;
        let period_s = 1.0 / self.cfg.mission.rate_hz;
        let wall_period = clock.to_wall(Duration::from_secs_f64(period_s));
        let mut interval = tokio::time::interval(wall_period);
        interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut last_hb_s = f64::NEG_INFINITY;
        let mut overruns = 0u64;
        let mut shutdown_at: Option<f64> = None;
        let mut last_line = std::time::Instant::now() - Duration::from_secs(1);
        let max_s = self.cfg.mission.max_duration_s;
        loop {
            tokio::select! {
                _ = interval.tick() => {}
                _ = self.cancel.cancelled(), if shutdown_at.is_none() => {}
            }
            let started = tokio::time::Instant::now();
            let now_s = clock.now_s();
            let want_stop = self.cancel.is_cancelled() || (max_s > 0.0 && now_s > max_s);
            if want_stop && shutdown_at.is_none() {
                shutdown_at = Some(now_s);
                let evs = self.mission.begin_shutdown(&mut self.sessions, now_s);
                self.publish(evs, Vec::new(), now_s);
            }
            self.control_tick(now_s, &mut last_hb_s);
            if let Some(t0) = shutdown_at {
                if now_s - t0 > self.opts.shutdown_timeout_s {
                    self.mission.shutdown_timeout();
                }
            }
            if self.opts.status_line && last_line.elapsed() >= Duration::from_millis(500) {
                last_line = std::time::Instant::now();
                eprint!("\r{}\x1b[K", status_line(&self.status_tx.borrow()));
            }
            // An aborted mission, or a finished one that should exit, ends
            // like a signal does: every vehicle still flying for us to its
            // hold mode first.
            let phase = self.mission.phase();
            let ending = phase == Phase::Aborted || (phase == Phase::Done && self.cfg.mission.exit_when_done);
            if ending && shutdown_at.is_none() {
                shutdown_at = Some(now_s);
                let evs = self.mission.begin_shutdown(&mut self.sessions, now_s);
                self.publish(evs, Vec::new(), now_s);
                self.transport.transmit(&mut self.sessions);
            } else if matches!(phase, Phase::Shutdown { .. }) && self.mission.finished() {
                break;
            }
            if started.elapsed() > wall_period {
                overruns += 1;
                self.mission.overruns = overruns;
                if overruns.is_power_of_two() {
                    tracing::warn!(
                        overruns,
                        tick_ms = started.elapsed().as_secs_f64() * 1e3,
                        "control tick overran its period"
                    );
                }
            }
        }
        self.finish(overruns).await
    }

    /// One control tick's exchange: frames in, other sites' messages and
    /// operator commands, the mission's tick, frames out (the GCS heartbeat
    /// at 1 Hz), the record and the events.
    fn control_tick(&mut self, now_s: f64, last_hb_s: &mut f64) {
        // Duplicate / unexpected sysids are logged (once each) by the transport.
        let _ = self.transport.receive(&mut self.sessions, now_s);
        if let Some(c) = &mut self.cluster {
            // Each message's age from its send time, by the two sites' wall
            // clocks, in mission seconds (a sped-up clock runs faster).
            let now_us = super::cluster::unix_us();
            let speedup = self.opts.clock.speedup();
            self.mission.receive_sites(c.drain().into_iter().map(|r| {
                let age_s = now_us.saturating_sub(r.message.sent_unix_us) as f64 / 1e6 * speedup;
                (r.message, age_s)
            }));
        }
        let mut cmds = Vec::new();
        while let Ok(c) = self.cmd_rx.try_recv() {
            if let Some(c) = self.route_command(c) {
                cmds.push(c);
            }
        }
        let out = self.mission.tick(&mut self.sessions, cmds, now_s);
        self.publish_site(now_s);
        if now_s - *last_hb_s >= 1.0 {
            *last_hb_s = now_s;
            self.sessions.gcs_heartbeat(now_s);
        }
        self.transport.transmit(&mut self.sessions);
        if let (Some(rec), Some(mut tr)) = (self.recorder.as_mut(), out.record) {
            if let Err(e) = rec.record_tick(&mut tr, &self.world) {
                tracing::warn!(error = %e, "state log write failed");
            }
        }
        self.publish(out.events, out.swarm_events, now_s);
    }

    /// After the last tick: the last frames and logs flushed, the sites
    /// closed, each vehicle's shutdown account, the run's summary.
    async fn finish(mut self, overruns: u64) -> RunReport {
        let clock = self.opts.clock;
        if self.opts.status_line {
            eprintln!();
        }
        let now_s = clock.now_s();
        // Flush the last frames (hold-mode confirmations) and the logs.
        self.transport.transmit(&mut self.sessions);
        if let Err(e) = self.transport.flush_tlog() {
            tracing::warn!(error = %e, "tlog flush failed");
        }
        self.io_cancel.cancel();
        if let Some(c) = self.cluster.take() {
            for (site, l) in c.latency() {
                let ms = |q| l.quantile_ms(q).map_or_else(|| "> 1000".to_string(), |v| format!("{v:.1}"));
                tracing::info!(
                    site = %site,
                    messages = l.messages(),
                    "site {site}'s state: {} messages, latency p50 {} ms, p99 {} ms",
                    l.messages(),
                    ms(0.5),
                    ms(0.99)
                );
            }
            c.close().await;
        }
        let shutdown = self.mission.shutdown_report();
        for (sysid, ok, detail) in &shutdown {
            if *ok {
                tracing::info!(sysid, "{detail}");
            } else {
                tracing::warn!(sysid, "{detail}");
            }
        }
        self.report_signing(now_s);
        let summary = match self.recorder.take() {
            Some(rec) => match rec.finish(&self.world) {
                Ok(s) => Some(s),
                Err(e) => {
                    tracing::warn!(error = %e, "run summary failed");
                    None
                }
            },
            None => None,
        };
        let status = self.status_tx.borrow().clone();
        RunReport {
            summary,
            status,
            events: self.events,
            shutdown,
            overruns,
            out_dir: self.opts.out_dir.clone(),
            duration_s: now_s,
        }
    }

    /// With signing, each vehicle's account at the end (log and
    /// `events.jsonl`): frames that verified with our key, frames the
    /// signing policy refused, and where the key setup stands.
    fn report_signing(&mut self, now_s: f64) {
        let mut record = Vec::new();
        for (&sysid, s) in &self.sessions {
            if s.config().signing.is_none() {
                continue;
            }
            let c = s.counters();
            let setup = s.signing_setup();
            tracing::info!(
                sysid,
                kind = "signing",
                signed_valid = c.signed_valid,
                signing_rejected = c.signing_rejected,
                frames_in = c.frames_in,
                setup = ?setup,
                "signing: {} frames verified with our key, {} refused",
                c.signed_valid,
                c.signing_rejected
            );
            record.push(crate::report::Event::Other {
                name: "signing_counters".into(),
                data: serde_json::json!({
                    "uav": sysid,
                    "signed_valid": c.signed_valid,
                    "signing_rejected": c.signing_rejected,
                    "frames_in": c.frames_in,
                    "setup": setup,
                }),
            });
        }
        if let Some(rec) = self.recorder.as_mut() {
            for r in record {
                if let Err(e) = rec.record_event(now_s, r) {
                    tracing::warn!(error = %e, "event log write failed");
                }
            }
        }
    }

    /// A command naming another site's vehicles goes to that site (its
    /// reply answers the request); any other is the mission's (`Some`).
    fn route_command(&mut self, req: CommandRequest) -> Option<CommandRequest> {
        let Some((site, fwd)) = ForwardedCommand::of(&req.command) else { return Some(req) };
        let Some(cluster) = &self.cluster else {
            let e = crate::api::status::CommandError::unknown(format!(
                "no site {site}: this mission has no [cluster] table"
            ));
            let _ = req.reply.send(Err(e));
            return None;
        };
        if site == cluster.site() {
            return Some(req);
        }
        if let Err(e) = self.mission.site_reachable(&site) {
            let _ = req.reply.send(Err(e));
            return None;
        }
        tracing::info!(site = %site, op = %fwd.op, uavs = ?fwd.uavs, "command forwarded to its owner site");
        cluster.forward(site, fwd, req.reply, &self.tracker);
        None
    }

    /// This tick's state message to the other sites.
    fn publish_site(&mut self, now_s: f64) {
        let Some(c) = &self.cluster else { return };
        self.seq += 1;
        c.publish(&SiteMessage {
            site: c.site().to_string(),
            boot_us: self.boot_us,
            seq: self.seq,
            t_s: now_s,
            sent_unix_us: super::cluster::unix_us(),
            hash: self.hash.clone(),
            vehicles: self.mission.site_vehicles(),
            groups: self.mission.site_groups(),
        });
    }

    /// Says each mission event once, everywhere it goes (the log, the quiet
    /// terminal, the API and the live view, `events.jsonl`), then records
    /// the controller's own events and sends the status.
    fn publish(&mut self, events: Vec<MissionEvent>, swarm_events: Vec<crate::report::Event>, now_s: f64) {
        for e in events {
            match e.kind.importance() {
                Importance::Alarm => tracing::warn!(uav = e.uav, kind = %e.kind, "{}", e.detail),
                Importance::Routine => tracing::debug!(uav = e.uav, kind = %e.kind, "{}", e.detail),
                Importance::Progress | Importance::Notable => {
                    tracing::info!(uav = e.uav, kind = %e.kind, "{}", e.detail)
                }
            }
            if self.opts.status_line && crate::logging::quiet() && e.kind.importance().shown() {
                // Above the status line, which the next tick redraws.
                let uav = e.uav.map(|u| format!(" UAV {u}")).unwrap_or_default();
                eprintln!("\r\x1b[K{:>7.1} s  {}{uav}: {}", e.t_s, e.kind, e.detail);
            }
            if let Some(rec) = self.recorder.as_mut() {
                for r in super::mission::records(&e) {
                    if let Err(err) = rec.record_event(e.t_s, r) {
                        tracing::warn!(error = %err, "event log write failed");
                    }
                }
            }
            let _ = self.events_tx.send(e.clone());
            self.events.push(e);
        }
        if let Some(rec) = self.recorder.as_mut() {
            for r in swarm_events {
                if let Err(e) = rec.record_event(now_s, r) {
                    tracing::warn!(error = %e, "event log write failed");
                }
            }
        }
        let mut st = self.mission.status();
        st.link = self.transport.counters();
        st.forwards = self.transport.forward_status();
        let _ = self.status_tx.send(st);
    }
}

/// One line of live status: phase, time, then per vehicle its state and
/// distance to target.
pub fn status_line(s: &Status) -> String {
    let mut line = format!("[{:>6.1}s {}]", s.mission.t_s, s.mission.phase);
    for v in &s.vehicles {
        let d = v.distance_to_target_m.map(|d| format!("{d:.0}m")).unwrap_or_else(|| "-".into());
        let link = if v.link.lost {
            "LOST"
        } else if v.link.stale {
            "stale"
        } else {
            "ok"
        };
        match &v.site {
            Some(site) => line.push_str(&format!(" #{site}/{} {} {} {}", v.sysid, v.state, link, d)),
            None => line.push_str(&format!(" #{} {} {} {}", v.sysid, v.state, link, d)),
        }
    }
    line.push_str(&format!(" | groups {}", s.groups.len()));
    if s.mission.separation_breaches > 0 {
        line.push_str(&format!(" | BREACHES {}", s.mission.separation_breaches));
    }
    line
}
