//! What the vehicle says of itself: heartbeat, stack, mode, armed, positions, boot time, flight.

use crate::autopilot::Autopilot;
use crate::frame::{Geodetic, Vec3};
use mavlink::dialects::ardupilotmega::BATTERY_STATUS_DATA;

use super::timer::first_time;
use super::SessionConfig;
use crate::link::estimator::EstimateReport;

/// A LOCAL_POSITION_NED sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct LocalFix {
    /// Position in the vehicle's local NED frame, metres.
    pub(super) pos: Vec3,
    /// Velocity, m/s.
    pub(super) vel: Vec3,
    /// When it arrived (session clock).
    pub(super) at_s: f64,
    /// The vehicle's time_boot_ms.
    pub(super) boot_ms: u32,
}

/// A GLOBAL_POSITION_INT sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct GlobalFix {
    /// Position.
    pub(super) pos: Geodetic,
    /// When it arrived (session clock).
    pub(super) at_s: f64,
    /// The vehicle's time_boot_ms.
    pub(super) boot_ms: u32,
    /// Height above home, millimetres.
    pub(super) relative_alt_mm: i32,
}

/// Telemetry older than this leaves Ready (the vehicle has no fresh estimate).
pub(super) const FRESH_POSITION_S: f64 = 2.0;

/// The vehicle's own facts, as its messages tell them.
/// The vehicle's battery, as its SYS_STATUS reports it (and its first
/// pack's BATTERY_STATUS, where it sends one).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Battery {
    /// Voltage, volts.
    pub voltage_v: f64,
    /// Current, amperes (`None`: the autopilot does not measure it).
    pub current_a: Option<f64>,
    /// Remaining charge, percent (`None`: the autopilot does not estimate it).
    pub remaining_pct: Option<u8>,
    /// Charge used since boot, mAh (BATTERY_STATUS only; `None`: not
    /// reported).
    pub consumed_mah: Option<f64>,
    /// When it arrived (session seconds).
    #[serde(skip)]
    pub at_s: f64,
}

impl Battery {
    /// From SYS_STATUS (`voltage_battery` mV, `current_battery` cA or -1,
    /// `battery_remaining` % or -1), arrived at `now_s`; `None` when the
    /// voltage is not reported (UINT16_MAX) or zero.
    pub fn from_sys_status(voltage_mv: u16, current_ca: i16, remaining: i8, now_s: f64) -> Option<Self> {
        if voltage_mv == u16::MAX || voltage_mv == 0 {
            return None;
        }
        Some(Self {
            voltage_v: f64::from(voltage_mv) / 1000.0,
            current_a: (current_ca >= 0).then(|| f64::from(current_ca) / 100.0),
            remaining_pct: u8::try_from(remaining).ok().filter(|r| *r <= 100),
            consumed_mah: None,
            at_s: now_s,
        })
    }

    /// Adds what pack 0's BATTERY_STATUS says to the last report (`last`,
    /// from SYS_STATUS): the charge used, and the cells' total voltage,
    /// current and remaining charge where given. Other packs are not read.
    pub fn with_battery_status(last: Option<Self>, b: &BATTERY_STATUS_DATA, now_s: f64) -> Option<Self> {
        if b.id != 0 {
            return last;
        }
        let cells: Vec<f64> =
            b.voltages.iter().filter(|v| **v != u16::MAX).map(|v| f64::from(*v) / 1000.0).collect();
        let voltage_v =
            (!cells.is_empty()).then(|| cells.iter().sum::<f64>()).or(last.map(|l| l.voltage_v))?;
        let remaining = u8::try_from(b.battery_remaining).ok().filter(|r| *r <= 100);
        Some(Self {
            voltage_v,
            current_a: (b.current_battery >= 0)
                .then(|| f64::from(b.current_battery) / 100.0)
                .or(last.and_then(|l| l.current_a)),
            remaining_pct: remaining.or(last.and_then(|l| l.remaining_pct)),
            consumed_mah: (b.current_consumed >= 0).then(|| f64::from(b.current_consumed)),
            at_s: now_s,
        })
    }
}

/// The vehicle's GPS receiver, as its GPS_RAW_INT reports it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Gps {
    /// GPS_FIX_TYPE: 0-1 no fix, 2 2-D, 3 3-D, 4 DGPS, 5 RTK float, 6 RTK fixed.
    pub fix_type: u8,
    /// Satellites used (`None`: not reported, 255 on the wire).
    pub satellites: Option<u8>,
    /// When it arrived (session seconds).
    #[serde(skip)]
    pub at_s: f64,
}

impl Gps {
    /// GPS_FIX_TYPE 3: a 3-D fix, what arming on GPS needs.
    pub const FIX_3D: u8 = 3;

    /// The fix type as an operator reads it.
    pub fn fix_name(&self) -> &'static str {
        match self.fix_type {
            0 => "no GPS",
            1 => "no fix",
            2 => "2-D fix",
            3 => "3-D fix",
            4 => "DGPS",
            5 => "RTK float",
            6 => "RTK fixed",
            7 => "static",
            8 => "PPP",
            _ => "unknown fix",
        }
    }
}

