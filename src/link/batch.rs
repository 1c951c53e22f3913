//! Batched UDP for the link's sockets: many datagrams per system call, and
//! one thread wake-up for many datagrams.
//!
//! Receiving uses `quinn-udp` (`recvmmsg` on Linux, up to
//! [`quinn_udp::BATCH_SIZE`] datagrams a call, and UDP GRO where the kernel
//! coalesces: one buffer then holds several datagrams of `stride` bytes from
//! one sender, split here). Sending queues one endpoint's frames and hands
//! them to `sendmmsg` (through `nix`) in one call: quinn-udp sends one
//! address per call (GSO only joins equal-size segments to the same
//! destination), and a tick's setpoints go to as many addresses as there
//! are vehicles. Elsewhere than Linux both fall back to one datagram a call.
//!
//! The sockets are plain non-blocking `std` sockets, deliberately not
//! registered with tokio's reactor: an edge-triggered epoll registration
//! wakes a parked runtime thread on every datagram that arrives, even while
//! the receiving task sleeps to let datagrams gather (a strace of the fleet
//! bench: ~4 500 `epoll_wait` returns a second for ~23 000 datagrams, the
//! same with a 2 ms or a 10 ms gather). A [`ReceivePump`] thread instead
//! blocks in `poll(2)`, sleeps [`RECV_GATHER`](super::udp::RECV_GATHER)
//! once something came, and drains every socket: one wake-up per gather,
//! whatever the rate.
//!
//! No `unsafe` here: the crates wrap the system calls.

use std::io::{self, IoSliceMut};
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsFd;
use std::sync::Arc;
use std::time::Duration;

/// One datagram queued to send: its bytes and where to.
type Frame<'a> = (&'a [u8], SocketAddr);

/// Told of each datagram sent: its bytes, where to, and how it went.
pub type Sent<'a> = dyn FnMut(&[u8], SocketAddr, io::Result<()>) + 'a;

use quinn_udp::{RecvMeta, UdpSocketState, BATCH_SIZE};

/// Largest UDP payload: one receive slot holds any datagram (or one GRO
/// train, which the kernel also caps at 64 KiB).
const SLOT: usize = 65_536;

/// Most datagrams one `sendmmsg` call takes (Linux caps a call at 1024).
const SEND_CHUNK: usize = 256;

/// Longest a [`ReceivePump`] waits in `poll(2)`, milliseconds, before it
/// looks whether it should stop: the bound on how long a cancelled link
/// keeps its thread.
const POLL_CHECK_MS: u16 = 100;

/// Pause after a receive error (an ICMP error on a `udpout` socket whose
/// peer is not up yet), so an error repeating at once is not a busy loop.
const ERROR_PAUSE: Duration = Duration::from_millis(10);

/// Datagrams back to back in one reused buffer, each with its peer address
/// (no allocation per datagram once warm): a receive batch, or a send queue.
#[derive(Default)]
pub struct Datagrams {
    bytes: Vec<u8>,
    /// (end offset in `bytes`, peer) of each datagram, in order.
    ends: Vec<(usize, SocketAddr)>,
}

impl Datagrams {
    /// Appends one datagram.
    pub fn push(&mut self, data: &[u8], peer: SocketAddr) {
        self.bytes.extend_from_slice(data);
        self.ends.push((self.bytes.len(), peer));
    }

    /// Forgets every datagram (keeps the buffers).
    pub fn clear(&mut self) {
        self.bytes.clear();
        self.ends.clear();
    }

    /// How many datagrams are held.
    pub fn len(&self) -> usize {
        self.ends.len()
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.ends.is_empty()
    }

    /// The datagrams with their peers, in order.
    pub fn iter(&self) -> impl Iterator<Item = (&[u8], SocketAddr)> {
        let mut start = 0;
        self.ends.iter().map(move |&(end, peer)| {
            let d = &self.bytes[start..end];
            start = end;
            (d, peer)
        })
    }
}

/// Binds a non-blocking UDP socket for the link (not registered with any
/// async reactor: see the module notes).
pub fn bind_nonblocking(addr: SocketAddr) -> io::Result<UdpSocket> {
    let socket = UdpSocket::bind(addr)?;
    socket.set_nonblocking(true)?;
    Ok(socket)
}

/// One socket's batched receiver: quinn-udp's socket state and reused
/// buffers (allocated once; the kernel only touches what it fills).
pub struct BatchReceiver {
    state: UdpSocketState,
    buf: Vec<u8>,
    meta: Vec<RecvMeta>,
}

