//! The vehicle's own word on its position estimate: ArduPilot's
//! EKF_STATUS_REPORT (flags and normalised variances) and, when a PX4
//! streams it, ESTIMATOR_STATUS (the same flag bits and test ratios).
//!
//! Why: a vehicle whose GPS fails keeps sending positions (its EKF dead
//! reckons), so the position stream alone does not show the fault; the
//! estimator's flags and innovation ratios do, seconds before the
//! autopilot's own failsafe switches the mode. The session keeps the last
//! report ([`EstimateReport`]); the mission decides what a bad one means.

use mavlink::dialects::ardupilotmega::{
    EkfStatusFlags, EstimatorStatusFlags, EKF_STATUS_REPORT_DATA, ESTIMATOR_STATUS_DATA,
};
use mavlink::MessageData;

/// The message the session asks ArduPilot to stream (it sends nothing
/// until asked).
pub const ARDUPILOT_STREAM_ID: u32 = EKF_STATUS_REPORT_DATA::ID;

/// How often to ask for it, Hz: a fault is seen within half a second.
pub const STREAM_RATE_HZ: f64 = 2.0;

/// A normalised position variance (innovation test ratio) at or above
/// this means the estimator rejects its own position measurements:
/// ArduPilot's EKF failsafe acts on 0.8 (FS_EKF_THRESH) for a second; 1.0
/// is where the innovation gate itself fails.
pub const BAD_POS_VARIANCE: f32 = 1.0;

/// One report of the estimator's health, as the vehicle sent it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct EstimateReport {
    /// The estimator's flag bits (EKF_STATUS_FLAGS; ESTIMATOR_STATUS_FLAGS
    /// use the same bit for each meaning we read).
    pub flags: u16,
    /// Normalised horizontal position variance (test ratio).
    pub pos_horiz_variance: f32,
    /// Normalised velocity variance (test ratio).
    pub velocity_variance: f32,
    /// When it arrived, session seconds.
    pub at_s: f64,
}

impl EstimateReport {
    /// From ArduPilot's EKF_STATUS_REPORT, arrived at `now_s`.
    pub fn from_ekf_status(r: &EKF_STATUS_REPORT_DATA, now_s: f64) -> Self {
        Self {
            flags: r.flags.bits(),
            pos_horiz_variance: r.pos_horiz_variance,
            velocity_variance: r.velocity_variance,
            at_s: now_s,
        }
    }

    /// From ESTIMATOR_STATUS (PX4), arrived at `now_s`.
    pub fn from_estimator_status(r: &ESTIMATOR_STATUS_DATA, now_s: f64) -> Self {
        Self {
            flags: r.flags.bits(),
            pos_horiz_variance: r.pos_horiz_ratio,
            velocity_variance: r.vel_ratio,
            at_s: now_s,
        }
    }

    /// Whether the horizontal position estimate is usable: an absolute
    /// horizontal position, not the constant-position mode an EKF falls
    /// back to without GPS, and a variance under [`BAD_POS_VARIANCE`].
    pub fn horizontal_ok(&self) -> bool {
        let f = EkfStatusFlags::from_bits_truncate(self.flags);
        f.contains(EkfStatusFlags::EKF_POS_HORIZ_ABS)
            && !f.contains(EkfStatusFlags::EKF_CONST_POS_MODE)
            && self.pos_horiz_variance.is_finite()
            && self.pos_horiz_variance < BAD_POS_VARIANCE
    }

    /// Why it is not usable, for the operator (`None` when it is).
    pub fn why_bad(&self) -> Option<String> {
        if self.horizontal_ok() {
            return None;
        }
        let f = EkfStatusFlags::from_bits_truncate(self.flags);
        let mut why = Vec::new();
        if !f.contains(EkfStatusFlags::EKF_POS_HORIZ_ABS) {
            why.push("no absolute horizontal position".to_string());
        }
        if f.contains(EkfStatusFlags::EKF_CONST_POS_MODE) {
            why.push("constant-position mode".to_string());
        }
        if !(self.pos_horiz_variance < BAD_POS_VARIANCE) {
            why.push(format!("horizontal position variance {:.2}", self.pos_horiz_variance));
        }
        Some(format!("{} (flags {:#06x})", why.join(", "), self.flags))
    }
}

// The two flag sets must agree on the bits we read (same MAVLink meaning).
const _: () = {
    assert!(EkfStatusFlags::EKF_POS_HORIZ_ABS.bits() == EstimatorStatusFlags::ESTIMATOR_POS_HORIZ_ABS.bits());
    assert!(
        EkfStatusFlags::EKF_CONST_POS_MODE.bits() == EstimatorStatusFlags::ESTIMATOR_CONST_POS_MODE.bits()
    );
};

#[cfg(test)]
mod tests {
    use super::*;

    fn report(flags: EkfStatusFlags, var: f32) -> EstimateReport {
        let r = EKF_STATUS_REPORT_DATA {
            velocity_variance: 0.1,
            pos_horiz_variance: var,
            pos_vert_variance: 0.1,
            compass_variance: 0.1,
            terrain_alt_variance: 0.0,
            flags,
            airspeed_variance: 0.0,
        };
        EstimateReport::from_ekf_status(&r, 1.0)
    }

    #[test]
    fn a_gps_fix_is_ok_and_its_loss_is_named() {
        let good = EkfStatusFlags::EKF_ATTITUDE
            | EkfStatusFlags::EKF_POS_HORIZ_REL
            | EkfStatusFlags::EKF_POS_HORIZ_ABS
            | EkfStatusFlags::EKF_PRED_POS_HORIZ_ABS;
        assert!(report(good, 0.05).horizontal_ok());
        assert!(report(good, 0.05).why_bad().is_none());
        let lost = report(EkfStatusFlags::EKF_ATTITUDE | EkfStatusFlags::EKF_CONST_POS_MODE, 0.05);
        let why = lost.why_bad().expect("bad");
        assert!(
            why.contains("no absolute horizontal position") && why.contains("constant-position"),
            "{why}"
        );
        let drifting = report(good, 1.7);
        assert!(drifting.why_bad().expect("bad").contains("variance 1.70"));
        assert!(!report(good, f32::NAN).horizontal_ok());
    }
}
