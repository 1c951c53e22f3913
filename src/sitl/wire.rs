//! A small private MAVLink codec adapter for the built-in autopilots.
//!
//! The link engineer's `crate::link::codec` is the crate's real codec; until it
//! lands this adapter parses datagrams (CRC checked), serializes MAVLink 2,
//! verifies signatures and reads tlogs directly on top of the `mavlink`
//! crate. Everything here is meant to be swapped for `link::codec` later.

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use sha2::{Digest, Sha256};

/// One frame decoded from a datagram.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Sender system id.
    pub sysid: u8,
    /// Sender component id.
    pub compid: u8,
    /// The decoded message.
    pub msg: MavMessage,
    /// Whether the frame carried a MAVLink 2 signature that verified against
    /// the key given to [`parse_datagram`] (false when no key was given).
    pub signed_ok: bool,
    /// Whether the frame carried a signature at all.
    pub signed: bool,
    /// Link id and timestamp (10 us units since 2015) of the signature.
    pub sig: Option<(u8, u64)>,
}

/// Why bytes of a datagram were not a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// A frame whose checksum did not match.
    #[error("bad CRC")]
    BadCrc,
    /// A frame that passed its CRC but whose payload did not decode.
    #[error("unparseable payload for message {0}")]
    Unparseable(u32),
    /// Bytes that did not start a frame, or a frame cut short.
    #[error("truncated or junk bytes")]
    Junk,
}

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const IFLAG_SIGNED: u8 = 0x01;

/// Length of the complete frame starting at `buf[0]`, if its header is there.
fn frame_len(buf: &[u8]) -> Option<usize> {
    match buf.first()? {
        &STX_V1 => Some(6 + *buf.get(1)? as usize + 2),
        &STX_V2 => {
            let len = *buf.get(1)? as usize;
            let signed = buf.get(2)? & IFLAG_SIGNED != 0;
            Some(10 + len + 2 + if signed { 13 } else { 0 })
        }
        _ => None,
    }
}

/// Decodes one complete frame (`bytes` is exactly one frame).
pub fn parse_frame(bytes: &[u8], key: Option<&[u8; 32]>) -> Result<Frame, WireError> {
    let crc = |data: &[u8], extra: u8| mavlink::calculate_crc(data, extra);
    match bytes.first() {
        Some(&STX_V1) => {
            if bytes.len() < 8 {
                return Err(WireError::Junk);
            }
            let len = bytes[1] as usize;
            if bytes.len() != 8 + len {
                return Err(WireError::Junk);
            }
            let msgid = bytes[5] as u32;
            let want = u16::from_le_bytes([bytes[6 + len], bytes[7 + len]]);
            if crc(&bytes[1..6 + len], MavMessage::extra_crc(msgid)) != want {
                return Err(WireError::BadCrc);
            }
            let msg = MavMessage::parse(MavlinkVersion::V1, msgid, &bytes[6..6 + len])
                .map_err(|_| WireError::Unparseable(msgid))?;
            Ok(Frame { sysid: bytes[3], compid: bytes[4], msg, signed_ok: false, signed: false, sig: None })
        }
        Some(&STX_V2) => {
            if bytes.len() < 12 {
                return Err(WireError::Junk);
            }
            let len = bytes[1] as usize;
            let signed = bytes[2] & IFLAG_SIGNED != 0;
            if bytes[2] & !IFLAG_SIGNED != 0 {
                // 32-bit sysids and unknown incompatibility flags: not ours.
                return Err(WireError::Junk);
            }
            if bytes.len() != 12 + len + if signed { 13 } else { 0 } {
                return Err(WireError::Junk);
            }
            let msgid = u32::from_le_bytes([bytes[7], bytes[8], bytes[9], 0]);
            let want = u16::from_le_bytes([bytes[10 + len], bytes[11 + len]]);
            if crc(&bytes[1..10 + len], MavMessage::extra_crc(msgid)) != want {
                return Err(WireError::BadCrc);
            }
            let msg = MavMessage::parse(MavlinkVersion::V2, msgid, &bytes[10..10 + len])
                .map_err(|_| WireError::Unparseable(msgid))?;
            let signed_ok = match (signed, key) {
                (true, Some(k)) => {
                    let sig_start = 12 + len;
                    let digest = signature(k, &bytes[..sig_start + 7]);
                    digest == bytes[sig_start + 7..sig_start + 13]
                }
                _ => false,
            };
            let sig = signed.then(|| {
                let s = 12 + len;
                let mut ts = [0u8; 8];
                ts[..6].copy_from_slice(&bytes[s + 1..s + 7]);
                (bytes[s], u64::from_le_bytes(ts))
            });
            Ok(Frame { sysid: bytes[5], compid: bytes[6], msg, signed_ok, signed, sig })
        }
        _ => Err(WireError::Junk),
    }
}

