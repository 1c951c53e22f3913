//! Setting our signing key on the vehicle (`[signing] setup_on_vehicle`):
//! SETUP_SIGNING when its first heartbeat comes, again until the vehicle's
//! own frames come signed with our key (MAVLink has no ack for it), a
//! bounded number of times.
//!
//! Why the vehicle's frames are the confirmation: ArduPilot signs what it
//! sends on every channel once a key is stored (GCS_Signing.cpp
//! `load_signing_key` sets `MAVLINK_SIGNING_FLAG_SIGN_OUTGOING` for all
//! channels), and refuses the message while armed ("Won't setup signing
//! when armed"), silently for us. A frame that verifies with our key is the
//! only proof the key took.

use super::timer::first_time;

/// Seconds between SETUP_SIGNING attempts.
pub(crate) const SETUP_RETRY_S: f64 = 2.0;
/// Attempts before the setup is given up (the vehicle still unsigned).
pub(crate) const SETUP_ATTEMPTS: u32 = 5;

/// Where the setup stands.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SigningSetup {
    /// Not asked for (`setup_on_vehicle` off, or no key).
    Off,
    /// Waiting for the vehicle's first heartbeat.
    Waiting,
    /// SETUP_SIGNING sent `attempts` times, the last at `last_s`.
    Sent {
        /// Attempts so far.
        attempts: u32,
        /// When the last one went out.
        last_s: f64,
    },
    /// A frame from the vehicle verified with our key.
    Confirmed,
    /// Every attempt went unanswered: the vehicle does not sign with our key.
    Failed,
}

impl SigningSetup {
    /// True while the vehicle's unsigned frames are still taken (the key is
    /// not known to be on the vehicle yet).
    pub fn pending(self) -> bool {
        matches!(self, Self::Waiting | Self::Sent { .. })
    }

    /// When the next attempt (or the give-up) is due, for `poll_timeout`.
    pub(crate) fn due_at(self) -> Option<f64> {
        match self {
            Self::Sent { last_s, .. } => first_time(last_s, SETUP_RETRY_S, false),
            _ => None,
        }
    }

    /// True when `now_s` is at or past [`Self::due_at`].
    pub(crate) fn due(self, now_s: f64) -> bool {
        matches!(self, Self::Sent { last_s, .. } if now_s - last_s >= SETUP_RETRY_S)
    }
}
