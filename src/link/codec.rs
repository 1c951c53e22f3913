//! MAVLink wire codec: one UDP datagram in, zero or more checked frames out;
//! one message in, one MAVLink 2 frame (optionally signed) out.
//!
//! We parse frames ourselves rather than through rust-mavlink's connection
//! types so that every failure is counted (bad CRC, unparseable, unknown
//! message, bad signature) instead of being retried or hidden, and so that
//! the raw bytes stay available for the tlog. Message payloads are decoded
//! with the dialect's own `MavMessage::parse`. Outgoing unsigned frames are
//! framed here around the dialect's own `ser` (signed ones through
//! `MAVLinkV2MessageRaw`); the CRC both ways is `frame_crc`, the same
//! CRC-16 as rust-mavlink's, from a table (the fleet bench's profile had
//! the generic one at 4 % of the link's CPU).

use std::collections::HashMap;
use std::path::Path;

use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use sha2::{Digest, Sha256};

pub use mavlink::dialects::ardupilotmega::MavMessage;

/// Default GCS system id: ArduPilot's `MAV_GCS_SYSID` / `SYSID_MYGCS`.
pub const GCS_SYSID_DEFAULT: u8 = 255;
/// Default GCS component id: MAV_COMP_ID_MISSIONPLANNER.
pub const GCS_COMPID_DEFAULT: u8 = 190;

const STX_V1: u8 = 0xFE;
/// MAVLink 2 start marker (the tlog spots SETUP_SIGNING frames by it).
pub(crate) const STX_V2: u8 = 0xFD;
const IFLAG_SIGNED: u8 = 0x01;
const V1_OVERHEAD: usize = 8;
const V2_OVERHEAD: usize = 12;
const SIGNATURE_LEN: usize = 13;
/// MAVLink 2 header: start marker to message id.
const V2_HEADER_LEN: usize = 10;
/// Largest MAVLink payload.
const MAX_PAYLOAD_LEN: usize = 255;

/// MAVLink's checksum: CRC-16/MCRF4XX (the spec's "X.25", seed 0xFFFF, no
/// final xor), slice-by-16 tables.
const MAVLINK_CRC: crc::Crc<u16, crc::Table<16>> = crc::Crc::<u16, crc::Table<16>>::new(&crc::CRC_16_MCRF4XX);

/// The CRC of a frame: over `bytes` (header after the start marker, then
/// the payload) and the message's CRC_EXTRA, as `mavlink::calculate_crc`.
fn frame_crc(bytes: &[u8], extra_crc: u8) -> u16 {
    let mut digest = MAVLINK_CRC.digest();
    digest.update(bytes);
    digest.update(&[extra_crc]);
    digest.finalize()
}
/// Unix time of 2015-01-01 00:00:00 UTC, the MAVLink signing epoch, in us.
const SIGNING_EPOCH_UNIX_US: u64 = 1_420_070_400_000_000;
/// A new signing stream may start at most this far (10 us units) behind the
/// newest timestamp seen, as the MAVLink spec and rust-mavlink do (1 min).
const NEW_STREAM_TOLERANCE: u64 = 60 * 100_000;

/// Errors of the codec's file helpers (signing keys).
#[derive(Debug, thiserror::Error)]
pub enum CodecError {
    /// The key file could not be read.
    #[error("signing key file {path}: {source}")]
    KeyFile {
        /// The file named in the config.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The key file is neither 32 raw bytes nor 64 hex digits.
    #[error("signing key file {path}: expected 32 raw bytes or 64 hex digits, got {len} bytes")]
    KeyFormat {
        /// The file named in the config.
        path: String,
        /// Its length in bytes.
        len: usize,
    },
}

/// What we know about a frame's MAVLink 2 signature.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SignatureStatus {
    /// No signature (MAVLink 1, or MAVLink 2 without the signed flag).
    Unsigned,
    /// Signed, and no key was configured to check it.
    Unchecked,
    /// Signed and verified with our key, timestamp newer than the stream's last.
    Valid,
    /// Signed, but the signature does not match our key.
    BadSignature,
    /// Signed correctly but the timestamp is not newer than the stream's last
    /// (a replay) or far older than the newest seen.
    Replayed,
}

