//! The tokio glue: one task and one UDP socket per built-in vehicle.
//!
//! Transport as real ArduPilot SITL's `udpclient`: the vehicle binds its own
//! port, sends to a configured GCS address and accepts datagrams only from
//! there ([`EmulatedTransport::Client`]). [`EmulatedTransport::Listen`] is the other way
//! round (the vehicle binds, the GCS sends first, replies go to the last
//! sender), for a commander configured with `udpout`.
//!
//! Embeddable: [`EmulatedFleet::spawn`] starts the vehicles in the caller's runtime
//! and returns handles that read each vehicle's true state and inject
//! faults by hand (cut, crash, restart, pilot takeover) on top of the
//! scheduled ones.

use super::fault::{FaultConfig, FaultCounters, LinkFaults};
use super::vehicle::{EmulatedVehicle, VehicleCounters, VehicleSpec};
use crate::autopilot::Autopilot;
use crate::clock::ScaledClock;
use crate::frame::{Geodetic, Vec3};
use std::net::SocketAddr;
use std::time::Duration;
use tokio::net::UdpSocket;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// How a vehicle's socket meets the GCS.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EmulatedTransport {
    /// Like SITL `udpclient`: bind `bind`, send to `gcs`, accept only from
    /// `gcs` (the commander listens: `udpin`).
    Client {
        /// Our own address (port 0: any free port).
        bind: SocketAddr,
        /// Where the GCS listens.
        gcs: SocketAddr,
    },
    /// Bind `bind` and wait: the GCS sends first (the commander's `udpout`);
    /// replies go to the last sender.
    Listen {
        /// Our own address.
        bind: SocketAddr,
    },
}

impl EmulatedTransport {
    /// The address the vehicle binds.
    pub fn bind(&self) -> SocketAddr {
        match *self {
            EmulatedTransport::Client { bind, .. } | EmulatedTransport::Listen { bind } => bind,
        }
    }
}

/// Everything one built-in vehicle needs.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatedVehicleConfig {
    /// Identity and autopilot behaviour.
    pub spec: VehicleSpec,
    /// Socket set-up.
    pub transport: EmulatedTransport,
    /// Faults, steady and scheduled (times in fleet seconds).
    pub faults: FaultConfig,
    /// Seed of this vehicle's fault randomness.
    pub seed: u64,
}

/// A whole fleet.
#[derive(Debug, Clone)]
pub struct EmulatedFleetConfig {
    /// The vehicles; sysids must differ.
    pub vehicles: Vec<EmulatedVehicleConfig>,
    /// The clock every vehicle runs on (share it with the commander for a
    /// sped-up run).
    pub clock: ScaledClock,
}

/// Why a fleet did not start.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    /// A socket could not be bound.
    #[error("vehicle sysid {sysid}: cannot bind UDP {addr}: {source}")]
    Bind {
        /// Vehicle.
        sysid: u8,
        /// Address asked for.
        addr: SocketAddr,
        /// The OS error.
        source: std::io::Error,
    },
    /// Two vehicles with one sysid on one fleet.
    #[error("sysid {0} used by two vehicles")]
    DuplicateSysid(u8),
    /// A fault configuration out of range.
    #[error("vehicle sysid {sysid}: {source}")]
    Fault {
        /// Vehicle.
        sysid: u8,
        /// What is wrong.
        source: super::fault::FaultError,
    },
    /// A configuration file or option is wrong.
    #[error("{0}")]
    Config(String),
}