impl BatchReceiver {
    /// Prepares `socket` for batched receives (non-blocking, GRO asked for
    /// where the kernel has it).
    pub fn new(socket: &UdpSocket) -> io::Result<Self> {
        socket.set_nonblocking(true)?;
        let state = UdpSocketState::new(socket.into())?;
        #[cfg(target_os = "linux")]
        drop_unread_control_messages(socket);
        Ok(Self { state, buf: vec![0u8; SLOT * BATCH_SIZE], meta: vec![RecvMeta::default(); BATCH_SIZE] })
    }

    /// Receives every datagram waiting on `socket` now, up to about `max`
    /// (whole system-call batches), calling `each(bytes, sender)` for each in
    /// arrival order, and returns how many. Never waits: `WouldBlock` ends
    /// the drain. Another error is returned after the datagrams
    /// already handed over.
    pub fn drain(
        &mut self,
        socket: &UdpSocket,
        max: usize,
        each: &mut dyn FnMut(&[u8], SocketAddr),
    ) -> io::Result<usize> {
        let mut count = 0;
        while count < max {
            let n = {
                let mut slots = self.buf.chunks_mut(SLOT);
                let mut bufs: [IoSliceMut<'_>; BATCH_SIZE] =
                    std::array::from_fn(|_| IoSliceMut::new(slots.next().unwrap_or_default()));
                let state = &self.state;
                let meta = &mut self.meta;
                match state.recv(socket.into(), &mut bufs, meta) {
                    Ok(n) => n,
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                    Err(e) => return Err(e),
                }
            };
            for (m, slot) in self.meta.iter().zip(self.buf.chunks(SLOT)).take(n) {
                let data = &slot[..m.len.min(slot.len())];
                // GRO: `stride`-byte datagrams back to back, the last maybe shorter.
                let stride = if m.stride == 0 { data.len().max(1) } else { m.stride };
                for d in data.chunks(stride) {
                    each(d, m.addr);
                    count += 1;
                }
                if data.is_empty() {
                    each(data, m.addr); // a zero-length datagram is still one
                    count += 1;
                }
            }
            if n < BATCH_SIZE {
                // The socket held fewer than a full batch: it is empty now
                // (a datagram that came since waits for the next drain).
                break;
            }
        }
        Ok(count)
    }
}

/// Turns off the control messages that `UdpSocketState::new` asks the
/// kernel to attach to every datagram and the link never reads: the ECN
/// bits, the destination address and the receive time. (UDP GRO, which
/// the receive loop does use, stays.) In the fleet bench's profile the
/// kernel building them was about a tenth of a receive thread. A socket
/// option that cannot be turned off only keeps that cost: nothing read
/// depends on it.
#[cfg(target_os = "linux")]
fn drop_unread_control_messages(socket: &UdpSocket) {
    use nix::sys::socket::{setsockopt, sockopt};
    let fd = socket.as_fd();
    let v6 = socket.local_addr().is_ok_and(|a| a.is_ipv6());
    let mut failed = Vec::new();
    let mut off = |name: &'static str, r: nix::Result<()>| {
        if let Err(e) = r {
            failed.push(format!("{name}: {e}"));
        }
    };
    off("SO_TIMESTAMPNS", setsockopt(&fd, sockopt::ReceiveTimestampns, &false));
    if v6 {
        off("IPV6_RECVTCLASS", setsockopt(&fd, sockopt::Ipv6RecvTClass, &false));
        off("IPV6_RECVPKTINFO", setsockopt(&fd, sockopt::Ipv6RecvPacketInfo, &false));
    } else {
        off("IP_RECVTOS", setsockopt(&fd, sockopt::IpRecvTos, &false));
        off("IP_PKTINFO", setsockopt(&fd, sockopt::Ipv4PacketInfo, &false));
    }
    if !failed.is_empty() {
        tracing::debug!(options = ?failed, "control messages left on (they cost time, change nothing)");
    }
}

/// Frames queued for one socket, sent by [`SendQueue::flush`] in as few
/// system calls as the platform allows.
#[derive(Default)]
pub struct SendQueue {
    frames: Datagrams,
}

impl SendQueue {
    /// Queues one frame to `addr`.
    pub fn push(&mut self, data: &[u8], addr: SocketAddr) {
        self.frames.push(data, addr);
    }