/// One checked MAVLink frame from the wire.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// MAVLink 1 or 2.
    pub version: MavlinkVersion,
    /// Sender system id.
    pub sysid: u8,
    /// Sender component id.
    pub compid: u8,
    /// Sender sequence number.
    pub seq: u8,
    /// Message id.
    pub msgid: u32,
    /// The decoded message.
    pub message: MavMessage,
    /// The frame exactly as received (for the tlog).
    pub raw: Vec<u8>,
    /// The signature's state.
    pub signature: SignatureStatus,
}

impl Frame {
    /// The rust-mavlink header of this frame.
    pub fn header(&self) -> MavHeader {
        MavHeader { system_id: self.sysid as u32, component_id: self.compid, sequence: self.seq }
    }
}

/// Counters of what the decoder saw; every malformed input lands in one.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeCounters {
    /// Datagrams handed to the decoder.
    pub datagrams: u64,
    /// Frames accepted (CRC good, message known, signature policy met).
    pub frames: u64,
    /// Frames whose CRC did not match.
    pub bad_crc: u64,
    /// Bytes or frames that could not be parsed (garbage, truncated frames,
    /// unsupported incompatibility flags, invalid enum values).
    pub unparseable: u64,
    /// Well-formed frames of a message id the dialect does not know.
    pub unknown_message: u64,
    /// Signed frames that failed verification (wrong key or replay).
    pub bad_signature: u64,
    /// Unsigned frames dropped because signing is required.
    pub unsigned_rejected: u64,
}

/// A 32-byte MAVLink 2 signing secret.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey(pub [u8; 32]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the secret.
        f.write_str("SigningKey(..)")
    }
}

impl SigningKey {
    /// The key MAVProxy and pymavlink derive from a passphrase: SHA-256 of it.
    pub fn from_passphrase(passphrase: &str) -> Self {
        let digest = Sha256::digest(passphrase.as_bytes());
        let mut key = [0u8; 32];
        key.copy_from_slice(&digest);
        Self(key)
    }

    /// A key from a file holding either 32 raw bytes or 64 hex digits.
    pub fn from_file(path: &Path) -> Result<Self, CodecError> {
        let name = path.display().to_string();
        let bytes =
            std::fs::read(path).map_err(|source| CodecError::KeyFile { path: name.clone(), source })?;
        if bytes.len() == 32 {
            let mut key = [0u8; 32];
            key.copy_from_slice(&bytes);
            return Ok(Self(key));
        }
        let text = String::from_utf8_lossy(&bytes);
        let hex = text.trim();
        if hex.len() == 64 && hex.bytes().all(|b| b.is_ascii_hexdigit()) {
            let mut key = [0u8; 32];
            for (i, k) in key.iter_mut().enumerate() {
                *k = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16)
                    .map_err(|_| CodecError::KeyFormat { path: name.clone(), len: bytes.len() })?;
            }
            return Ok(Self(key));
        }
        Err(CodecError::KeyFormat { path: name, len: bytes.len() })
    }
}

/// Signing policy of one link: the key, our link id, and whether unsigned
/// incoming frames are accepted.
#[derive(Debug, Clone)]
pub struct SigningConfig {
    /// The shared secret.
    pub key: SigningKey,
    /// Our link id in outgoing signatures.
    pub link_id: u8,
    /// Sign what we send.
    pub sign_outgoing: bool,
    /// Drop unsigned incoming frames (and frames that fail verification,
    /// which are always dropped when a key is set).
    pub require_signed: bool,
}

impl SigningConfig {
    /// Sign outgoing, accept unsigned incoming: the usual first step.
    pub fn new(key: SigningKey) -> Self {
        Self { key, link_id: 0, sign_outgoing: true, require_signed: false }
    }
}