/// What a vehicle is doing, as ground truth (not what it reports).
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatedVehicleState {
    /// Fleet time of this snapshot, s.
    pub time_s: f64,
    /// Whether the vehicle's "process" is running (false after a crash).
    pub running: bool,
    /// HEARTBEAT.custom_mode.
    pub custom_mode: u32,
    /// Armed.
    pub armed: bool,
    /// On the ground.
    pub landed: bool,
    /// Position in its EKF frame, NED m.
    pub local_position: Vec3,
    /// True position.
    pub geodetic: Geodetic,
    /// The EKF origin once set.
    pub ekf_origin: Option<Geodetic>,
    /// Where the GCS was last heard from (listen mode) or the configured GCS.
    pub peer: Option<SocketAddr>,
    /// The autopilot model's counters.
    pub counters: VehicleCounters,
    /// Fault counters, GCS -> vehicle.
    pub faults_in: FaultCounters,
    /// Fault counters, vehicle -> GCS.
    pub faults_out: FaultCounters,
    /// Datagrams from addresses other than the GCS (client mode), dropped.
    pub unknown_sender: u64,
}

#[derive(Debug, Clone, Copy)]
enum Control {
    PilotTakeover,
    GpsLoss,
    SetBattery(f64),
    SetCut(bool),
    Crash,
    Restart,
}

/// A running built-in vehicle.
#[derive(Debug, Clone)]
pub struct VehicleHandle {
    /// MAVLink system id.
    pub sysid: u8,
    /// Which autopilot it imitates.
    pub autopilot: Autopilot,
    /// The address its socket is bound to (where a `udpout` GCS sends).
    pub local_addr: SocketAddr,
    /// Its home (= its EKF origin unless a GCS set another).
    pub home: Geodetic,
    state: watch::Receiver<EmulatedVehicleState>,
    control: mpsc::UnboundedSender<Control>,
}

impl VehicleHandle {
    /// The latest ground-truth snapshot.
    pub fn state(&self) -> EmulatedVehicleState {
        self.state.borrow().clone()
    }

    /// A pilot takes over on RC now (LOITER / AUTO.LOITER).
    pub fn pilot_takeover(&self) {
        let _ = self.control.send(Control::PilotTakeover);
    }

    /// Its GPS fails now (see [`EmulatedVehicle::gps_loss`](super::vehicle::EmulatedVehicle::gps_loss)).
    pub fn gps_loss(&self) {
        let _ = self.control.send(Control::GpsLoss);
    }

    /// Sets its battery's charge, percent.
    pub fn set_battery(&self, pct: f64) {
        let _ = self.control.send(Control::SetBattery(pct));
    }

    /// Cuts (true) or restores (false) the link by hand.
    pub fn set_link_cut(&self, cut: bool) {
        let _ = self.control.send(Control::SetCut(cut));
    }

    /// Crashes the vehicle: it stops answering until [`restart`](Self::restart).
    pub fn crash(&self) {
        let _ = self.control.send(Control::Crash);
    }

    /// Boots a crashed vehicle again from scratch (landed, disarmed, at its
    /// home, streams back to the autopilot's defaults).
    pub fn restart(&self) {
        let _ = self.control.send(Control::Restart);
    }

    /// Waits until `pred` holds on a snapshot, at most `timeout` of wall time.
    pub async fn wait_for(
        &self,
        timeout: Duration,
        pred: impl Fn(&EmulatedVehicleState) -> bool,
    ) -> Option<EmulatedVehicleState> {
        let mut rx = self.state.clone();
        let fut = async {
            loop {
                {
                    let s = rx.borrow_and_update();
                    if pred(&s) {
                        return Some(s.clone());
                    }
                }
                if rx.changed().await.is_err() {
                    return None;
                }
            }
        };
        tokio::time::timeout(timeout, fut).await.ok().flatten()
    }
}

/// A running fleet of built-in vehicles.
#[derive(Debug)]
pub struct EmulatedFleet {
    handles: Vec<VehicleHandle>,
    tracker: TaskTracker,
    clock: ScaledClock,
}