    /// Whether nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Sends every queued frame in queue order (so per-destination order is
    /// kept) and empties the queue. `done(bytes, addr, result)` is called once
    /// per frame with whether it was sent: a frame that fails does not stop
    /// the ones after it (each is tried, as one `send_to` each would).
    pub fn flush(&mut self, socket: &UdpSocket, done: &mut Sent<'_>) {
        let frames: Vec<Frame<'_>> = self.frames.iter().collect();
        let mut next = 0;
        while next < frames.len() {
            let chunk = &frames[next..(next + SEND_CHUNK).min(frames.len())];
            match send_many(socket, chunk) {
                Ok(sent) if sent > 0 => {
                    for &(d, a) in &chunk[..sent] {
                        done(d, a, Ok(()));
                    }
                    next += sent;
                }
                Ok(_) => {
                    // Nothing sent and no error: count the first as failed and go on.
                    let (d, a) = chunk[0];
                    done(d, a, Err(io::Error::new(io::ErrorKind::WriteZero, "datagram not sent")));
                    next += 1;
                }
                Err(e) => {
                    // The error belongs to the first frame of the call; the
                    // rest are tried again.
                    let (d, a) = chunk[0];
                    done(d, a, Err(e));
                    next += 1;
                }
            }
        }
        self.frames.clear();
    }
}

