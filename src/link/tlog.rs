//! tlog: for every frame, an 8-byte big-endian UNIX timestamp in
//! microseconds, then the raw MAVLink frame (the format pymavlink, MAVExplorer
//! and QGC read).

use std::fs::File;
use std::io::{BufWriter, Read, Write};
use std::path::Path;

use super::codec::frame_len;

/// Errors reading or writing a tlog.
#[derive(Debug, thiserror::Error)]
pub enum TlogError {
    /// The file could not be opened, read or written.
    #[error("tlog {path}: {source}")]
    Io {
        /// The tlog's path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A record does not start with a MAVLink frame, or is cut short.
    #[error("tlog record at byte {offset}: {what}")]
    Malformed {
        /// Byte offset of the record's timestamp.
        offset: usize,
        /// What is wrong.
        what: &'static str,
    },
}

/// Buffered tlog writer; call [`TlogWriter::flush`] at shutdown (it also
/// flushes on drop, ignoring errors).
pub struct TlogWriter<W: Write = File> {
    out: BufWriter<W>,
    /// Frames written so far.
    pub frames: u64,
    /// SETUP_SIGNING frames left out (they carry the signing key in clear).
    pub withheld: u64,
}

/// MAVLink 2 SETUP_SIGNING: its payload is the signing key.
const MSG_SETUP_SIGNING: u32 = 256;

/// True for a MAVLink 2 frame of SETUP_SIGNING (MAVLink 1 cannot carry id 256).
fn is_setup_signing(frame: &[u8]) -> bool {
    frame.len() >= 10
        && frame[0] == super::codec::STX_V2
        && u32::from_le_bytes([frame[7], frame[8], frame[9], 0]) == MSG_SETUP_SIGNING
}

impl TlogWriter<File> {
    /// Creates (truncates) the tlog at `path`.
    pub fn create(path: &Path) -> Result<Self, TlogError> {
        let file = File::create(path)
            .map_err(|source| TlogError::Io { path: path.display().to_string(), source })?;
        Ok(Self::new(file))
    }
}

impl<W: Write> TlogWriter<W> {
    /// A tlog writer over any sink.
    pub fn new(sink: W) -> Self {
        Self { out: BufWriter::with_capacity(64 * 1024, sink), frames: 0, withheld: 0 }
    }

    /// Appends one frame stamped `unix_us`; a SETUP_SIGNING frame is left
    /// out and counted in `withheld` (a run folder must not hold the key;
    /// the events say when the setup went out).
    pub fn write_frame(&mut self, unix_us: u64, frame: &[u8]) -> std::io::Result<()> {
        if is_setup_signing(frame) {
            self.withheld += 1;
            return Ok(());
        }
        self.out.write_all(&unix_us.to_be_bytes())?;
        self.out.write_all(frame)?;
        self.frames += 1;
        Ok(())
    }

    /// Flushes buffered records to the sink.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    /// Flushes and returns the sink.
    pub fn into_inner(self) -> std::io::Result<W> {
        self.out.into_inner().map_err(|e| e.into_error())
    }
}

/// One tlog record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlogRecord {
    /// UNIX time, microseconds.
    pub unix_us: u64,
    /// The raw frame.
    pub frame: Vec<u8>,
}

/// Reads a whole tlog into records.
pub fn read_tlog(path: &Path) -> Result<Vec<TlogRecord>, TlogError> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| TlogError::Io { path: path.display().to_string(), source })?;
    parse_tlog(&bytes)
}

/// Splits tlog bytes into records.
pub fn parse_tlog(bytes: &[u8]) -> Result<Vec<TlogRecord>, TlogError> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let offset = i;
        let Some(ts) = bytes.get(i..i + 8) else {
            return Err(TlogError::Malformed { offset, what: "truncated timestamp" });
        };
        let mut b = [0u8; 8];
        b.copy_from_slice(ts);
        i += 8;
        let rest = &bytes[i..];
        let Some(len) = frame_len(rest) else {
            return Err(TlogError::Malformed { offset, what: "no MAVLink start marker after timestamp" });
        };
        let Some(frame) = rest.get(..len) else {
            return Err(TlogError::Malformed { offset, what: "truncated frame" });
        };
        out.push(TlogRecord { unix_us: u64::from_be_bytes(b), frame: frame.to_vec() });
        i += len;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::{encode_v2, MavMessage};
    use mavlink::Message;

    #[test]
    fn write_then_read() {
        let msg = MavMessage::default_message_from_id(0).unwrap_or_else(|| unreachable!());
        let f = encode_v2(1, 1, 7, &msg);
        let mut w = TlogWriter::new(Vec::new());
        w.write_frame(1_700_000_000_000_000, &f).unwrap();
        w.write_frame(1_700_000_000_100_000, &f).unwrap();
        let bytes = w.into_inner().unwrap();
        let recs = parse_tlog(&bytes).unwrap();
        assert_eq!(recs.len(), 2);
        assert_eq!(recs[1].unix_us, 1_700_000_000_100_000);
        assert_eq!(recs[0].frame, f);
    }

    #[test]
    fn setup_signing_frames_are_withheld() {
        use mavlink::dialects::ardupilotmega::SETUP_SIGNING_DATA;
        let key = MavMessage::SETUP_SIGNING(SETUP_SIGNING_DATA {
            initial_timestamp: 1,
            target_system: 1,
            target_component: 1,
            secret_key: [7; 32],
        });
        let hb = MavMessage::default_message_from_id(0).unwrap_or_else(|| unreachable!());
        let mut w = TlogWriter::new(Vec::new());
        w.write_frame(1, &encode_v2(255, 190, 0, &key)).unwrap();
        w.write_frame(2, &encode_v2(255, 190, 1, &hb)).unwrap();
        assert_eq!((w.frames, w.withheld), (1, 1));
        let bytes = w.into_inner().unwrap();
        assert_eq!(parse_tlog(&bytes).unwrap().len(), 1);
        assert!(!bytes.windows(32).any(|x| x == [7; 32]));
    }
}
