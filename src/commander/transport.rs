//! UDP transport for the commander's sessions: one socket per distinct
//! endpoint, a sysid -> (socket, peer) reply table, datagrams checked and
//! split into frames by the link's [`Decoder`], every frame in and out
//! written to the tlog.
//!
//! ADAPTER: the link module owns the socket layer in the design; until its
//! tokio socket tasks land this small adapter carries the link's sans-I/O
//! sessions over `tokio::net::UdpSocket`s. It parses nothing itself (the
//! link's codec does) and keeps no vehicle state.

use super::config::{Endpoint, MissionConfig};
use crate::link::codec::{Decoder, SigningConfig};
use crate::link::session::Session;
use crate::link::tlog::TlogWriter;
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::Arc;
use tokio::net::UdpSocket;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// Errors of opening the vehicles' endpoints; each names the vehicle's key
/// and the endpoint.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A udpin address cannot be bound (in use, not local, privileged).
    #[error("{key} = \"{endpoint}\": cannot bind {addr}: {source}")]
    Bind {
        /// The config key, e.g. `vehicles[1].endpoint`.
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
}

struct Sock {
    socket: Arc<UdpSocket>,
    endpoint: Endpoint,
    decoder: Decoder,
}

/// Datagrams from every socket: (socket index, sender, bytes).
type Inbox = mpsc::Receiver<(usize, SocketAddr, Vec<u8>)>;

/// The open endpoints and the reply table.
pub struct Transport {
    socks: Vec<Sock>,
    inbox: Inbox,
    /// sysid -> (socket index, reply address).
    peers: BTreeMap<u8, (usize, SocketAddr)>,
    /// sysid -> socket index it is configured on.
    home: BTreeMap<u8, usize>,
    tlog: Option<TlogWriter>,
    unix_us_at_start: u64,
    /// Frames from a sysid not configured on that socket.
    pub unknown_sender: u64,
    /// Frames we had no reply address for, or whose send failed.
    pub dropped: u64,
    buf: Vec<crate::link::codec::Frame>,
    /// (sysid, socket) pairs already reported as heard on the wrong endpoint.
    reported: std::collections::BTreeSet<(u8, usize)>,
}

fn unix_us_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

impl Transport {
    /// Binds every endpoint of `cfg` and starts one receive task per socket
    /// (stopped by `cancel`). `tlog` receives every frame in and out.
    pub async fn open(
        cfg: &MissionConfig,
        signing: Option<SigningConfig>,
        tlog: Option<TlogWriter>,
        cancel: CancellationToken,
        tracker: &tokio_util::task::TaskTracker,
    ) -> Result<Self, TransportError> {
        let mut socks: Vec<Sock> = Vec::new();
        let mut home = BTreeMap::new();
        let mut peers = BTreeMap::new();
        for (i, v) in cfg.vehicles.iter().enumerate() {
            let key = format!("vehicles[{i}].endpoint");
            let idx = match socks.iter().position(|s| s.endpoint == v.endpoint) {
                Some(idx) => idx,
                None => {
                    let socket = match v.endpoint {
                        Endpoint::UdpIn(addr) => UdpSocket::bind(addr).await.map_err(|source| {
                            TransportError::Bind { key: key.clone(), endpoint: v.endpoint, addr, source }
                        })?,
                        Endpoint::UdpOut(addr) => {
                            let local: SocketAddr =
                                if addr.is_ipv4() { ([0, 0, 0, 0], 0).into() } else { ([0u16; 8], 0).into() };
                            let s = UdpSocket::bind(local).await.map_err(|source| TransportError::Bind {
                                key: key.clone(),
                                endpoint: v.endpoint,
                                addr: local,
                                source,
                            })?;
                            probe(&s, addr).await.map_err(|message| TransportError::Unreachable {
                                key: key.clone(),
                                endpoint: v.endpoint,
                                addr,
                                message,
                            })?;
                            s
                        }
                    };
                    let decoder = match &signing {
                        Some(sc) => Decoder::with_signing(sc.clone()),
                        None => Decoder::new(),
                    };
                    socks.push(Sock { socket: Arc::new(socket), endpoint: v.endpoint, decoder });
                    socks.len() - 1
                }
            };
            home.insert(v.sysid, idx);
            if let Endpoint::UdpOut(addr) = v.endpoint {
                peers.insert(v.sysid, (idx, addr));
            }
        }
        let (tx, inbox) = mpsc::channel(4096);
        for (idx, s) in socks.iter().enumerate() {
            let socket = s.socket.clone();
            let tx = tx.clone();
            let cancel = cancel.clone();
            tracker.spawn(async move {
                let mut buf = vec![0u8; 65_536];
                loop {
                    let r = tokio::select! {
                        _ = cancel.cancelled() => break,
                        r = socket.recv_from(&mut buf) => r,
                    };
                    match r {
                        Ok((n, from)) => {
                            // A full inbox drops (counted by the session as missing telemetry).
                            let _ = tx.try_send((idx, from, buf[..n].to_vec()));
                        }
                        Err(e) => {
                            // ICMP errors on unconnected sockets: keep listening.
                            tracing::debug!(error = %e, "udp receive error");
                            tokio::time::sleep(std::time::Duration::from_millis(5)).await;
                        }
                    }
                }
            });
        }
        Ok(Self {
            socks,
            inbox,
            peers,
            home,
            tlog,
            unix_us_at_start: unix_us_now(),
            unknown_sender: 0,
            dropped: 0,
            buf: Vec::new(),
            reported: Default::default(),
        })
    }