/// Sends `frames` (each to its own address) in one `sendmmsg`; returns how
/// many left, or the first one's error (`WouldBlock` when the socket's
/// buffer is full: the socket is non-blocking).
#[cfg(any(target_os = "linux", target_os = "android"))]
fn send_many(socket: &UdpSocket, frames: &[(&[u8], SocketAddr)]) -> io::Result<usize> {
    use nix::sys::socket::{sendmmsg, ControlMessage, MsgFlags, MultiHeaders, SockaddrStorage};
    use std::io::IoSlice;
    use std::os::fd::AsRawFd;

    if frames.len() == 1 {
        let (d, a) = frames[0];
        return socket.send_to(d, a).map(|_| 1);
    }
    let iovs: Vec<[IoSlice<'_>; 1]> = frames.iter().map(|(d, _)| [IoSlice::new(d)]).collect();
    let addrs: Vec<Option<SockaddrStorage>> =
        frames.iter().map(|(_, a)| Some(SockaddrStorage::from(*a))).collect();
    let cmsgs: [ControlMessage<'_>; 0] = [];
    let mut headers = MultiHeaders::<SockaddrStorage>::preallocate(frames.len(), None);
    sendmmsg(socket.as_raw_fd(), &mut headers, &iovs, &addrs, cmsgs, MsgFlags::empty())
        .map(|results| results.count())
        .map_err(io::Error::from)
}

/// One datagram per call where there is no `sendmmsg`.
#[cfg(not(any(target_os = "linux", target_os = "android")))]
fn send_many(socket: &UdpSocket, frames: &[(&[u8], SocketAddr)]) -> io::Result<usize> {
    let (d, a) = frames[0];
    socket.send_to(d, a).map(|_| 1)
}

/// The receive side of a link's sockets, run on a thread of its own
/// ([`ReceivePump::spawn`]): it blocks in `poll(2)` until any socket holds a
/// datagram, lets more gather, then drains every socket and hands each
/// socket's datagrams over as one batch.
pub struct ReceivePump {
    sockets: Vec<Arc<UdpSocket>>,
    receivers: Vec<BatchReceiver>,
    gather: Duration,
    max: usize,
}

impl ReceivePump {
    /// A pump over `sockets` (in endpoint order) that lets datagrams gather
    /// for `gather` after the first and takes at most about `max` datagrams
    /// from one socket per wake-up (a flooded socket cannot starve the
    /// others; the rest wait a round, without the gather).
    pub fn new(sockets: Vec<Arc<UdpSocket>>, gather: Duration, max: usize) -> io::Result<Self> {
        let receivers = sockets.iter().map(|s| BatchReceiver::new(s)).collect::<io::Result<_>>()?;
        Ok(Self { sockets, receivers, gather, max })
    }

    /// Starts the thread (named `swarmcore-udp-rx`). It calls
    /// `on_batch(endpoint index, datagrams)` once per socket that had any,
    /// in endpoint order, and stops within [`POLL_CHECK_MS`] of `keep_going`
    /// turning false. `tracker` holds a task that ends with the thread, so
    /// its owner's `wait()` covers the thread without blocking a runtime
    /// thread on it.
    pub fn spawn(
        self,
        tracker: &tokio_util::task::TaskTracker,
        keep_going: impl Fn() -> bool + Send + 'static,
        on_batch: impl FnMut(usize, &Datagrams) + Send + 'static,
    ) -> io::Result<()> {
        let (ended, ended_rx) = tokio::sync::oneshot::channel::<()>();
        std::thread::Builder::new().name("swarmcore-udp-rx".into()).spawn(move || {
            let _ended = ended; // dropped when the thread ends, however it ends
            self.run(&keep_going, on_batch);
        })?;
        tracker.spawn(async move {
            let _ = ended_rx.await;
        });
        Ok(())
    }

    fn run(mut self, keep_going: &dyn Fn() -> bool, mut on_batch: impl FnMut(usize, &Datagrams)) {
        use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
        let mut batch = Datagrams::default();
        let timeout = PollTimeout::from(POLL_CHECK_MS);
        let mut flooded = false;
        while keep_going() {
            if !flooded {
                let mut fds: Vec<PollFd<'_>> =
                    self.sockets.iter().map(|s| PollFd::new(s.as_fd(), PollFlags::POLLIN)).collect();
                match poll(&mut fds, timeout) {
                    Ok(0) => continue,
                    Ok(_) => {}
                    Err(nix::errno::Errno::EINTR) => continue,
                    Err(e) => {
                        tracing::debug!(error = %e, "udp poll error");
                        std::thread::sleep(ERROR_PAUSE);
                        continue;
                    }
                }
                drop(fds);
                // Something came: let the rest of this moment's datagrams
                // arrive, then take them all in one pass.
                std::thread::sleep(self.gather);
            }
            flooded = false;
            let mut failed = false;
            for (idx, (socket, rx)) in self.sockets.iter().zip(self.receivers.iter_mut()).enumerate() {
                batch.clear();
                let r = rx.drain(socket, self.max, &mut |d, from| batch.push(d, from));
                match r {
                    Ok(n) => flooded |= n >= self.max,
                    Err(e) => {
                        // ICMP errors on unconnected sockets: keep listening.
                        tracing::debug!(error = %e, endpoint = idx, "udp receive error");
                        failed = true;
                    }
                }
                if !batch.is_empty() {
                    on_batch(idx, &batch);
                }
            }
            if failed && !flooded {
                std::thread::sleep(ERROR_PAUSE);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Datagrams from two senders arrive whole, in order, through one drain;
    /// a queue of frames to two addresses leaves in one flush, in order.
    #[test]
    fn a_drain_and_a_flush_move_many_datagrams_in_order() {
        let rx = bind_nonblocking("127.0.0.1:0".parse().expect("addr")).expect("bind");
        let to = rx.local_addr().expect("addr");
        let a = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
        let b = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
        for i in 0..50u8 {
            let s = if i % 2 == 0 { &a } else { &b };
            s.send_to(&vec![i; 10 + usize::from(i)], to).expect("send");
        }
        let mut r = BatchReceiver::new(&rx).expect("state");
        #[cfg(target_os = "linux")]
        {
            // The control messages nothing reads are off; the datagrams
            // below still arrive whole, with their senders.
            use nix::sys::socket::{getsockopt, sockopt};
            let fd = rx.as_fd();
            assert!(!getsockopt(&fd, sockopt::Ipv4PacketInfo).expect("IP_PKTINFO"));
            assert!(!getsockopt(&fd, sockopt::IpRecvTos).expect("IP_RECVTOS"));
            assert!(!getsockopt(&fd, sockopt::ReceiveTimestampns).expect("SO_TIMESTAMPNS"));
        }
        let mut got: Vec<(Vec<u8>, SocketAddr)> = Vec::new();
        for _ in 0..50 {
            if got.len() == 50 {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
            r.drain(&rx, 1000, &mut |d, from| got.push((d.to_vec(), from))).expect("drain");
        }
        assert_eq!(got.len(), 50);
        for (i, (d, from)) in got.iter().enumerate() {
            assert_eq!(d, &vec![i as u8; 10 + i], "datagram {i}");
            let want = if i % 2 == 0 { &a } else { &b };
            assert_eq!(*from, want.local_addr().expect("addr"));
        }

        // And back: 300 frames (more than one sendmmsg chunk) to a and b.
        let tx = bind_nonblocking("127.0.0.1:0".parse().expect("addr")).expect("bind");
        let (pa, pb) = (a.local_addr().expect("addr"), b.local_addr().expect("addr"));
        let mut q = SendQueue::default();
        for i in 0..300u16 {
            q.push(&i.to_le_bytes(), if i % 2 == 0 { pa } else { pb });
        }
        let mut ok = 0;
        q.flush(&tx, &mut |_, _, r| ok += usize::from(r.is_ok()));
        assert_eq!(ok, 300);
        assert!(q.is_empty());
        a.set_read_timeout(Some(std::time::Duration::from_secs(2))).expect("timeout");
        let mut buf = [0u8; 16];
        for i in (0..300u16).step_by(2) {
            let (n, _) = a.recv_from(&mut buf).expect("a frame for a");
            assert_eq!(&buf[..n], &i.to_le_bytes(), "a's frames in order");
        }
    }
}