#[derive(Debug, Clone)]
pub(super) struct VehicleFacts {
    pub(super) autopilot: Option<Autopilot>,
    /// The autopilot's component id (from its heartbeat).
    pub(super) compid: u8,
    pub(super) last_heartbeat_s: Option<f64>,
    /// Last valid frame of any kind from the vehicle's autopilot: the link monitor's evidence.
    pub(super) last_frame_s: Option<f64>,
    pub(super) custom_mode: Option<u32>,
    pub(super) armed: bool,
    /// Above 1 m while armed, since the last disarm.
    pub(super) flying: bool,
    /// Has flown since the session started.
    pub(super) has_flown: bool,
    /// Local z where it armed.
    pub(super) ground_z: Option<f64>,
    pub(super) local: Option<LocalFix>,
    pub(super) global: Option<GlobalFix>,
    last_boot_ms: Option<u32>,
    /// The last STATUSTEXT and when it came (session time).
    pub(super) last_statustext: Option<(String, f64)>,
    /// The estimator's last health report (EKF_STATUS_REPORT / ESTIMATOR_STATUS).
    pub(super) estimate: Option<EstimateReport>,
    /// When the estimator last began to vouch for the position after
    /// disowning it (`None`: never disowned, or disowns it now).
    estimate_good_since: Option<f64>,
    /// The last SYS_STATUS battery report.
    pub(super) battery: Option<Battery>,
    /// The last GPS_RAW_INT.
    pub(super) gps: Option<Gps>,
}

impl VehicleFacts {
    /// Nothing heard yet; commands go to `target_compid` until a heartbeat names the autopilot's.
    pub(super) fn new(target_compid: u8) -> Self {
        Self {
            autopilot: None,
            compid: target_compid,
            last_heartbeat_s: None,
            last_frame_s: None,
            custom_mode: None,
            armed: false,
            flying: false,
            has_flown: false,
            ground_z: None,
            estimate: None,
            estimate_good_since: None,
            battery: None,
            gps: None,
            local: None,
            global: None,
            last_boot_ms: None,
            last_statustext: None,
        }
    }

    /// The stack whose mode numbers we use: ArduPilot's until a heartbeat
    /// names the vehicle's.
    pub(super) fn stack(&self) -> Autopilot {
        self.autopilot.unwrap_or(Autopilot::ArduPilot)
    }

    /// Records a heartbeat's mode and armed flag (`first`: the first heard
    /// from the vehicle); returns (changed, was armed).
    pub(super) fn heartbeat(&mut self, custom_mode: u32, armed: bool, first: bool) -> (bool, bool) {
        let changed = self.custom_mode != Some(custom_mode) || self.armed != armed;
        let was_armed = self.armed;
        self.custom_mode = Some(custom_mode);
        self.armed = armed;
        if armed && !was_armed && !first && self.ground_z.is_none() {
            // Armed by someone else: the ground is where it is now (a launch
            // records it when it sends the arm command, before any climb).
            // Not when first heard from armed: it may be flying (a restarted
            // commander), and its height is then above its EKF origin.
            self.ground_z = self.local.map(|f| f.pos.z);
        }
        if !armed && was_armed {
            self.ground_z = None;
            self.flying = false;
        }
        (changed, was_armed)
    }

    /// Whether `boot_ms` went back by more than 5 s (a reboot); records it.
    pub(super) fn rebooted(&mut self, boot_ms: u32) -> bool {
        let back = self.last_boot_ms.is_some_and(|last| boot_ms + 5_000 < last);
        self.last_boot_ms = Some(boot_ms);
        back
    }

    /// Height above the ground where it armed (before arming: above its
    /// EKF origin), metres.
    pub(super) fn height_m(&self) -> Option<f64> {
        match (self.local, self.ground_z) {
            (Some(f), Some(g)) => Some(g - f.pos.z),
            (Some(f), None) => Some(-f.pos.z),
            _ => self.global.map(|f| f.relative_alt_mm as f64 * 1e-3),
        }
    }

    /// Armed and above 1 m: flying (sticky until disarmed).
    pub(super) fn update_flying(&mut self) {
        if self.armed && self.height_m().is_some_and(|h| h > 1.0) {
            self.flying = true;
            self.has_flown = true;
        }
    }

    /// Whether the local position is fresh at `now_s`.
    pub(super) fn fresh_position(&self, now_s: f64) -> bool {
        self.local.is_some_and(|f| now_s - f.at_s < FRESH_POSITION_S)
    }

    /// Records an estimator report, and when a disowned position turned good.
    pub(super) fn estimate_report(&mut self, r: EstimateReport) {
        let was_bad = self.estimate.is_some_and(|e| !e.horizontal_ok());
        self.estimate_good_since = match (r.horizontal_ok(), was_bad) {
            (false, _) => None,
            (true, true) => Some(r.at_s),
            (true, false) => self.estimate_good_since,
        };
        self.estimate = Some(r);
    }