/// Converts a UNIX time in microseconds to a MAVLink signing timestamp
/// (10 us units since 2015-01-01).
pub fn signing_timestamp(unix_us: u64) -> u64 {
    unix_us.saturating_sub(SIGNING_EPOCH_UNIX_US) / 10
}

fn signature_of(key: &SigningKey, frame_without_sig_value: &[u8]) -> [u8; 6] {
    let mut h = Sha256::new();
    h.update(key.0);
    h.update(frame_without_sig_value);
    let d = h.finalize();
    let mut out = [0u8; 6];
    out.copy_from_slice(&d[..6]);
    out
}

/// Parses datagrams into frames, checking CRC, message id and signatures,
/// and counting everything it drops.
#[derive(Debug, Default)]
pub struct Decoder {
    signing: Option<SigningConfig>,
    /// Last accepted timestamp per (link id, sysid, compid).
    streams: HashMap<(u8, u8, u8), u64>,
    newest_timestamp: u64,
    /// What the decoder saw so far.
    pub counters: DecodeCounters,
}

impl Decoder {
    /// A decoder without signing (signed frames are accepted, unchecked).
    pub fn new() -> Self {
        Self::default()
    }

    /// A decoder that verifies signatures with `signing.key`.
    pub fn with_signing(signing: SigningConfig) -> Self {
        Self { signing: Some(signing), ..Self::default() }
    }

    /// Turns the refusal of unsigned frames on or off (a no-op without a
    /// key): a session setting the key on its vehicle takes the vehicle's
    /// unsigned frames until they come signed, then refuses them.
    pub fn set_require_signed(&mut self, require: bool) {
        if let Some(s) = &mut self.signing {
            s.require_signed = require;
        }
    }

    /// Parses every frame in `datagram`. Malformed bytes are counted and
    /// skipped; parsing resynchronises on the next start marker.
    pub fn decode(&mut self, datagram: &[u8]) -> Vec<Frame> {
        let mut out = Vec::new();
        self.decode_into(datagram, &mut out);
        out
    }

    /// As [`Decoder::decode`], appending to `out` (no allocation for the list).
    pub fn decode_into(&mut self, datagram: &[u8], out: &mut Vec<Frame>) {
        self.counters.datagrams += 1;
        let mut i = 0;
        let mut in_garbage = false;
        while i < datagram.len() {
            let b = datagram[i];
            if b != STX_V1 && b != STX_V2 {
                if !in_garbage {
                    self.counters.unparseable += 1;
                    in_garbage = true;
                }
                i += 1;
                continue;
            }
            let was_garbage = std::mem::replace(&mut in_garbage, false);
            match self.decode_one(&datagram[i..]) {
                Step::Frame(f, len) => {
                    out.push(f);
                    i += len;
                }
                Step::Skip(len) => i += len,
                Step::Resync => i += 1,
                Step::Truncated => {
                    // A start byte whose frame would run past the datagram: a
                    // stray 0xFD/0xFE, or a frame cut short. A good frame may
                    // follow it, so look one byte on (as pymavlink does).
                    if !was_garbage {
                        self.counters.unparseable += 1;
                    }
                    in_garbage = true;
                    i += 1;
                }
            }
        }
    }

