//! The EKF origin: GPS_GLOBAL_ORIGIN asked for and learned, the position-pair fallback, the mission frame map.

use crate::frame::{FrameMap, Geodetic, NedFrame, Vec3};

use super::timer::first_time;
use super::SessionConfig;

/// Where the EKF origin came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum OriginSource {
    /// GPS_GLOBAL_ORIGIN from the vehicle.
    GpsGlobalOrigin,
    /// Derived from a GLOBAL_POSITION_INT / LOCAL_POSITION_NED pair.
    GlobalVsLocal,
    /// A configured offset (GPS-less setups).
    ConfiguredOffset,
}

/// What the session knows of the vehicle's EKF origin and the mission frame.
#[derive(Debug, Clone)]
pub(super) struct OriginState {
    pub(super) origin: Option<Geodetic>,
    pub(super) source: Option<OriginSource>,
    /// When GPS_GLOBAL_ORIGIN was last asked for.
    asked_s: Option<f64>,
    /// When the first usable GLOBAL / LOCAL position pair arrived.
    first_pair_s: Option<f64>,
    pub(super) mission: Option<NedFrame>,
    pub(super) map: Option<FrameMap>,
}

impl OriginState {
    /// Nothing learned yet; a configured offset maps at once.
    pub(super) fn new(cfg: &SessionConfig) -> Self {
        let mut s = Self {
            origin: None,
            source: None,
            asked_s: None,
            first_pair_s: None,
            mission: cfg.mission_origin.map(NedFrame::new),
            map: None,
        };
        if let Some(off) = cfg.origin_offset_m {
            s.map = Some(FrameMap::from_offset(off));
            s.source = Some(OriginSource::ConfiguredOffset);
        }
        s
    }

    /// Sets the mission frame; recomputes the map when the origin is known.
    pub(super) fn set_mission_frame(&mut self, mission: NedFrame) {
        self.mission = Some(mission);
        if let Some(o) = self.origin {
            self.map = Some(FrameMap::new(&mission, o));
        }
    }

    /// Learns an origin; returns the vehicle's origin in the mission frame
    /// (metres) when it is new or changed, `None` when it was known already.
    /// The first origin learned is the mission frame's unless one was set.
    pub(super) fn learn(&mut self, g: Geodetic, source: OriginSource) -> Option<[f64; 3]> {
        if self.origin == Some(g) && self.source == Some(source) {
            return None;
        }
        let mission = *self.mission.get_or_insert_with(|| NedFrame::new(g));
        let map = FrameMap::new(&mission, g);
        self.origin = Some(g);
        self.source = Some(source);
        self.map = Some(map);
        let off = map.offset();
        Some([off.x, off.y, off.z])
    }

    /// Whether GPS_GLOBAL_ORIGIN is still worth asking for.
    pub(super) fn wants_gps_origin(&self) -> bool {
        self.source != Some(OriginSource::GpsGlobalOrigin)
    }

    /// Records a request for GPS_GLOBAL_ORIGIN.
    pub(super) fn asked(&mut self, now_s: f64) {
        self.asked_s = Some(now_s);
    }

    /// Whether to ask again (the caller checks the link and the queue).
    pub(super) fn ask_due(&self, now_s: f64, cfg: &SessionConfig) -> bool {
        self.wants_gps_origin() && self.asked_s.is_some_and(|t| now_s - t >= cfg.origin_retry_s)
    }

    /// When [`Self::ask_due`] first holds.
    pub(super) fn ask_timeout(&self, cfg: &SessionConfig) -> Option<f64> {
        if !self.wants_gps_origin() {
            return None;
        }
        first_time(self.asked_s?, cfg.origin_retry_s, false)
    }

    /// The vehicle rebooted: a learned origin may have moved (a configured one has not).
    pub(super) fn forget_learned(&mut self) {
        if self.source != Some(OriginSource::ConfiguredOffset) {
            self.origin = None;
            self.source = None;
            self.map = None;
            self.first_pair_s = None;
        }
    }

