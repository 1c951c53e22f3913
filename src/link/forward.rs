//! Forward endpoints: a ground station (QGroundControl, MAVProxy) beside
//! swarmcore, as a MAVLink router would serve it.
//!
//! Every frame accepted from a vehicle is copied, byte for byte (signature
//! included), to each forward endpoint; every frame from a forward endpoint
//! goes, unchanged, to the vehicle its `target_system` names (to every
//! vehicle when it names none or 0, e.g. the GCS's HEARTBEAT). The GCS's
//! frames never reach a [`super::Session`]: they are the GCS's business with
//! the vehicle, and a mode change they cause is seen by our session in the
//! vehicle's own HEARTBEAT, as a preemption.
//!
//! Nothing here may slow the control loop: the loop only copies a frame into
//! a bounded queue per endpoint (full: dropped and counted); one task per
//! endpoint owns its socket, sends without waiting (`try_send`), counts send
//! errors (an absent udpout peer answers ICMP port unreachable, which a
//! connected UDP socket reports as ECONNREFUSED) and queues what the GCS
//! sends for the loop, again bounded.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use mavlink::Message;
use tokio::net::UdpSocket;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::codec::{Decoder, Frame};
use super::endpoint::EndpointSpec;

/// Frames queued per forward endpoint towards its GCS before new ones are dropped.
const QUEUE_TO_GCS: usize = 1024;
/// Datagrams from all GCSs queued for the control loop before new ones are dropped.
const QUEUE_FROM_GCS: usize = 1024;

/// Errors of opening the forward endpoints; each names the entry.
#[derive(Debug, thiserror::Error)]
pub enum ForwardError {
    /// The socket could not be bound (or connected, for udpout).
    #[error("forward[{index}].endpoint = \"{endpoint}\": cannot open {addr}: {source}")]
    Open {
        /// Index of the `[[forward]]` entry.
        index: usize,
        /// The endpoint as configured.
        endpoint: EndpointSpec,
        /// The address bound or connected to.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
}

/// One forward endpoint's counters, as `GET /v1/status` shows them.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ForwardStatus {
    /// The endpoint as configured (`udpout:127.0.0.1:14570`).
    pub endpoint: String,
    /// Vehicle frames sent to the GCS.
    pub frames_out: u64,
    /// Valid frames received from the GCS (each sent on to its vehicle(s)).
    pub frames_in: u64,
    /// Frames not forwarded: a queue full, no GCS address yet (udpin), a
    /// GCS frame for a vehicle we have no link to, unparseable, or one
    /// carrying a vehicle's own sysid (a routing loop).
    pub dropped: u64,
    /// Socket errors (ECONNREFUSED from an absent GCS, a full send buffer).
    pub errors: u64,
    /// Where the GCS is: the udpout address, or the address a udpin
    /// endpoint learned from the GCS's first datagram (null before).
    pub peer: Option<String>,
    /// Wall-clock seconds since the GCS last sent anything (null: never).
    pub last_in_age_s: Option<f64>,
}

/// Counters shared by the control loop and an endpoint's task.
#[derive(Default)]
struct Shared {
    frames_out: AtomicU64,
    frames_in: AtomicU64,
    dropped: AtomicU64,
    errors: AtomicU64,
    peer: Mutex<Option<SocketAddr>>,
    last_in: Mutex<Option<Instant>>,
}

impl Shared {
    fn count(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }

    fn peer(&self) -> Option<SocketAddr> {
        *self.peer.lock().unwrap_or_else(|e| e.into_inner())
    }
}

struct Endpoint {
    spec: EndpointSpec,
    /// Taken by [`Forwarder::spawn`].
    socket: Option<UdpSocket>,
    /// Towards the endpoint's task (created by [`Forwarder::spawn`]).
    to_gcs: Option<mpsc::Sender<Vec<u8>>>,
    shared: Arc<Shared>,
    decoder: Decoder,
}

/// The forward endpoints of one commander: opened before anything flies,
/// their tasks spawned with the vehicles' receive thread.
pub struct Forwarder {
    endpoints: Vec<Endpoint>,
    from_gcs_tx: mpsc::Sender<(usize, Vec<u8>)>,
    from_gcs: mpsc::Receiver<(usize, Vec<u8>)>,
    scratch: Vec<Frame>,
}

