//! Before a vehicle is armed: the pre-flight check, signing, and the launch itself.

use super::*;

/// Starts one vehicle's arm and takeoff to `alt_m` (`joining`: a late or
/// rejoining vehicle): `Launching` and a `launch` event, or a
/// `launch_failed` event and false (the caller decides what the vehicle
/// does instead).
pub(super) fn launch(
    v: &mut Vehicle,
    vehicles: &mut dyn Vehicles,
    now_s: f64,
    alt_m: f64,
    joining: bool,
    out: &mut TickOutput,
) -> bool {
    match vehicles.launch(v.sysid, now_s, alt_m) {
        Ok(()) => {
            v.climb_wait_reported = false;
            v.launch_s = now_s;
            v.launched = true;
            let join = v.role().join();
            v.go(Role::Launching { alt_m, reported: false, join });
            let why = if joining { " to join" } else { "" };
            out.events.push(ev(
                now_s,
                K::Launch,
                Some(v.sysid),
                format!("arming, takeoff to {alt_m} m{why}"),
            ));
            true
        }
        Err(e) => {
            out.events.push(ev(now_s, K::LaunchFailed, Some(v.sysid), e.to_string()));
            false
        }
    }
}

/// A step of setting our signing key on `sysid`: the mission event and its
/// A step of the signing handshake, its state and the attempts so far.
pub(super) fn signing_event(
    out: &mut TickOutput,
    now_s: f64,
    sysid: u8,
    kind: K,
    detail: String,
    state: SigningState,
    attempts: u32,
) {
    let signing = Some(SigningStep { state, attempts });
    out.events.push(ev(now_s, kind, Some(sysid), detail).with(EventFacts { signing, ..Default::default() }));
}

/// The pre-flight check of one vehicle on the ground, before it is armed:
/// its position in the mission frame inside the geofence, and its EKF
/// origin within `[safety] max_origin_distance_m` of the mission origin.
/// `Err` is the operator's message: which sysid, where it is (lat, lon, km
/// from the origin) and the likely cause.
/// What the vehicle's GPS lacks for `[safety] min_gps_fix_type` and
/// `min_satellites`, if anything (a vehicle that reports no GPS is not
/// judged: a GPS-less setup flies on a configured origin).
fn gps_short(v: &Vehicle, c: &crate::commander::safety::SafetyConfig) -> Option<String> {
    let g = v.state.as_ref()?.gps?;
    let sats = g.satellites.map_or("satellites not reported".to_string(), |n| format!("{n} satellites"));
    if g.fix_type < c.min_gps_fix_type {
        return Some(format!(
            "its GPS reports {} ({sats}), short of [safety] min_gps_fix_type = {}",
            g.fix_name(),
            c.min_gps_fix_type
        ));
    }
    let few = g.satellites.is_some_and(|n| n < c.min_satellites);
    few.then(|| format!("its GPS uses {sats}, fewer than [safety] min_satellites = {}", c.min_satellites))
}

/// A ready vehicle on its way to carrying the mission's fence.
pub(super) fn fence_pending(v: &Vehicle) -> bool {
    v.lifecycle() == Lifecycle::Ready
        && matches!(v.state.as_ref().and_then(|s| s.fence.as_ref()), Some(FenceState::Uploading { .. }))
}

/// Why the vehicle does not carry the mission's fence, if it does not.
fn fence_missing(v: &Vehicle) -> Option<String> {
    match v.state.as_ref().and_then(|s| s.fence.as_ref()) {
        Some(FenceState::Carried) => None,
        Some(FenceState::Refused { reason }) => {
            Some(format!("it did not take the mission's fence: {reason}"))
        }
        Some(FenceState::Uploading { step }) => {
            Some(format!("the mission's fence is not on it yet ({step})"))
        }
        None => Some("the mission's fence was never put on it".into()),
    }
}

/// Why the vehicle would have no failsafe of its own if the commander died:
/// its GCS-loss failsafe parameter is 0, or could not be read.
fn no_gcs_failsafe(v: &Vehicle) -> Option<String> {
    let s = v.state.as_ref()?;
    let name = s.autopilot?.gcs_failsafe_param();
    match &s.gcs_failsafe {
        Some(p) if p.value != 0.0 => None,
        Some(p) => Some(format!("{} = 0: no failsafe of its own if the commander dies", p.name)),
        None => Some(format!(
            "its {name} could not be read: a failsafe of its own if the commander dies is not known"
        )),
    }
}