impl EmulatedFleet {
    /// Binds every vehicle's socket and starts its task; the tasks stop when
    /// `cancel` is cancelled.
    pub async fn spawn(
        config: EmulatedFleetConfig,
        cancel: CancellationToken,
    ) -> Result<EmulatedFleet, SitlError> {
        let mut seen = std::collections::HashSet::new();
        for v in &config.vehicles {
            if !seen.insert(v.spec.sysid) {
                return Err(SitlError::DuplicateSysid(v.spec.sysid));
            }
            v.faults.validate().map_err(|source| SitlError::Fault { sysid: v.spec.sysid, source })?;
        }
        let mut sockets = Vec::with_capacity(config.vehicles.len());
        for v in &config.vehicles {
            let addr = v.transport.bind();
            let sock = UdpSocket::bind(addr).await.map_err(|source| SitlError::Bind {
                sysid: v.spec.sysid,
                addr,
                source,
            })?;
            sockets.push(sock);
        }
        let tracker = TaskTracker::new();
        let clock = config.clock;
        let unix_us = crate::link::udp::unix_us();
        let mut handles = Vec::with_capacity(sockets.len());
        for (mut v, sock) in config.vehicles.into_iter().zip(sockets) {
            let local_addr = sock.local_addr().map_err(|source| SitlError::Bind {
                sysid: v.spec.sysid,
                addr: v.transport.bind(),
                source,
            })?;
            v.spec.signing_base_unix_us = unix_us;
            let (state_tx, state_rx) = watch::channel(initial_state(&v));
            let (ctl_tx, ctl_rx) = mpsc::unbounded_channel();
            handles.push(VehicleHandle {
                sysid: v.spec.sysid,
                autopilot: v.spec.autopilot,
                local_addr,
                home: v.spec.home,
                state: state_rx,
                control: ctl_tx,
            });
            tracing::info!(sysid = v.spec.sysid, autopilot = ?v.spec.autopilot, %local_addr,
                transport = ?v.transport, "built-in vehicle up");
            tracker.spawn(run_vehicle(v, sock, clock, cancel.clone(), ctl_rx, state_tx));
        }
        tracker.close();
        Ok(EmulatedFleet { handles, tracker, clock })
    }

    /// The vehicles, in configuration order.
    pub fn handles(&self) -> &[VehicleHandle] {
        &self.handles
    }

    /// The fleet's clock.
    pub fn clock(&self) -> ScaledClock {
        self.clock
    }

    /// Waits for every vehicle task to end (after the cancel token fired).
    pub async fn join(self) {
        self.tracker.wait().await;
    }
}

fn initial_state(v: &EmulatedVehicleConfig) -> EmulatedVehicleState {
    EmulatedVehicleState {
        time_s: 0.0,
        running: true,
        custom_mode: 0,
        armed: false,
        landed: true,
        local_position: Vec3::zeros(),
        geodetic: v.spec.home,
        ekf_origin: None,
        peer: match v.transport {
            EmulatedTransport::Client { gcs, .. } => Some(gcs),
            EmulatedTransport::Listen { .. } => None,
        },
        counters: VehicleCounters::default(),
        faults_in: FaultCounters::default(),
        faults_out: FaultCounters::default(),
        unknown_sender: 0,
    }
}

/// One built-in vehicle's loop state beside its socket: the vehicle (none
/// while crashed), its link's faults each way, its GCS, and the faults and
/// operator controls due.
struct Runner {
    cfg: EmulatedVehicleConfig,
    vehicle: Option<EmulatedVehicle>,
    inbound: LinkFaults,
    outbound: LinkFaults,
    /// The GCS a client vehicle sends to (and only hears from).
    client_gcs: Option<SocketAddr>,
    /// Where its frames go: the client's GCS, or the last sender heard.
    peer: Option<SocketAddr>,
    pilot_times: Vec<f64>,
    pilot_next: usize,
    gps_times: Vec<f64>,
    gps_next: usize,
    manual_cut: bool,
    manual_crash: bool,
    unknown_sender: u64,
    last_publish: f64,
    pending_pilot: bool,
    pending_gps: bool,
    pending_battery: Option<f64>,
}