    fn decode_one(&mut self, buf: &[u8]) -> Step {
        let v2 = buf[0] == STX_V2;
        let overhead = if v2 { V2_OVERHEAD } else { V1_OVERHEAD };
        if buf.len() < overhead {
            return Step::Truncated;
        }
        let payload_len = buf[1] as usize;
        let (incompat, seq, sysid, compid, msgid, hdr_len) = if v2 {
            let msgid = u32::from_le_bytes([buf[7], buf[8], buf[9], 0]);
            (buf[2], buf[4], buf[5], buf[6], msgid, 10)
        } else {
            (0, buf[2], buf[3], buf[4], buf[5] as u32, 6)
        };
        let signed = incompat & IFLAG_SIGNED != 0;
        let frame_len = overhead + payload_len + if signed { SIGNATURE_LEN } else { 0 };
        if buf.len() < frame_len {
            return Step::Truncated;
        }
        if incompat & !IFLAG_SIGNED != 0 {
            // MAVLink spec: drop frames with incompatibility flags we do not understand.
            self.counters.unparseable += 1;
            return Step::Resync;
        }
        let extra_crc = MavMessage::extra_crc(msgid);
        if extra_crc == 0 && MavMessage::default_message_from_id(msgid).is_none() {
            // Without its CRC_EXTRA the frame cannot be checked: it may be noise
            // that happens to start with a start byte, so resync one byte on.
            self.counters.unknown_message += 1;
            return Step::Resync;
        }
        let crc_end = hdr_len + payload_len;
        let crc = u16::from_le_bytes([buf[crc_end], buf[crc_end + 1]]);
        if crc != frame_crc(&buf[1..crc_end], extra_crc) {
            self.counters.bad_crc += 1;
            return Step::Resync;
        }
        let raw = &buf[..frame_len];
        let signature = if signed { self.verify(raw, sysid, compid) } else { SignatureStatus::Unsigned };
        match (&self.signing, signature) {
            (Some(_), SignatureStatus::BadSignature | SignatureStatus::Replayed) => {
                self.counters.bad_signature += 1;
                return Step::Skip(frame_len);
            }
            (Some(s), SignatureStatus::Unsigned) if s.require_signed => {
                self.counters.unsigned_rejected += 1;
                return Step::Skip(frame_len);
            }
            _ => {}
        }
        let version = if v2 { MavlinkVersion::V2 } else { MavlinkVersion::V1 };
        match MavMessage::parse(version, msgid, &buf[hdr_len..crc_end]) {
            Ok(message) => {
                self.counters.frames += 1;
                Step::Frame(
                    Frame { version, sysid, compid, seq, msgid, message, raw: raw.to_vec(), signature },
                    frame_len,
                )
            }
            Err(_) => {
                // Its CRC matched, yet no message has this payload: bytes
                // that pass the CRC-16 by chance (one candidate in 65 536),
                // most likely. Look one byte on, as after a bad CRC, so that
                // a good frame inside its declared length is still found.
                self.counters.unparseable += 1;
                Step::Resync
            }
        }
    }

    fn verify(&mut self, raw: &[u8], sysid: u8, compid: u8) -> SignatureStatus {
        let Some(signing) = &self.signing else { return SignatureStatus::Unchecked };
        let n = raw.len();
        let link_id = raw[n - 13];
        let mut ts_bytes = [0u8; 8];
        ts_bytes[..6].copy_from_slice(&raw[n - 12..n - 6]);
        let timestamp = u64::from_le_bytes(ts_bytes);
        if signature_of(&signing.key, &raw[..n - 6]) != raw[n - 6..] {
            return SignatureStatus::BadSignature;
        }
        let stream = (link_id, sysid, compid);
        match self.streams.get(&stream) {
            Some(&last) if timestamp <= last => return SignatureStatus::Replayed,
            None if timestamp + NEW_STREAM_TOLERANCE < self.newest_timestamp => {
                return SignatureStatus::Replayed
            }
            _ => {}
        }
        self.streams.insert(stream, timestamp);
        self.newest_timestamp = self.newest_timestamp.max(timestamp);
        SignatureStatus::Valid
    }
}

// Short-lived and private: boxing the frame would cost an allocation per frame.
#[allow(clippy::large_enum_variant)]
enum Step {
    Frame(Frame, usize),
    Skip(usize),
    Resync,
    Truncated,
}