pub(super) fn preflight(
    v: &Vehicle,
    frame: &NedFrame,
    origin_configured: bool,
    envelope: &SafetyEnvelope,
) -> Result<(), String> {
    if v.signing_confirmed == Some(false) {
        // It would fly unsigned, and ArduPilot takes no key once armed.
        return Err(format!(
            "sysid {}: not armed: SETUP_SIGNING went out but its frames never came signed with our key",
            v.sysid
        ));
    }
    let min_pct = envelope.config().min_battery_takeoff_pct;
    if let Some(pct) = v.battery_pct().filter(|p| *p < min_pct) {
        return Err(format!(
            "sysid {}: not armed: its battery reports {pct:.0} %, below [safety] min_battery_takeoff_pct = {min_pct} %",
            v.sysid
        ));
    }
    if let Some(why) = gps_short(v, envelope.config()) {
        return Err(format!("sysid {}: not armed: {why}", v.sysid));
    }
    if let Some(why) = no_gcs_failsafe(v).filter(|_| envelope.config().require_gcs_failsafe) {
        return Err(format!("sysid {}: not armed: {why} ([safety] require_gcs_failsafe)", v.sysid));
    }
    if let Some(why) = fence_missing(v).filter(|_| envelope.config().vehicle_fence) {
        return Err(format!("sysid {}: not armed: {why} ([safety] vehicle_fence)", v.sysid));
    }
    let max_m = envelope.config().max_origin_distance_m;
    let o = frame.origin();
    let first = if origin_configured { "" } else { ", the first vehicle's EKF origin" };
    let (Some(pos), Some(ekf)) = (v.pos(), v.state.as_ref().and_then(|s| s.origin)) else {
        return Err(format!("sysid {}: not armed: its position or EKF origin is not known", v.sysid));
    };
    let here = frame.to_geodetic(pos);
    let origin_off_m = o.surface_distance_m(&ekf);
    let origin_ok = origin_off_m <= max_m;
    let in_fence = envelope.inside_fence(pos.xy());
    if origin_ok && in_fence {
        return Ok(());
    }
    let autopilot = v.state.as_ref().and_then(|s| s.autopilot);
    let cause = if origin_ok {
        // The origin is on the field, so the frame is right and the vehicle
        // really stands outside the fence.
        format!(
            "it stands outside the geofence (its EKF origin is {} from the mission origin, so the \
             origin looks right): move it inside, or widen [safety] geofence",
            distance_text(origin_off_m)
        )
    } else {
        format!(
            "its home or EKF origin is wrong (EKF origin {} from the mission origin, more than \
             [safety] max_origin_distance_m = {max_m} m){}",
            distance_text(origin_off_m),
            unit_hint(here, ekf, o, autopilot)
        )
    };
    Err(format!(
        "sysid {}: not armed: at {}, {} from the mission origin ({:.7}, {:.7}{first}): {cause}",
        v.sysid,
        lat_lon_text(here),
        distance_text(o.surface_distance_m(&here)),
        o.lat_deg,
        o.lon_deg,
    ))
}

/// `0.0000047 N 0.0000008 E`.
pub(super) fn lat_lon_text(g: Geodetic) -> String {
    let ns = if g.lat_deg < 0.0 { 'S' } else { 'N' };
    let ew = if g.lon_deg < 0.0 { 'W' } else { 'E' };
    format!("{:.7} {ns} {:.7} {ew}", g.lat_deg.abs(), g.lon_deg.abs())
}

/// `5335.1 km` or `250 m`.
pub(super) fn distance_text(m: f64) -> String {
    if m >= 1000.0 {
        format!("{:.1} km", m / 1000.0)
    } else {
        format!("{m:.0} m")
    }
}

/// What a far-away position suggests, when it suggests something: degrees
/// written where degrees x 1e7 are expected (the mission origin's latitude
/// and longitude divided by 1e7: PX4 v1.15 SITL copies `PX4_HOME_LAT/LON`
/// into the integer parameters `SIH_LOC_LAT0/LON0`), or a home never set
/// (0 N 0 E). PX4 is named only for a PX4 vehicle.
pub(super) fn unit_hint(
    here: Geodetic,
    ekf: Geodetic,
    origin: Geodetic,
    autopilot: Option<Autopilot>,
) -> String {
    let px4 = autopilot == Some(Autopilot::Px4);
    // Within a kilometre of the origin's degrees read as degrees x 1e7 (a
    // real PX4 SIH's EKF origin wanders metres from that point; the integer
    // parameter also truncates).
    let divided = Geodetic::new(origin.lat_deg * 1e-7, origin.lon_deg * 1e-7, origin.alt_m);
    let scaled = |g: Geodetic| g.surface_distance_m(&divided) < 1000.0;
    let near_null = |g: Geodetic| g.lat_deg.abs() < 0.01 && g.lon_deg.abs() < 0.01;
    if scaled(here) || scaled(ekf) {
        if px4 {
            " (PX4 SIH_LOC_LAT0/LON0 are deg x 1e7: degrees given there put it near 0 N 0 E)".into()
        } else {
            " (its latitude and longitude are the mission origin's divided by 1e7: degrees given where \
             degrees x 1e7 are expected)"
                .into()
        }
    } else if near_null(here) || near_null(ekf) {
        if px4 {
            " (near 0 N 0 E: a home never set, or PX4 SIH_LOC_LAT0/LON0 given in degrees; they are deg x 1e7)"
                .into()
        } else {
            " (near 0 N 0 E: a home never set, or given in the wrong unit)".into()
        }
    } else {
        String::new()
    }
}