impl Runner {
    fn new(cfg: EmulatedVehicleConfig, now: f64) -> Self {
        let inbound = LinkFaults::new(cfg.faults.clone(), cfg.seed.wrapping_mul(2).wrapping_add(1));
        let outbound = LinkFaults::new(cfg.faults.clone(), cfg.seed.wrapping_mul(2).wrapping_add(2));
        let (client_gcs, peer) = match cfg.transport {
            EmulatedTransport::Client { gcs, .. } => (Some(gcs), Some(gcs)),
            EmulatedTransport::Listen { .. } => (None, None),
        };
        let pilot_times = cfg.faults.pilot_times();
        let pilot_next = pilot_times.iter().position(|t| *t > now).unwrap_or(pilot_times.len());
        let gps_times = cfg.faults.gps_loss_times();
        let gps_next = gps_times.iter().position(|t| *t > now).unwrap_or(gps_times.len());
        Self {
            vehicle: Some(EmulatedVehicle::new(cfg.spec.clone(), now)),
            cfg,
            inbound,
            outbound,
            client_gcs,
            peer,
            pilot_times,
            pilot_next,
            gps_times,
            gps_next,
            manual_cut: false,
            manual_crash: false,
            unknown_sender: 0,
            last_publish: f64::NEG_INFINITY,
            pending_pilot: false,
            pending_gps: false,
            pending_battery: None,
        }
    }

    /// The next thing due: the vehicle's own deadline, a delayed datagram,
    /// a garbage burst, a scheduled pilot takeover or GPS loss; at most
    /// 0.25 s away.
    fn wake_s(&self, now: f64) -> f64 {
        [
            self.vehicle.as_ref().map(|v| v.next_deadline_s(now)),
            self.inbound.next_due_s(),
            self.outbound.next_due_s(),
            self.outbound.next_garbage_s(now),
            self.pilot_times.get(self.pilot_next).copied(),
            self.gps_times.get(self.gps_next).copied(),
        ]
        .into_iter()
        .flatten()
        .fold(now + 0.25, f64::min)
    }

    fn dead(&self, now: f64) -> bool {
        self.manual_crash || self.cfg.faults.is_crashed(now)
    }

    /// A datagram from `from`: taken in unless the vehicle is down or cut, or
    /// (a client) it is not from its GCS.
    fn on_datagram(&mut self, now: f64, datagram: &[u8], from: SocketAddr) {
        if self.client_gcs.is_some_and(|g| from != g) {
            self.unknown_sender += 1;
        } else if !self.dead(now) && !self.manual_cut {
            if self.client_gcs.is_none() && !self.cfg.faults.is_cut(now) {
                self.peer = Some(from);
            }
            self.inbound.submit(now, datagram.to_vec());
        }
    }

    /// An operator's control from the fleet's handle.
    fn on_control(&mut self, c: Control) {
        match c {
            Control::PilotTakeover => self.pending_pilot = true,
            Control::GpsLoss => self.pending_gps = true,
            Control::SetBattery(p) => self.pending_battery = Some(p),
            Control::SetCut(c) => self.manual_cut = c,
            Control::Crash => self.manual_crash = true,
            Control::Restart => {
                self.manual_crash = false;
                self.vehicle = None;
            }
        }
    }

    /// The vehicle's step (booted again after a crash ends), with the
    /// faults and controls due; what it sends, faults applied.
    fn advance(&mut self, now: f64) -> Vec<Vec<u8>> {
        let sysid = self.cfg.spec.sysid;
        if self.dead(now) {
            if self.vehicle.take().is_some() {
                tracing::info!(sysid, "built-in vehicle crashed");
            }
        } else {
            let v = self.vehicle.get_or_insert_with(|| {
                tracing::info!(sysid, "built-in vehicle boots");
                EmulatedVehicle::new(self.cfg.spec.clone(), now)
            });
            while self.pilot_times.get(self.pilot_next).is_some_and(|t| *t <= now) {
                self.pilot_next += 1;
                self.pending_pilot = true;
            }
            while self.gps_times.get(self.gps_next).is_some_and(|t| *t <= now) {
                self.gps_next += 1;
                self.pending_gps = true;
            }
            if std::mem::take(&mut self.pending_gps) {
                tracing::info!(sysid, "GPS fails");
                v.gps_loss(now);
            }
            if let Some(pct) = self.pending_battery.take() {
                v.set_battery_pct(now, pct);
            }
            let pilot = std::mem::take(&mut self.pending_pilot);
            step_vehicle(v, now, &mut self.inbound, &mut self.outbound, pilot, self.manual_cut);
        }
        let mut to_send = self.outbound.garbage(now);
        to_send.extend(self.outbound.due(now));
        to_send
    }