/// Where a frame from a GCS goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GcsTarget {
    /// Every vehicle (no `target_system`, or 0).
    All,
    /// The vehicle with this sysid.
    Vehicle(u8),
}

impl Forwarder {
    /// Binds every endpoint (a udpout one from an ephemeral port, connected
    /// to its GCS so that ICMP errors are reported); errors name the entry.
    pub async fn open(specs: &[EndpointSpec]) -> Result<Self, ForwardError> {
        let mut endpoints = Vec::new();
        for (index, &spec) in specs.iter().enumerate() {
            let open_err = |addr, source| ForwardError::Open { index, endpoint: spec, addr, source };
            let (socket, peer) = match spec {
                EndpointSpec::UdpIn(a) => (UdpSocket::bind(a).await.map_err(|e| open_err(a, e))?, None),
                EndpointSpec::UdpOut(a) => {
                    let local: SocketAddr =
                        if a.is_ipv4() { ([0, 0, 0, 0], 0).into() } else { ([0u16; 8], 0).into() };
                    let s = UdpSocket::bind(local).await.map_err(|e| open_err(local, e))?;
                    s.connect(a).await.map_err(|e| open_err(a, e))?;
                    (s, Some(a))
                }
            };
            let shared = Arc::new(Shared { peer: Mutex::new(peer), ..Shared::default() });
            endpoints.push(Endpoint {
                spec,
                socket: Some(socket),
                to_gcs: None,
                shared,
                decoder: Decoder::new(),
            });
        }
        let (from_gcs_tx, from_gcs) = mpsc::channel(QUEUE_FROM_GCS);
        Ok(Self { endpoints, from_gcs_tx, from_gcs, scratch: Vec::new() })
    }

    /// True when no endpoint is configured.
    pub fn is_empty(&self) -> bool {
        self.endpoints.is_empty()
    }

    /// Local addresses of the endpoints, in config order (tests bind port 0).
    pub fn local_addrs(&self) -> Vec<Option<SocketAddr>> {
        self.endpoints.iter().map(|e| e.socket.as_ref().and_then(|s| s.local_addr().ok())).collect()
    }

    /// Starts one task per endpoint (stopped by `cancel`).
    pub fn spawn(&mut self, tracker: &TaskTracker, cancel: CancellationToken) {
        for (idx, ep) in self.endpoints.iter_mut().enumerate() {
            let Some(socket) = ep.socket.take() else { continue };
            let (tx, rx) = mpsc::channel(QUEUE_TO_GCS);
            ep.to_gcs = Some(tx);
            let task = EndpointTask {
                idx,
                udpin: matches!(ep.spec, EndpointSpec::UdpIn(_)),
                socket,
                shared: ep.shared.clone(),
                to_loop: self.from_gcs_tx.clone(),
            };
            tracker.spawn(task.run(rx, cancel.clone()));
        }
    }

    /// Queues one vehicle frame, as received, for every endpoint (never
    /// waits: a full queue drops the frame and counts it).
    pub fn offer(&self, raw: &[u8]) {
        for ep in &self.endpoints {
            match &ep.to_gcs {
                Some(tx) if tx.try_send(raw.to_vec()).is_ok() => {}
                _ => Shared::count(&ep.shared.dropped, 1),
            }
        }
    }

