//! The safety envelope every setpoint passes through before it reaches a
//! vehicle, and the separation monitor.
//!
//! The controller is trusted to be right, the envelope is there for when it is
//! not: a geofence polygon (shrunk by a margin), an altitude floor and
//! ceiling, a speed cap and a finite-values check. A setpoint that breaks a
//! rule is corrected (clamped inside, capped), never dropped, so a vehicle
//! always has a fresh target; each correction is reported so the operator
//! sees that the envelope acted.

use crate::autopilot::FailsafeAction;
use crate::frame::{Vec2, Vec3};
use crate::swarm::{Setpoint, UavId, UavState};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The limits of the envelope, as configured under `[safety]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetyConfig {
    /// Geofence polygon, `[north, east]` mission-frame metres, in order
    /// (either winding). Empty: no geofence.
    pub geofence: Vec<[f64; 2]>,
    /// Setpoints are kept at least this far inside the geofence, metres.
    pub geofence_margin_m: f64,
    /// Lowest altitude a setpoint may ask for while flying, metres up.
    pub alt_floor_m: f64,
    /// Highest altitude a setpoint may ask for, metres up.
    pub alt_ceiling_m: f64,
    /// Cap on the horizontal velocity feed-forward, m/s.
    pub speed_cap_mps: f64,
    /// Cap on the vertical velocity feed-forward, m/s.
    pub climb_cap_mps: f64,
    /// Two vehicles closer than this are a separation breach, metres.
    pub min_separation_m: f64,
    /// Heartbeat older than this: the link is lost (a failure), seconds.
    pub link_timeout_s: f64,
    /// Position telemetry older than this: the vehicle holds and leaves its
    /// group's core until it is fresh again, seconds. Up to this age the
    /// commander plans with the last report run forward by its velocity
    /// (dead reckoning over lost datagrams and short cuts).
    pub stale_telemetry_s: f64,
    /// What happens when a lost vehicle's link comes back.
    pub rejoin: RejoinPolicy,
    /// Pre-flight: a vehicle whose EKF origin is farther than this from the
    /// mission origin (great-circle, metres) is not armed. A home given in
    /// the wrong unit puts a vehicle thousands of kilometres away, where
    /// the mission frame means nothing; a real field is a few kilometres.
    pub max_origin_distance_m: f64,
    /// Pre-flight: a vehicle whose battery reports less charge than this is
    /// not armed, percent (0: no check). A vehicle that estimates no charge
    /// is not judged.
    pub min_battery_takeoff_pct: f64,
    /// In flight: at or below this charge the vehicle leaves the swarm (its
    /// group reconfigures around it) and does `battery_low_action`, percent.
    pub battery_low_pct: f64,
    /// What a vehicle low on battery does: return to launch or land.
    pub battery_low_action: FailsafeAction,
    /// In flight: at or below this charge the vehicle lands where it is,
    /// percent.
    pub battery_critical_pct: f64,
    /// Pre-flight: the GPS fix a vehicle needs to be armed (GPS_RAW_INT
    /// fix type: 2 2-D, 3 3-D, 4 DGPS, 5 RTK float, 6 RTK fixed; 0: no
    /// check). A vehicle that sends no GPS_RAW_INT is not judged.
    pub min_gps_fix_type: u8,
    /// Pre-flight: the satellites in use a vehicle needs to be armed (0: no
    /// check).
    pub min_satellites: u8,
    /// Pre-flight: refuse a vehicle with no GCS-loss failsafe of its own
    /// (ArduPilot `FS_GCS_ENABLE`, PX4 `NAV_DLL_ACT` = 0, or not read);
    /// `false` arms it with a `preflight_warning`.
    pub require_gcs_failsafe: bool,
    /// Pre-flight: put the geofence polygon and the ceiling (each plus
    /// `geofence_margin_m`) on every vehicle itself, read them back, and
    /// arm only a vehicle that carries them, so a vehicle stays inside
    /// if the commander dies or is wrong.
    pub vehicle_fence: bool,
    /// What a vehicle does on its own when it breaches its fence.
    pub fence_action: FailsafeAction,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            geofence: Vec::new(),
            geofence_margin_m: 2.0,
            alt_floor_m: 2.0,
            alt_ceiling_m: 120.0,
            speed_cap_mps: 8.0,
            climb_cap_mps: 3.0,
            min_separation_m: 3.0,
            link_timeout_s: 3.0,
            stale_telemetry_s: 1.0,
            rejoin: RejoinPolicy::Operator,
            max_origin_distance_m: 5000.0,
            min_battery_takeoff_pct: 50.0,
            battery_low_pct: 25.0,
            battery_low_action: FailsafeAction::Rtl,
            battery_critical_pct: 15.0,
            min_gps_fix_type: 3,
            min_satellites: 6,
            require_gcs_failsafe: false,
            vehicle_fence: true,
            fence_action: FailsafeAction::Rtl,
        }
    }
}

/// Whether a vehicle whose link recovers flies with the swarm again.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RejoinPolicy {
    /// It holds where it is until an operator sends `join`.
    Operator,
    /// It rejoins its nearest group on its own.
    Auto,
}

/// One correction the envelope made to a setpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Correction {
    /// A field was NaN or infinite: the vehicle was told to hold instead.
    NotFinite,
    /// The position was outside the geofence (less its margin): moved inside.
    Geofence,
    /// The altitude was below the floor: raised.
    Floor,
    /// The altitude was above the ceiling: lowered.
    Ceiling,
    /// The velocity feed-forward was faster than the cap: scaled down.
    Speed,
}

/// The envelope: limits plus the geofence prepared for queries.
#[derive(Debug, Clone)]
pub struct SafetyEnvelope {
    cfg: SafetyConfig,
    fence: Vec<Vec2>,
}

impl SafetyEnvelope {
    /// An envelope with `cfg`'s limits.
    pub fn new(cfg: SafetyConfig) -> Self {
        let fence = cfg.geofence.iter().map(|p| Vec2::new(p[0], p[1])).collect();
        Self { cfg, fence }
    }

    /// The limits in force.
    pub fn config(&self) -> &SafetyConfig {
        &self.cfg
    }

    /// True when `p` is inside the geofence polygon itself, margin or not
    /// (always true without a geofence): where a vehicle may stand before
    /// it is armed.
    pub fn inside_fence(&self, p: Vec2) -> bool {
        p.iter().all(|v| v.is_finite()) && (self.fence.len() < 3 || point_in_polygon(p, &self.fence))
    }

    /// True when `p` is inside the geofence by at least its margin (always
    /// true without a geofence). The API refuses targets for which it is not.
    pub fn contains(&self, p: Vec2) -> bool {
        if self.fence.len() < 3 {
            return p.iter().all(|v| v.is_finite());
        }
        p.iter().all(|v| v.is_finite())
            && point_in_polygon(p, &self.fence)
            && boundary_distance(p, &self.fence).0 >= self.cfg.geofence_margin_m - 1e-9
    }

    /// Corrects `sp` so that it obeys every limit. `current` is the
    /// vehicle's position (mission frame), used when the setpoint cannot be
    /// repaired (non-finite values: hold where it is). Returns the corrected
    /// setpoint and what was corrected.
    pub fn apply(&self, sp: &Setpoint, current: Vec3) -> (Setpoint, Vec<Correction>) {
        let mut out = *sp;
        let mut fixes = Vec::new();
        let finite = out.pos.iter().chain(out.vel.iter()).all(|v| v.is_finite());
        if !finite {
            fixes.push(Correction::NotFinite);
            out.pos = if current.iter().all(|v| v.is_finite()) { current } else { Vec3::zeros() };
            out.vel = Vec3::zeros();
        }
        if self.fence.len() >= 3 {
            let p = out.pos.xy();
            if !self.contains(p) {
                let q = self.pull_inside(p);
                out.pos.x = q.x;
                out.pos.y = q.y;
                out.vel.x = 0.0;
                out.vel.y = 0.0;
                fixes.push(Correction::Geofence);
            }
        }
        let alt_m = -out.pos.z;
        if alt_m < self.cfg.alt_floor_m {
            out.pos.z = -self.cfg.alt_floor_m;
            out.vel.z = out.vel.z.min(0.0);
            fixes.push(Correction::Floor);
        } else if alt_m > self.cfg.alt_ceiling_m {
            out.pos.z = -self.cfg.alt_ceiling_m;
            out.vel.z = out.vel.z.max(0.0);
            fixes.push(Correction::Ceiling);
        }
        let h = out.vel.xy().norm();
        let mut capped = false;
        if h > self.cfg.speed_cap_mps {
            let k = self.cfg.speed_cap_mps / h;
            out.vel.x *= k;
            out.vel.y *= k;
            capped = true;
        }
        if out.vel.z.abs() > self.cfg.climb_cap_mps {
            out.vel.z = out.vel.z.signum() * self.cfg.climb_cap_mps;
            capped = true;
        }
        if capped {
            fixes.push(Correction::Speed);
        }
        (out, fixes)
    }

    /// The point nearest `p` that is inside the geofence by its margin
    /// (approximately, for concave fences: the closest boundary point moved
    /// inward by the margin, falling back to the fence's centroid).
    fn pull_inside(&self, p: Vec2) -> Vec2 {
        let (_, c, normal_in) = boundary_distance(p, &self.fence);
        let m = self.cfg.geofence_margin_m.max(0.0) + 1e-6;
        let cand = c + normal_in * m;
        if self.contains(cand) {
            return cand;
        }
        let centroid = self.fence.iter().sum::<Vec2>() / self.fence.len() as f64;
        // Walk from the candidate toward the centroid until inside.
        for i in 1..=50 {
            let q = cand + (centroid - cand) * (i as f64 / 50.0);
            if self.contains(q) {
                return q;
            }
        }
        centroid
    }
}

/// Even-odd rule point-in-polygon test.
fn point_in_polygon(p: Vec2, poly: &[Vec2]) -> bool {
    let mut inside = false;
    let n = poly.len();
    let mut j = n - 1;
    for i in 0..n {
        let (a, b) = (poly[i], poly[j]);
        if (a.y > p.y) != (b.y > p.y) {
            let x = (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x;
            if p.x < x {
                inside = !inside;
            }
        }
        j = i;
    }
    inside
}

/// Distance from `p` to the polygon's boundary, the closest boundary point,
/// and the unit normal at it pointing into the polygon.
fn boundary_distance(p: Vec2, poly: &[Vec2]) -> (f64, Vec2, Vec2) {
    let n = poly.len();
    // Signed area tells the winding: positive = counter-clockwise in (x, y).
    let area: f64 = (0..n).map(|i| poly[i].perp(&poly[(i + 1) % n])).sum::<f64>() * 0.5;
    let mut best = (f64::INFINITY, poly[0], Vec2::zeros());
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        let ab = b - a;
        let len2 = ab.norm_squared();
        let t = if len2 > 0.0 { ((p - a).dot(&ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let c = a + ab * t;
        let d = (p - c).norm();
        if d < best.0 {
            // Left normal of a CCW edge points inside.
            let left = Vec2::new(-ab.y, ab.x);
            let nrm = if left.norm() > 0.0 { left.normalize() } else { Vec2::zeros() };
            best = (d, c, if area >= 0.0 { nrm } else { -nrm });
        }
    }
    best
}

/// One breach of the minimum separation, from its start to its end.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Breach {
    /// The pair, lower id first.
    pub pair: (UavId, UavId),
    /// Mission time the pair came closer than the minimum, seconds.
    pub start_s: f64,
    /// Smallest distance seen during the breach, metres.
    pub min_distance_m: f64,
}

/// Watches every pair of flying vehicles and reports each breach of the
/// minimum separation once when it begins (and keeps its closest distance).
#[derive(Debug, Clone, Default)]
pub struct SeparationMonitor {
    min_m: f64,
    /// Open breaches: pair -> index into `breaches`.
    open: BTreeMap<(UavId, UavId), usize>,
    /// Every breach so far (closed or still open), in start order.
    pub breaches: Vec<Breach>,
    /// Smallest pairwise distance seen over the run, metres.
    pub min_seen_m: f64,
}

impl SeparationMonitor {
    /// A monitor for minimum separation `min_m` metres.
    pub fn new(min_m: f64) -> Self {
        Self { min_m, open: BTreeMap::new(), breaches: Vec::new(), min_seen_m: f64::INFINITY }
    }

    /// Checks one snapshot; returns the breaches that began in it.
    pub fn check(&mut self, states: &[UavState], t_s: f64) -> Vec<Breach> {
        let mut began = Vec::new();
        let mut still = BTreeMap::new();
        for (i, a) in states.iter().enumerate() {
            for b in &states[i + 1..] {
                let d = (a.pos - b.pos).norm();
                if !d.is_finite() {
                    continue;
                }
                self.min_seen_m = self.min_seen_m.min(d);
                if d >= self.min_m {
                    continue;
                }
                let pair = (a.id.min(b.id), a.id.max(b.id));
                let idx = match self.open.get(&pair) {
                    Some(&idx) => idx,
                    None => {
                        let br = Breach { pair, start_s: t_s, min_distance_m: d };
                        began.push(br);
                        self.breaches.push(br);
                        self.breaches.len() - 1
                    }
                };
                let rec = &mut self.breaches[idx];
                rec.min_distance_m = rec.min_distance_m.min(d);
                still.insert(pair, idx);
            }
        }
        self.open = still;
        began
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::swarm::Forces;

    fn env() -> SafetyEnvelope {
        SafetyEnvelope::new(SafetyConfig {
            geofence: vec![[0.0, 0.0], [100.0, 0.0], [100.0, 100.0], [0.0, 100.0]],
            geofence_margin_m: 5.0,
            ..SafetyConfig::default()
        })
    }

    fn sp(pos: Vec3, vel: Vec3) -> Setpoint {
        Setpoint { id: 1, pos, vel, forces: Forces::default() }
    }

    #[test]
    fn setpoint_outside_fence_is_pulled_inside_by_the_margin() {
        let (out, fixes) =
            env().apply(&sp(Vec3::new(120.0, 50.0, -10.0), Vec3::new(3.0, 0.0, 0.0)), Vec3::zeros());
        assert_eq!(fixes, vec![Correction::Geofence]);
        assert!((out.pos.x - 95.0).abs() < 1e-3 && (out.pos.y - 50.0).abs() < 1e-3, "{:?}", out.pos);
        assert!(env().contains(out.pos.xy()));
    }

    #[test]
    fn altitude_and_speed_are_clamped_and_nan_holds() {
        let e = env();
        let (out, f) = e.apply(&sp(Vec3::new(50.0, 50.0, -500.0), Vec3::new(30.0, 40.0, 0.0)), Vec3::zeros());
        assert!(f.contains(&Correction::Ceiling) && f.contains(&Correction::Speed));
        assert!((out.vel.xy().norm() - 8.0).abs() < 1e-9 && (out.pos.z + 120.0).abs() < 1e-9);
        let cur = Vec3::new(10.0, 10.0, -10.0);
        let (out, f) = e.apply(&sp(Vec3::new(f64::NAN, 0.0, -10.0), Vec3::zeros()), cur);
        assert_eq!(f[0], Correction::NotFinite);
        assert_eq!(out.pos, cur);
    }

    #[test]
    fn separation_breach_is_reported_once_per_approach() {
        let mut m = SeparationMonitor::new(3.0);
        let at = |id, x| UavState { id, pos: Vec3::new(x, 0.0, -10.0), vel: Vec3::zeros() };
        assert!(m.check(&[at(1, 0.0), at(2, 5.0)], 0.0).is_empty());
        assert_eq!(m.check(&[at(1, 0.0), at(2, 2.0)], 0.1).len(), 1);
        assert!(m.check(&[at(1, 0.0), at(2, 1.0)], 0.2).is_empty());
        assert!(m.check(&[at(1, 0.0), at(2, 4.0)], 0.3).is_empty());
        assert_eq!(m.check(&[at(1, 0.0), at(2, 2.5)], 0.4).len(), 1);
        assert_eq!(m.breaches.len(), 2);
        assert!((m.breaches[0].min_distance_m - 1.0).abs() < 1e-9);
    }
}