    /// UNIX time in microseconds when the transport opened (signing and tlog base).
    pub fn unix_us_at_start(&self) -> u64 {
        self.unix_us_at_start
    }

    /// Hands every datagram received since the last call to its vehicle's session.
    pub fn receive(&mut self, sessions: &mut BTreeMap<u8, Session>, now_s: f64) {
        while let Ok((idx, from, bytes)) = self.inbox.try_recv() {
            let Some(sock) = self.socks.get_mut(idx) else { continue };
            self.buf.clear();
            sock.decoder.decode_into(&bytes, &mut self.buf);
            for f in self.buf.drain(..) {
                if let Some(t) = &mut self.tlog {
                    let _ = t.write_frame(unix_us_now(), &f.raw);
                }
                let configured_here = self.home.get(&f.sysid) == Some(&idx);
                match sessions.get_mut(&f.sysid) {
                    Some(s) if configured_here => {
                        if matches!(sock.endpoint, Endpoint::UdpIn(_)) && f.compid != 190 {
                            self.peers.insert(f.sysid, (idx, from));
                        }
                        s.handle_frame(now_s, &f);
                    }
                    Some(_) => {
                        self.unknown_sender += 1;
                        if !self.reported.insert((f.sysid, idx)) {
                            continue;
                        }
                        tracing::warn!(
                            sysid = f.sysid,
                            endpoint = %sock.endpoint,
                            "sysid heard on an endpoint it is not configured on (two vehicles with one sysid?)"
                        );
                    }
                    None => {
                        self.unknown_sender += 1;
                        tracing::debug!(sysid = f.sysid, endpoint = %sock.endpoint, "frame from an unexpected sysid");
                    }
                }
            }
        }
    }

    /// Sends every frame the sessions have queued.
    pub fn transmit(&mut self, sessions: &mut BTreeMap<u8, Session>) {
        for (sysid, s) in sessions.iter_mut() {
            let frames = s.drain_transmit();
            let Some(&(idx, peer)) = self.peers.get(sysid) else {
                self.dropped += frames.len() as u64;
                continue;
            };
            let Some(sock) = self.socks.get(idx) else { continue };
            for f in frames {
                if let Some(t) = &mut self.tlog {
                    let _ = t.write_frame(unix_us_now(), &f);
                }
                if sock.socket.try_send_to(&f, peer).is_err() {
                    self.dropped += 1;
                }
            }
        }
    }

    /// Flushes the tlog.
    pub fn flush(&mut self) {
        if let Some(t) = &mut self.tlog {
            let _ = t.flush();
        }
    }
}

/// Sends an empty datagram to `addr` from a connected clone and waits
/// briefly for an ICMP port-unreachable (which Linux reports on connected
/// UDP sockets as ConnectionRefused).
async fn probe(socket: &UdpSocket, addr: SocketAddr) -> Result<(), String> {
    let local: SocketAddr = if addr.is_ipv4() { ([0, 0, 0, 0], 0).into() } else { ([0u16; 8], 0).into() };
    let probe = UdpSocket::bind(local).await.map_err(|e| e.to_string())?;
    probe.connect(addr).await.map_err(|e| e.to_string())?;
    let _ = socket;
    // A zero-length datagram is ignored by every MAVLink parser.
    probe.send(&[]).await.map_err(|e| e.to_string())?;
    let mut b = [0u8; 16];
    match tokio::time::timeout(std::time::Duration::from_millis(150), probe.recv(&mut b)).await {
        Ok(Err(e)) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
            Err("nothing listens there (ICMP port unreachable)".into())
        }
        _ => Ok(()),
    }
}