/// The 48-bit MAVLink 2 signature of `covered` (frame through checksum, then
/// link id and 6-byte timestamp): SHA-256(key | covered), first 6 bytes.
fn signature(key: &[u8; 32], covered: &[u8]) -> [u8; 6] {
    let mut h = Sha256::new();
    h.update(key);
    h.update(covered);
    let d = h.finalize();
    let mut out = [0u8; 6];
    out.copy_from_slice(&d[..6]);
    out
}

/// Splits a datagram into frames; junk between frames is skipped and each
/// bad piece reported as an error, so a caller can count them.
pub fn parse_datagram(buf: &[u8], key: Option<&[u8; 32]>) -> Vec<Result<Frame, WireError>> {
    let mut out = Vec::new();
    let mut i = 0;
    let mut junk = false;
    while i < buf.len() {
        match frame_len(&buf[i..]) {
            Some(n) if i + n <= buf.len() => {
                if junk {
                    out.push(Err(WireError::Junk));
                    junk = false;
                }
                let r = parse_frame(&buf[i..i + n], key);
                if r.is_ok() {
                    i += n;
                } else {
                    // Resynchronise on the next start byte.
                    i += 1;
                }
                out.push(r);
            }
            _ => {
                junk = true;
                i += 1;
            }
        }
    }
    if junk {
        out.push(Err(WireError::Junk));
    }
    out
}

/// Serializes `msg` as one MAVLink 2 frame from (sysid, compid, seq).
pub fn serialize(sysid: u8, compid: u8, seq: u8, msg: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    let header = MavHeader { system_id: sysid as u32, component_id: compid, sequence: seq };
    raw.serialize_message(header, msg);
    raw.raw_bytes().to_vec()
}

/// Serializes and signs `msg` (link id, timestamp in 10 us units since
/// 2015-01-01) with `key`: used by tests and tools that act as a GCS.
pub fn serialize_signed(
    sysid: u8,
    compid: u8,
    seq: u8,
    msg: &MavMessage,
    key: &[u8; 32],
    link_id: u8,
    timestamp: u64,
) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    let header = MavHeader { system_id: sysid as u32, component_id: compid, sequence: seq };
    raw.serialize_message_for_signing(header, msg);
    let mut bytes = raw.raw_bytes().to_vec();
    // serialize_message_for_signing sets the flag and leaves room for the
    // trailer; fill it in ourselves so the layout is explicit.
    let len = bytes[1] as usize;
    let sig_start = 12 + len;
    bytes.truncate(sig_start);
    bytes.push(link_id);
    bytes.extend_from_slice(&timestamp.to_le_bytes()[..6]);
    let sig = signature(key, &bytes);
    bytes.extend_from_slice(&sig);
    bytes
}

/// One record of a tlog: UNIX time in microseconds and the raw frame.
#[derive(Debug, Clone)]
pub struct TlogRecord {
    /// UNIX time of the frame, microseconds.
    pub time_us: u64,
    /// The raw frame bytes.
    pub bytes: Vec<u8>,
}

/// Splits a tlog (8-byte big-endian UNIX microseconds, then one raw frame,
/// repeated) into records; stops at the first record it cannot frame.
pub fn read_tlog(data: &[u8]) -> Vec<TlogRecord> {
    let mut out = Vec::new();
    let mut i = 0;
    while i + 8 < data.len() {
        let mut ts = [0u8; 8];
        ts.copy_from_slice(&data[i..i + 8]);
        let Some(n) = frame_len(&data[i + 8..]) else { break };
        if i + 8 + n > data.len() {
            break;
        }
        out.push(TlogRecord { time_us: u64::from_be_bytes(ts), bytes: data[i + 8..i + 8 + n].to_vec() });
        i += 8 + n;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::*;

    #[test]
    fn roundtrip_and_signature() {
        let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        let b = serialize(3, 1, 7, &msg);
        let f = parse_datagram(&b, None);
        assert_eq!(f.len(), 1);
        assert_eq!(f[0].as_ref().map(|f| f.sysid).ok(), Some(3));
        let key = [7u8; 32];
        let s = serialize_signed(255, 190, 0, &msg, &key, 0, 1234);
        let ok = parse_frame(&s, Some(&key)).map(|f| f.signed_ok);
        assert_eq!(ok, Ok(true));
        let bad = parse_frame(&s, Some(&[8u8; 32])).map(|f| f.signed_ok);
        assert_eq!(bad, Ok(false));
        let mut broken = b.clone();
        broken[12] ^= 0xff;
        assert!(parse_frame(&broken, None).is_err());
    }
}