    /// Drains what the GCSs sent since the last call: each valid frame with
    /// where it goes. `is_vehicle` tells our vehicles' sysids (a GCS frame
    /// carrying one is a routing loop and is dropped). `send` returns how
    /// many vehicles it reached; a frame that reached none is counted as
    /// dropped.
    pub fn drain_from_gcs(
        &mut self,
        is_vehicle: &dyn Fn(u8) -> bool,
        send: &mut dyn FnMut(GcsTarget, &[u8]) -> usize,
    ) {
        let mut frames = std::mem::take(&mut self.scratch);
        while let Ok((idx, data)) = self.from_gcs.try_recv() {
            let Some(ep) = self.endpoints.get_mut(idx) else { continue };
            frames.clear();
            let before = ep.decoder.counters;
            ep.decoder.decode_into(&data, &mut frames);
            let after = ep.decoder.counters;
            let bad = (after.bad_crc - before.bad_crc)
                + (after.unparseable - before.unparseable)
                + (after.unknown_message - before.unknown_message);
            Shared::count(&ep.shared.dropped, bad);
            for f in frames.drain(..) {
                Shared::count(&ep.shared.frames_in, 1);
                if is_vehicle(f.sysid) {
                    Shared::count(&ep.shared.dropped, 1);
                    continue;
                }
                let target = match f.message.target_system_id() {
                    None | Some(0) => GcsTarget::All,
                    Some(s) => GcsTarget::Vehicle(s),
                };
                if send(target, &f.raw) == 0 {
                    Shared::count(&ep.shared.dropped, 1);
                }
            }
        }
        self.scratch = frames;
    }

    /// Every endpoint's counters, in config order.
    pub fn status(&self) -> Vec<ForwardStatus> {
        self.endpoints
            .iter()
            .map(|ep| {
                let s = &ep.shared;
                let last_in = *s.last_in.lock().unwrap_or_else(|e| e.into_inner());
                ForwardStatus {
                    endpoint: ep.spec.to_string(),
                    frames_out: s.frames_out.load(Ordering::Relaxed),
                    frames_in: s.frames_in.load(Ordering::Relaxed),
                    dropped: s.dropped.load(Ordering::Relaxed),
                    errors: s.errors.load(Ordering::Relaxed),
                    peer: s.peer().map(|p| p.to_string()),
                    last_in_age_s: last_in.map(|t| t.elapsed().as_secs_f64()),
                }
            })
            .collect()
    }
}

/// One endpoint's socket task: sends what the loop queued, hands what the
/// GCS sends to the loop.
struct EndpointTask {
    idx: usize,
    udpin: bool,
    socket: UdpSocket,
    shared: Arc<Shared>,
    to_loop: mpsc::Sender<(usize, Vec<u8>)>,
}

impl EndpointTask {
    async fn run(self, mut rx: mpsc::Receiver<Vec<u8>>, cancel: CancellationToken) {
        let mut buf = vec![0u8; 65_536];
        loop {
            tokio::select! {
                _ = cancel.cancelled() => break,
                frame = rx.recv() => match frame {
                    Some(f) => self.send(&f),
                    None => break,
                },
                r = self.socket.recv_from(&mut buf) => match r {
                    Ok((n, from)) => self.received(&buf[..n], from),
                    Err(e) => {
                        // ECONNREFUSED from an absent udpout GCS lands here
                        // or on the next send, once per ICMP error.
                        Shared::count(&self.shared.errors, 1);
                        tracing::debug!(error = %e, "forward endpoint receive error");
                        tokio::time::sleep(Duration::from_millis(5)).await;
                    }
                },
            }
        }
    }

    fn send(&self, frame: &[u8]) {
        let r = if self.udpin {
            match self.shared.peer() {
                Some(p) => self.socket.try_send_to(frame, p),
                None => {
                    // No GCS has spoken yet: nowhere to send.
                    Shared::count(&self.shared.dropped, 1);
                    return;
                }
            }
        } else {
            self.socket.try_send(frame)
        };
        match r {
            Ok(_) => Shared::count(&self.shared.frames_out, 1),
            Err(e) => {
                Shared::count(&self.shared.errors, 1);
                tracing::trace!(error = %e, "forward send failed");
            }
        }
    }

    fn received(&self, data: &[u8], from: SocketAddr) {
        *self.shared.last_in.lock().unwrap_or_else(|e| e.into_inner()) = Some(Instant::now());
        if self.udpin {
            // As MAVProxy's udpin: answer whoever spoke last.
            let mut peer = self.shared.peer.lock().unwrap_or_else(|e| e.into_inner());
            if *peer != Some(from) {
                tracing::info!(endpoint = self.idx, gcs = %from, "forward endpoint: GCS heard");
                *peer = Some(from);
            }
        }
        if self.to_loop.try_send((self.idx, data.to_vec())).is_err() {
            Shared::count(&self.shared.dropped, 1);
        }
    }
}