    /// The state the fleet's handle reads, at most every 20 ms.
    fn publish(&mut self, now: f64, state_tx: &watch::Sender<EmulatedVehicleState>) {
        if now - self.last_publish < 0.02 {
            return;
        }
        self.last_publish = now;
        state_tx.send_modify(|s| {
            s.time_s = now;
            s.peer = self.peer;
            s.unknown_sender = self.unknown_sender;
            s.faults_in = self.inbound.counters;
            s.faults_out = self.outbound.counters;
            describe(s, self.vehicle.as_ref());
        });
    }
}

async fn run_vehicle(
    cfg: EmulatedVehicleConfig,
    sock: UdpSocket,
    clock: ScaledClock,
    cancel: CancellationToken,
    mut ctl_rx: mpsc::UnboundedReceiver<Control>,
    state_tx: watch::Sender<EmulatedVehicleState>,
) {
    let sysid = cfg.spec.sysid;
    let mut now = clock.now_s();
    let mut r = Runner::new(cfg, now);
    let mut buf = vec![0u8; 65_536];
    let mut ctl_open = true;
    loop {
        let wake = Duration::from_secs_f64(r.wake_s(now).max(0.0));
        tokio::select! {
            _ = cancel.cancelled() => break,
            got = sock.recv_from(&mut buf) => {
                now = clock.now_s();
                match got {
                    Ok((n, from)) => r.on_datagram(now, &buf[..n], from),
                    // ICMP port unreachable from an absent GCS shows up here.
                    Err(e) => tracing::trace!(sysid, error = %e, "recv"),
                }
            }
            _ = clock.sleep_until(wake) => {}
            c = ctl_rx.recv(), if ctl_open => match c {
                Some(c) => r.on_control(c),
                // Every handle dropped: keep flying until cancelled.
                None => ctl_open = false,
            },
        }
        now = clock.now_s();
        let to_send = r.advance(now);
        if let Some(p) = r.peer.filter(|_| !r.manual_cut) {
            for d in &to_send {
                if let Err(e) = sock.send_to(d, p).await {
                    tracing::trace!(sysid, error = %e, "send");
                }
            }
        }
        r.publish(now, &state_tx);
    }
    tracing::debug!(sysid, "built-in vehicle stopped");
}

/// One step of a running vehicle: the datagrams due in, a pilot's takeover
/// if one is due, its own advance, its output out (none while cut).
fn step_vehicle(
    v: &mut EmulatedVehicle,
    now: f64,
    inbound: &mut LinkFaults,
    outbound: &mut LinkFaults,
    pilot: bool,
    cut: bool,
) {
    for d in inbound.due(now) {
        v.handle_datagram(now, &d);
    }
    if pilot {
        tracing::info!(sysid = v.sysid(), "pilot takes over");
        v.pilot_takeover(now);
    }
    v.advance(now);
    for out in v.take_output() {
        if !cut {
            outbound.submit(now, out);
        }
    }
}

/// What the test or the operator sees of a built-in vehicle (`None`:
/// crashed, nothing running).
fn describe(s: &mut EmulatedVehicleState, vehicle: Option<&EmulatedVehicle>) {
    s.running = vehicle.is_some();
    if let Some(v) = vehicle {
        s.custom_mode = v.custom_mode();
        s.armed = v.armed();
        s.landed = v.landed();
        s.local_position = v.local_position();
        s.geodetic = v.geodetic();
        s.ekf_origin = v.ekf_origin();
        s.counters = v.counters();
    }
}