    /// The fallback: with no GPS_GLOBAL_ORIGIN after `origin_fallback_after_s`
    /// of matching GLOBAL_POSITION_INT / LOCAL_POSITION_NED pairs (boot times
    /// within 150 ms), the origin is the point at local `-p` from the vehicle.
    /// Returns the origin to learn, if it is time.
    pub(super) fn fallback(
        &mut self,
        now_s: f64,
        local: Option<(Vec3, u32)>,
        global: Option<(Geodetic, u32)>,
        cfg: &SessionConfig,
    ) -> Option<Geodetic> {
        if matches!(self.source, Some(OriginSource::GpsGlobalOrigin | OriginSource::GlobalVsLocal)) {
            return None;
        }
        let (Some((lp, lms)), Some((g, gms))) = (local, global) else { return None };
        if lms.abs_diff(gms) > 150 {
            return None;
        }
        let since = *self.first_pair_s.get_or_insert(now_s);
        if now_s - since < cfg.origin_fallback_after_s {
            return None;
        }
        Some(NedFrame::new(g).to_geodetic(-lp))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn zurich() -> Geodetic {
        Geodetic { lat_deg: 47.3977, lon_deg: 8.5456, alt_m: 488.0 }
    }

    #[test]
    fn first_origin_sets_the_mission_frame_and_a_repeat_is_not_news() {
        let cfg = SessionConfig::new(1);
        let mut o = OriginState::new(&cfg);
        assert_eq!(o.learn(zurich(), OriginSource::GpsGlobalOrigin), Some([0.0, 0.0, 0.0]));
        assert!(o.mission.is_some() && o.map.is_some());
        assert_eq!(o.learn(zurich(), OriginSource::GpsGlobalOrigin), None);
        assert!(!o.wants_gps_origin());
        assert_eq!(o.ask_timeout(&cfg), None);
    }

    #[test]
    fn asks_again_after_the_retry_period_until_known() {
        let cfg = SessionConfig::new(1);
        let mut o = OriginState::new(&cfg);
        assert_eq!(o.ask_timeout(&cfg), None, "never asked");
        o.asked(2.0);
        let t = o.ask_timeout(&cfg).expect("asked");
        assert_eq!(t, 2.0 + cfg.origin_retry_s);
        assert!(!o.ask_due(t - 1e-9, &cfg));
        assert!(o.ask_due(t, &cfg));
    }

    #[test]
    fn fallback_waits_for_matching_pairs_then_derives_the_origin() {
        let cfg = SessionConfig::new(1);
        let mut o = OriginState::new(&cfg);
        let here = Vec3::new(10.0, -5.0, -2.0);
        let g = NedFrame::new(zurich()).to_geodetic(here);
        // Boot times 200 ms apart: not a pair.
        assert_eq!(o.fallback(0.0, Some((here, 1000)), Some((g, 1200)), &cfg), None);
        assert_eq!(o.fallback(0.0, Some((here, 1000)), Some((g, 1100)), &cfg), None);
        assert_eq!(o.fallback(4.9, Some((here, 5900)), Some((g, 5900)), &cfg), None);
        let origin = o.fallback(5.0, Some((here, 6000)), Some((g, 6000)), &cfg).expect("due");
        assert!((origin.lat_deg - zurich().lat_deg).abs() < 1e-7);
        assert!((origin.lon_deg - zurich().lon_deg).abs() < 1e-7);
        o.learn(origin, OriginSource::GlobalVsLocal);
        assert_eq!(o.fallback(6.0, Some((here, 7000)), Some((g, 7000)), &cfg), None, "learned");
    }

    #[test]
    fn a_reboot_forgets_a_learned_origin_but_not_a_configured_offset() {
        let mut cfg = SessionConfig::new(1);
        let mut o = OriginState::new(&cfg);
        o.learn(zurich(), OriginSource::GpsGlobalOrigin);
        o.forget_learned();
        assert!(o.origin.is_none() && o.map.is_none() && o.wants_gps_origin());
        cfg.origin_offset_m = Some(Vec3::new(1.0, 2.0, 0.0));
        let mut o = OriginState::new(&cfg);
        o.forget_learned();
        assert_eq!(o.source, Some(OriginSource::ConfiguredOffset));
        assert!(o.map.is_some());
    }
}
