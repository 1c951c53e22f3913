//! Per-vehicle settings of a session: rates, timeouts, retries, origin, signing.

use super::super::codec::{SigningConfig, GCS_COMPID_DEFAULT, GCS_SYSID_DEFAULT};
use crate::autopilot::copter;
use crate::frame::{Geodetic, Vec3};

/// Per-vehicle settings.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    /// The vehicle's sysid.
    pub sysid: u8,
    /// Component we address (the autopilot, 1).
    pub target_compid: u8,
    /// Our sysid (255: what ArduPilot's GCS failsafe counts).
    pub gcs_sysid: u8,
    /// Our compid (190).
    pub gcs_compid: u8,
    /// LOCAL_POSITION_NED rate to request: the control rate (GLOBAL_POSITION_INT
    /// is asked at this rate or 2 Hz, whichever is lower).
    pub telemetry_rate_hz: f64,
    /// Silence after which the vehicle is lost: no valid frame at all from
    /// its sysid (heartbeat or telemetry) for this long. Judging by the 1 Hz
    /// heartbeat alone declares a healthy vehicle lost whenever three
    /// heartbeats in a row are dropped (p = 0.8% per second at 20% loss),
    /// while its 10 Hz telemetry is still arriving.
    pub link_timeout_s: f64,
    /// Command retry period.
    pub command_retry_s: f64,
    /// Attempts per command before TimedOut.
    pub command_attempts: u32,
    /// Time a refusal waits for the STATUSTEXT that explains it.
    pub refusal_reason_grace_s: f64,
    /// Arming retry period while refused during start-up.
    pub arm_retry_s: f64,
    /// Give up arming after this long.
    pub arm_give_up_s: f64,
    /// Give up a takeoff that has not climbed after this long.
    pub takeoff_timeout_s: f64,
    /// Re-ask GPS_GLOBAL_ORIGIN this often until known.
    pub origin_retry_s: f64,
    /// Use the GLOBAL_POSITION_INT / LOCAL_POSITION_NED fallback after this
    /// long without GPS_GLOBAL_ORIGIN once both stream.
    pub origin_fallback_after_s: f64,
    /// The vehicle's EKF origin in the mission frame, for GPS-less setups.
    pub origin_offset_m: Option<Vec3>,
    /// The mission origin (else: this vehicle's own origin, until the fleet
    /// sets one with [`super::Session::set_mission_frame`]).
    pub mission_origin: Option<Geodetic>,
    /// ArduPilot hold mode: LOITER (5) or BRAKE (17).
    pub ardupilot_hold_mode: u32,
    /// PX4: stream setpoints this long before asking OFFBOARD.
    pub px4_prestream_s: f64,
    /// Rate of the session's own setpoint stream during a PX4 launch.
    pub px4_stream_rate_hz: f64,
    /// PX4: a position its estimator has just begun to vouch for (after
    /// disowning it since boot) is armable only this long after, seconds.
    /// Real PX4 1.15 SIH armed 2-3.5 s after fusing GPS flagged an
    /// accelerometer error 2 s into the climb (EKF2 constant-position mode,
    /// its failsafe then took the vehicle), twice in four CI runs; ArduPilot
    /// holds its own arming until its EKF has settled.
    pub px4_estimate_settle_s: f64,
    /// Mode change confirmation timeout (HEARTBEAT).
    pub mode_confirm_timeout_s: f64,
    /// Rejoin automatically after recovery.
    pub auto_rejoin: bool,
    /// MAVLink 2 signing for this vehicle.
    pub signing: Option<SigningConfig>,
    /// UNIX time (us) at `now_s = 0`, for signing timestamps only.
    pub unix_us_at_start: u64,
    /// Send our key to the vehicle (SETUP_SIGNING, the key in clear) at
    /// its first heartbeat, until its frames come signed with it; needs
    /// `signing`.
    pub setup_signing_on_vehicle: bool,
}

impl SessionConfig {
    /// Defaults for vehicle `sysid`.
    pub fn new(sysid: u8) -> Self {
        Self {
            sysid,
            target_compid: 1,
            gcs_sysid: GCS_SYSID_DEFAULT,
            gcs_compid: GCS_COMPID_DEFAULT,
            telemetry_rate_hz: 10.0,
            link_timeout_s: 3.0,
            command_retry_s: 1.0,
            command_attempts: 5,
            refusal_reason_grace_s: 0.25,
            arm_retry_s: 1.0,
            arm_give_up_s: 90.0,
            takeoff_timeout_s: 60.0,
            origin_retry_s: 5.0,
            origin_fallback_after_s: 5.0,
            origin_offset_m: None,
            mission_origin: None,
            ardupilot_hold_mode: copter::LOITER,
            px4_prestream_s: 1.0,
            px4_stream_rate_hz: 10.0,
            px4_estimate_settle_s: 10.0,
            mode_confirm_timeout_s: 3.0,
            auto_rejoin: false,
            signing: None,
            unix_us_at_start: 0,
            setup_signing_on_vehicle: false,
        }
    }
}