/// Serializes messages as MAVLink 2 frames from one (sysid, compid), with
/// its own sequence counter and optional signing.
#[derive(Debug, Clone)]
pub struct Encoder {
    sysid: u8,
    compid: u8,
    seq: u8,
    signing: Option<SigningConfig>,
    last_timestamp: u64,
    /// Frames serialized so far.
    pub frames_out: u64,
}

impl Encoder {
    /// An encoder sending as (sysid, compid), unsigned.
    pub fn new(sysid: u8, compid: u8) -> Self {
        Self { sysid, compid, seq: 0, signing: None, last_timestamp: 0, frames_out: 0 }
    }

    /// Turns signing on (when `signing.sign_outgoing`) or off (`None`).
    pub fn set_signing(&mut self, signing: Option<SigningConfig>) {
        self.signing = signing;
    }

    /// Our system id.
    pub fn sysid(&self) -> u8 {
        self.sysid
    }

    /// Our component id.
    pub fn compid(&self) -> u8 {
        self.compid
    }

    /// One MAVLink 2 frame carrying `message`. `unix_us` is the wall time
    /// used for the signing timestamp (ignored when not signing); timestamps
    /// stay strictly increasing even if the clock steps back.
    pub fn encode(&mut self, message: &MavMessage, unix_us: u64) -> Vec<u8> {
        let seq = self.seq;
        self.seq = self.seq.wrapping_add(1);
        self.frames_out += 1;
        match self.signing.as_ref().filter(|s| s.sign_outgoing) {
            None => encode_v2(self.sysid, self.compid, seq, message),
            Some(signing) => {
                let header =
                    MavHeader { system_id: self.sysid as u32, component_id: self.compid, sequence: seq };
                let mut raw = MAVLinkV2MessageRaw::new();
                raw.serialize_message_for_signing(header, message);
                let ts = signing_timestamp(unix_us).max(self.last_timestamp + 1);
                self.last_timestamp = ts;
                *raw.signature_link_id_mut() = signing.link_id;
                raw.signature_timestamp_bytes_mut().copy_from_slice(&ts.to_le_bytes()[..6]);
                let mut bytes = raw.raw_bytes().to_vec();
                let n = bytes.len();
                let sig = signature_of(&signing.key, &bytes[..n - 6]);
                bytes[n - 6..].copy_from_slice(&sig);
                bytes
            }
        }
    }
}

/// Serializes one message as an unsigned MAVLink 2 frame with the given
/// header (the [`Encoder`]'s unsigned path; also for tests, tools and
/// simulated vehicles). The bytes are those of rust-mavlink's
/// `MAVLinkV2MessageRaw::serialize_message` (payload by the dialect's
/// `ser`, trailing zeros cut), written straight into the returned buffer.
pub fn encode_v2(sysid: u8, compid: u8, seq: u8, message: &MavMessage) -> Vec<u8> {
    let msgid = message.message_id();
    let id = msgid.to_le_bytes();
    let mut out = vec![0u8; V2_HEADER_LEN + MAX_PAYLOAD_LEN + 2];
    out[..V2_HEADER_LEN].copy_from_slice(&[STX_V2, 0, 0, 0, seq, sysid, compid, id[0], id[1], id[2]]);
    let len = message.ser(MavlinkVersion::V2, &mut out[V2_HEADER_LEN..V2_HEADER_LEN + MAX_PAYLOAD_LEN]);
    out[1] = len as u8;
    let crc_at = V2_HEADER_LEN + len;
    let crc = frame_crc(&out[1..crc_at], MavMessage::extra_crc(msgid));
    out[crc_at..crc_at + 2].copy_from_slice(&crc.to_le_bytes());
    out.truncate(crc_at + 2);
    out
}

