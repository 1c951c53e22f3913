//! Batched UDP for the link's sockets: many datagrams per system call.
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
//! No `unsafe` here: both crates wrap the system calls.

use std::io::{self, IoSliceMut};
use std::net::SocketAddr;

use quinn_udp::{RecvMeta, UdpSocketState, BATCH_SIZE};
use tokio::io::Interest;
use tokio::net::UdpSocket;

/// Largest UDP payload: one receive slot holds any datagram (or one GRO
/// train, which the kernel also caps at 64 KiB).
const SLOT: usize = 65_536;

/// Most datagrams one `sendmmsg` call takes (Linux caps a call at 1024).
const SEND_CHUNK: usize = 256;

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
        let state = UdpSocketState::new(socket.into())?;
        Ok(Self { state, buf: vec![0u8; SLOT * BATCH_SIZE], meta: vec![RecvMeta::default(); BATCH_SIZE] })
    }

    /// Receives every datagram waiting on `socket` now, up to about `max`
    /// (whole system-call batches), calling `each(bytes, sender)` for each in
    /// arrival order, and returns how many. Never waits: `WouldBlock` ends
    /// the drain (and clears tokio's readiness, so `readable()` waits for
    /// the next datagram). Another error is returned after the datagrams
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
                match socket.try_io(Interest::READABLE, || state.recv(socket.into(), &mut bufs, meta)) {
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
                // The socket held fewer than a full batch: it is empty now.
                // Tokio still thinks it readable, so the next `readable()`
                // returns at once and the next drain finds out (a datagram
                // that came since, or `WouldBlock`): no wasted call here.
                break;
            }
        }
        Ok(count)
    }
}

/// Frames queued for one socket, sent by [`SendQueue::flush`] in as few
/// system calls as the platform allows. The bytes sit back to back in one
/// reused buffer (no allocation per frame once warm).
#[derive(Default)]
pub struct SendQueue {
    bytes: Vec<u8>,
    /// (end offset in `bytes`, destination) of each frame, in queue order.
    ends: Vec<(usize, SocketAddr)>,
}

impl SendQueue {
    /// Queues one frame to `addr`.
    pub fn push(&mut self, data: &[u8], addr: SocketAddr) {
        self.bytes.extend_from_slice(data);
        self.ends.push((self.bytes.len(), addr));
    }

    /// Whether nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.ends.is_empty()
    }

    /// Sends every queued frame in queue order (so per-destination order is
    /// kept) and empties the queue. `done(bytes, addr, result)` is called once
    /// per frame with whether it was sent: a frame that fails does not stop
    /// the ones after it (each is tried, as one `send_to` each would).
    pub fn flush(&mut self, socket: &UdpSocket, done: &mut dyn FnMut(&[u8], SocketAddr, io::Result<()>)) {
        let mut frames = Vec::with_capacity(self.ends.len());
        let mut start = 0;
        for &(end, addr) in &self.ends {
            frames.push((&self.bytes[start..end], addr));
            start = end;
        }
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
        self.bytes.clear();
        self.ends.clear();
    }
}

/// Sends `frames` (each to its own address) in one `sendmmsg`; returns how
/// many left, or the first one's error. Honours tokio's write readiness as
/// `try_send_to` does.
#[cfg(any(target_os = "linux", target_os = "android"))]
fn send_many(socket: &UdpSocket, frames: &[(&[u8], SocketAddr)]) -> io::Result<usize> {
    use nix::sys::socket::{sendmmsg, ControlMessage, MsgFlags, MultiHeaders, SockaddrStorage};
    use std::io::IoSlice;
    use std::os::fd::AsRawFd;

    if frames.len() == 1 {
        let (d, a) = frames[0];
        return socket.try_send_to(d, a).map(|_| 1);
    }
    let iovs: Vec<[IoSlice<'_>; 1]> = frames.iter().map(|(d, _)| [IoSlice::new(d)]).collect();
    let addrs: Vec<Option<SockaddrStorage>> =
        frames.iter().map(|(_, a)| Some(SockaddrStorage::from(*a))).collect();
    let cmsgs: [ControlMessage<'_>; 0] = [];
    socket.try_io(Interest::WRITABLE, || {
        let mut headers = MultiHeaders::<SockaddrStorage>::preallocate(frames.len(), None);
        sendmmsg(socket.as_raw_fd(), &mut headers, &iovs, &addrs, cmsgs, MsgFlags::empty())
            .map(|results| results.count())
            .map_err(io::Error::from)
    })
}

/// One datagram per call where there is no `sendmmsg`.
#[cfg(not(any(target_os = "linux", target_os = "android")))]
fn send_many(socket: &UdpSocket, frames: &[(&[u8], SocketAddr)]) -> io::Result<usize> {
    let (d, a) = frames[0];
    socket.try_send_to(d, a).map(|_| 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Datagrams from two senders arrive whole, in order, through one drain;
    /// a queue of frames to two addresses leaves in one flush, in order.
    #[tokio::test]
    async fn a_drain_and_a_flush_move_many_datagrams_in_order() {
        let rx = UdpSocket::bind("127.0.0.1:0").await.expect("bind");
        let to = rx.local_addr().expect("addr");
        let a = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
        let b = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
        for i in 0..50u8 {
            let s = if i % 2 == 0 { &a } else { &b };
            s.send_to(&vec![i; 10 + usize::from(i)], to).expect("send");
        }
        let mut r = BatchReceiver::new(&rx).expect("state");
        let mut got: Vec<(Vec<u8>, SocketAddr)> = Vec::new();
        for _ in 0..50 {
            if got.len() == 50 {
                break;
            }
            rx.readable().await.expect("readable");
            r.drain(&rx, 1000, &mut |d, from| got.push((d.to_vec(), from))).expect("drain");
        }
        assert_eq!(got.len(), 50);
        for (i, (d, from)) in got.iter().enumerate() {
            assert_eq!(d, &vec![i as u8; 10 + i], "datagram {i}");
            let want = if i % 2 == 0 { &a } else { &b };
            assert_eq!(*from, want.local_addr().expect("addr"));
        }

        // And back: 300 frames (more than one sendmmsg chunk) to a and b.
        let tx = UdpSocket::bind("127.0.0.1:0").await.expect("bind");
        tx.writable().await.expect("writable");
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