/// Marks a vehicle refused by the pre-flight check: never armed in this
/// mission, named in the events, the run log and the status.
pub(super) fn refuse(v: &mut Vehicle, why: String, now_s: f64, out: &mut TickOutput) {
    v.go(Role::Refused { why: why.clone() });
    out.events.push(ev(now_s, K::PreflightRefused, Some(v.sysid), why));
}

impl Mission {
    pub(super) fn missing(&self, ready: &[u8]) -> String {
        let m: Vec<String> = self
            .vehicles
            .values()
            .filter(|v| !v.late && !ready.contains(&v.sysid))
            .map(|v| {
                let state = lifecycle_name(v.lifecycle()).replace("waiting", "no heartbeat");
                // Configured with a position its estimator disowns: say so,
                // or "configured" reads as a link fault.
                match v.state.as_ref().and_then(|s| s.estimate?.why_bad()) {
                    Some(why) if v.lifecycle() == Lifecycle::Configured => {
                        format!("sysid {} ({state}; its estimator reports {why})", v.sysid)
                    }
                    _ => format!("sysid {} ({state})", v.sysid),
                }
            })
            .collect();
        if m.is_empty() {
            "none".into()
        } else {
            m.join(", ")
        }
    }

    pub(super) fn ensure_frame(
        &mut self,
        vehicles: &mut dyn Vehicles,
        ready: &[u8],
        now_s: f64,
        out: &mut TickOutput,
    ) {
        if self.frame.is_none() {
            let origin =
                ready.iter().filter_map(|id| self.vehicles.get(id)).find_map(|v| v.state.as_ref()?.origin);
            if let Some(o) = origin {
                self.frame = Some(NedFrame::new(o));
                out.events.push(ev(
                    now_s,
                    K::Origin,
                    None,
                    format!(
                        "mission origin from the first vehicle's EKF origin: {:.7}, {:.7}",
                        o.lat_deg, o.lon_deg
                    ),
                ));
            }
        }
        if let Some(f) = self.frame {
            vehicles.set_mission_frame(f);
            if self.cfg.safety.vehicle_fence {
                vehicles.carry_fence(now_s, &self.fence_spec(&f));
            }
        }
    }

    /// The fence each vehicle carries itself: the geofence polygon as it
    /// is (the setpoints keep `geofence_margin_m` inside it) and the
    /// ceiling plus that margin, so the commander's clamped setpoints
    /// never touch it.
    fn fence_spec(&self, frame: &NedFrame) -> FenceSpec {
        let s = &self.cfg.safety;
        FenceSpec {
            polygon: s.geofence.iter().map(|p| frame.to_geodetic(Vec3::new(p[0], p[1], 0.0))).collect(),
            alt_max_m: (s.alt_ceiling_m + s.geofence_margin_m) as f32,
            action: s.fence_action,
        }
    }

    /// The vehicles on the ground still taking the fence (none when the
    /// mission puts none on them).
    pub(super) fn taking_fence(&self) -> Vec<String> {
        self.vehicles
            .values()
            .filter(|v| {
                self.cfg.safety.vehicle_fence && matches!(v.role(), Role::Idle { .. }) && fence_pending(v)
            })
            .map(|v| format!("sysid {}", v.sysid))
            .collect()
    }

    /// The pre-flight check of every vehicle about to be launched; refused
    /// ones are marked and named. False (after an `aborted` event) when
    /// fewer pass than the quorum needs: then none is armed.
    pub(super) fn preflight_all(&mut self, now_s: f64, out: &mut TickOutput) -> bool {
        let Some(frame) = self.frame else { return true };
        let origin_configured = self.cfg.mission.origin.is_some();
        // One taken over in the air needs no pre-flight check: it flies.
        let taken =
            self.vehicles.values().filter(|v| !v.late && matches!(v.role(), Role::Ready { .. })).count();
        let (mut passed, mut refused) = (taken, Vec::new());
        for v in self.vehicles.values_mut() {
            if v.late || v.lifecycle() != Lifecycle::Ready || !matches!(v.role(), Role::Idle { .. }) {
                continue;
            }
            match preflight(v, &frame, origin_configured, &self.envelope) {
                Ok(()) => {
                    passed += 1;
                    if let Some(why) = no_gcs_failsafe(v) {
                        let detail = format!(
                            "sysid {}: {why}; armed anyway ([safety] require_gcs_failsafe = true refuses it)",
                            v.sysid
                        );
                        out.events.push(ev(now_s, K::PreflightWarning, Some(v.sysid), detail));
                    }
                }
                Err(why) => {
                    refused.push(format!("sysid {}", v.sysid));
                    refuse(v, why, now_s, out);
                }
            }
        }
        let need = self.cfg.quorum().min(self.expected());
        if passed >= need {
            return true;
        }
        out.events.push(ev(
            now_s,
            K::Aborted,
            None,
            format!(
                "only {passed} vehicles passed the pre-flight check, below the quorum {need}; \
                 refused: {}; none armed",
                refused.join(", ")
            ),
        ));
        false
    }
}