/// Length of the first MAVLink frame in `buf` as its header declares it,
/// or `None` when `buf` does not start with a complete frame header.
/// Used to split tlog records.
pub fn frame_len(buf: &[u8]) -> Option<usize> {
    match *buf.first()? {
        STX_V1 => Some(V1_OVERHEAD + *buf.get(1)? as usize),
        STX_V2 => {
            let len = *buf.get(1)? as usize;
            let signed = buf.get(2)? & IFLAG_SIGNED != 0;
            Some(V2_OVERHEAD + len + if signed { SIGNATURE_LEN } else { 0 })
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::*;

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 4,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    #[test]
    fn round_trip_two_frames_in_one_datagram() {
        let mut enc = Encoder::new(1, 1);
        let mut dgram = enc.encode(&heartbeat(), 0);
        dgram.extend(enc.encode(&heartbeat(), 0));
        let mut dec = Decoder::new();
        let frames = dec.decode(&dgram);
        assert_eq!(frames.len(), 2);
        assert_eq!((frames[0].sysid, frames[0].compid, frames[0].seq, frames[1].seq), (1, 1, 0, 1));
        assert_eq!(frames[0].message, heartbeat());
        assert_eq!(dec.counters.frames, 2);
    }

    #[test]
    fn corrupted_crc_is_counted() {
        let mut bytes = encode_v2(1, 1, 0, &heartbeat());
        let n = bytes.len();
        bytes[n - 1] ^= 0xFF;
        let mut dec = Decoder::new();
        assert!(dec.decode(&bytes).is_empty());
        assert_eq!(dec.counters.bad_crc, 1);
    }

    /// rust-mavlink's framing of `message`, to hold ours to.
    fn rust_mavlink_v2(seq: u8, message: &MavMessage) -> Vec<u8> {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(MavHeader { system_id: 7, component_id: 190, sequence: seq }, message);
        raw.raw_bytes().to_vec()
    }

    #[test]
    fn the_table_crc_is_rust_mavlinks_crc() {
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(16);
        for len in 0..300 {
            let bytes: Vec<u8> = (0..len).map(|_| rand::Rng::random(&mut rng)).collect();
            let extra: u8 = rand::Rng::random(&mut rng);
            assert_eq!(frame_crc(&bytes, extra), mavlink::calculate_crc(&bytes, extra), "length {len}");
        }
    }

    #[test]
    fn every_message_is_framed_byte_for_byte_as_rust_mavlink_frames_it() {
        // Each message of the dialect, with every payload byte set (no
        // trailing zero to cut) and with a random payload (enums that the
        // random bytes do not name are skipped), at a few sequence numbers.
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(16);
        let mut checked = 0;
        for msgid in 0..100_000u32 {
            let Some(zeros) = MavMessage::default_message_from_id(msgid) else { continue };
            for round in 0..8 {
                let payload: Vec<u8> = (0..MAX_PAYLOAD_LEN)
                    .map(|i| if round == 0 { 1 + (i % 200) as u8 } else { rand::Rng::random(&mut rng) })
                    .collect();
                let Ok(message) = MavMessage::parse(MavlinkVersion::V2, msgid, &payload) else { continue };
                let seq = (round as u8).wrapping_mul(37);
                assert_eq!(encode_v2(7, 190, seq, &message), rust_mavlink_v2(seq, &message), "msgid {msgid}");
                checked += 1;
            }
            assert_eq!(encode_v2(7, 190, 0, &zeros), rust_mavlink_v2(0, &zeros), "msgid {msgid}, zeros");
        }
        assert!(checked > 1000, "only {checked} messages framed");
    }

    #[test]
    fn the_encoder_numbers_its_frames_as_rust_mavlink_does() {
        let mut enc = Encoder::new(7, 190);
        for seq in 0..300u32 {
            let bytes = enc.encode(&heartbeat(), 0);
            assert_eq!(bytes, rust_mavlink_v2(seq as u8, &heartbeat()));
        }
        assert_eq!(enc.frames_out, 300);
    }

    #[test]
    fn passphrase_key_is_sha256() {
        // sha256("") is e3b0c442...
        assert_eq!(&SigningKey::from_passphrase("").0[..4], &[0xe3, 0xb0, 0xc4, 0x42]);
    }
}