    /// Until when a position its estimator has just begun to vouch for is
    /// not yet armable (`settle_s` after it turned good), if that is still
    /// to come at `now_s`.
    pub(super) fn estimate_settles_at(&self, now_s: f64, settle_s: f64) -> Option<f64> {
        let at = self.estimate_good_since? + settle_s;
        (at > now_s).then_some(at)
    }

    /// When a fresh local position goes stale.
    pub(super) fn stale_at(&self) -> Option<f64> {
        first_time(self.local?.at_s, FRESH_POSITION_S, false)
    }

    /// Whether the link has been silent for longer than the link timeout.
    pub(super) fn silent(&self, now_s: f64, cfg: &SessionConfig) -> bool {
        self.last_frame_s.is_some_and(|t| now_s - t > cfg.link_timeout_s)
    }

    /// When [`Self::silent`] first holds.
    pub(super) fn silent_at(&self, cfg: &SessionConfig) -> Option<f64> {
        first_time(self.last_frame_s?, cfg.link_timeout_s, true)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn sys_status_battery_units_and_unknowns() {
        let b = super::Battery::from_sys_status(12_600, 1_520, 87, 3.0).expect("a battery");
        assert_eq!((b.voltage_v, b.current_a, b.remaining_pct, b.at_s), (12.6, Some(15.2), Some(87), 3.0));
        // -1: not measured / not estimated; UINT16_MAX or 0 volts: no battery report.
        let b = super::Battery::from_sys_status(11_100, -1, -1, 0.0).expect("a battery");
        assert_eq!((b.current_a, b.remaining_pct), (None, None));
        assert!(super::Battery::from_sys_status(u16::MAX, 100, 50, 0.0).is_none());
        assert!(super::Battery::from_sys_status(0, 100, 50, 0.0).is_none());
    }

    #[test]
    fn battery_status_adds_the_charge_used_and_fills_what_sys_status_lacks() {
        let last = super::Battery::from_sys_status(12_600, -1, -1, 1.0);
        let mut voltages = [u16::MAX; 10];
        voltages[..3].copy_from_slice(&[4_100, 4_100, 4_000]);
        let mut b = BATTERY_STATUS_DATA {
            voltages,
            current_battery: 2_800,
            current_consumed: 111,
            battery_remaining: 76,
            ..Default::default()
        };
        let got = super::Battery::with_battery_status(last, &b, 2.0).expect("a battery");
        assert_eq!(
            (got.current_a, got.remaining_pct, got.consumed_mah, got.at_s),
            (Some(28.0), Some(76), Some(111.0), 2.0)
        );
        assert!((got.voltage_v - 12.2).abs() < 1e-9, "the cells' sum");
        b.id = 1;
        assert_eq!(super::Battery::with_battery_status(last, &b, 2.0), last, "pack 1 is not read");
    }

    use super::*;

    fn fix(z: f64, at_s: f64) -> LocalFix {
        LocalFix { pos: Vec3::new(0.0, 0.0, z), vel: Vec3::zeros(), at_s, boot_ms: 0 }
    }

    #[test]
    fn height_is_above_the_ground_where_it_armed() {
        let mut v = VehicleFacts::new(1);
        assert_eq!(v.height_m(), None);
        v.global = Some(GlobalFix {
            pos: Geodetic { lat_deg: 47.0, lon_deg: 8.0, alt_m: 500.0 },
            at_s: 0.0,
            boot_ms: 0,
            relative_alt_mm: 2500,
        });
        assert_eq!(v.height_m(), Some(2.5), "global only: relative altitude");
        v.local = Some(fix(-0.5, 0.0));
        assert_eq!(v.height_m(), Some(0.5), "before arming: above the EKF origin");
        v.heartbeat(4, true, false);
        assert_eq!(v.ground_z, Some(-0.5));
        v.local = Some(fix(-3.0, 1.0));
        assert_eq!(v.height_m(), Some(2.5));
        v.update_flying();
        assert!(v.flying && v.has_flown);
        let (changed, was_armed) = v.heartbeat(4, false, false);
        assert!(changed && was_armed);
        assert!(!v.flying && v.has_flown && v.ground_z.is_none());
    }

    #[test]
    fn a_reboot_is_boot_time_going_back_more_than_five_seconds() {
        let mut v = VehicleFacts::new(1);
        assert!(!v.rebooted(60_000));
        assert!(!v.rebooted(56_000), "jitter, not a reboot");
        assert!(v.rebooted(100));
        assert!(!v.rebooted(200));
    }

    #[test]
    fn silence_and_staleness_deadlines_are_those_of_the_checks() {
        let cfg = SessionConfig::new(1);
        let mut v = VehicleFacts::new(1);
        assert_eq!(v.silent_at(&cfg), None);
        v.last_frame_s = Some(0.1);
        let t = v.silent_at(&cfg).expect("heard");
        assert!(v.silent(t, &cfg) && !v.silent(t - 1e-9, &cfg));
        v.local = Some(fix(0.0, 0.3));
        let t = v.stale_at().expect("fix");
        assert!(v.fresh_position(t - 1e-9) && !v.fresh_position(t));
    }
}
