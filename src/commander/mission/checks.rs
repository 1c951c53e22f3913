//! Per-tick health checks of vehicles in the air: control, estimate, climb, telemetry age.

use super::*;

/// A bad position estimate must last this long before the vehicle is taken
/// out (one bad report is not a fault), seconds.
pub(super) const ESTIMATE_CONFIRM_S: f64 = 1.0;

/// An estimator report older than this says nothing about now, seconds.
pub(super) const ESTIMATE_REPORT_MAX_AGE_S: f64 = 3.0;

impl Mission {
    /// A vehicle found armed that we never launched (a restarted commander
    /// finding the fleet in the air on its failsafes, or a pilot's) is not
    /// ours: it is reported once, with its mode and height, and never armed,
    /// launched, switched or held by us in this run (the operator lands it
    /// or flies it by hand). Its neighbours avoid it while it is armed.
    pub(super) fn check_uncontrolled(&mut self, now_s: f64, out: &mut TickOutput) {
        for v in self.vehicles.values_mut() {
            let Some(s) = v.state.as_ref() else { continue };
            if !matches!(v.role(), Role::Idle { .. })
                || v.launched
                || !s.armed
                || v.lifecycle() == Lifecycle::Lost
            {
                continue;
            }
            let height = s.height_m.map_or("an unknown height".to_string(), |h| format!("{h:.1} m"));
            let why = format!(
                "airborne, not under our control: armed in {} at {height} before we launched it; \
                 never armed, launched or switched by us",
                if s.mode.is_empty() { "an unknown mode" } else { s.mode.as_str() }
            );
            out.events.push(ev(now_s, K::Uncontrolled, Some(v.sysid), why).with(EventFacts {
                mode: Some(s.mode.clone()),
                height_m: s.height_m,
                ..Default::default()
            }));
            v.go(Role::Uncontrolled);
        }
    }

    /// A vehicle in the air beside the swarm whose own estimator reports its
    /// horizontal position bad for [`ESTIMATE_CONFIRM_S`] (a GPS loss: its
    /// positions still come, dead reckoned, and drift) leaves the swarm with
    /// an `estimate_lost` event and is never steered again: its autopilot's
    /// failsafe has it. Its neighbours avoid it standing at its last good
    /// position while it is armed: not run forward by its velocity then, as
    /// for a silent link, because its failsafe stops it (LAND, ALT_HOLD);
    /// dead reckoning 3 s at 2.5 m/s planned a built-in vehicle 7 m from
    /// where it stopped, and a neighbour came 1.5 m from it. A preempted vehicle (its autopilot may switch mode on the
    /// same fault first) is marked too, so it is planned the same way.
    pub(super) fn check_estimates(&mut self, now_s: f64, out: &mut TickOutput) {
        for v in self.vehicles.values_mut() {
            if *v.role() == Role::EstimateLost {
                v.plan_at_good_fix(now_s);
                continue;
            }
            let Some(s) = v.state.as_ref() else { continue };
            let report = s.estimate.filter(|e| now_s - e.at_s <= ESTIMATE_REPORT_MAX_AGE_S);
            let Some(why) = report.and_then(|e| e.why_bad()) else {
                v.estimate_bad_since = None;
                if let (Some(pos), Some(age)) = (s.position_m, s.telemetry_age_s) {
                    v.good_fix = Some(GoodFix { pos, at_s: now_s - age });
                }
                continue;
            };
            let since = *v.estimate_bad_since.get_or_insert(now_s);
            let watched = matches!(
                v.role(),
                Role::Swarm
                    | Role::Ready { .. }
                    | Role::Hold { .. }
                    | Role::Released { .. }
                    | Role::RtlClimb { .. }
                    | Role::Preempted
            );
            if !watched || now_s - since < ESTIMATE_CONFIRM_S {
                continue;
            }
            let _ = self.swarm.release(v.uav());
            let mode = s.mode.clone();
            let detail = format!(
                "position estimate bad for {:.1} s: {why}; out of the swarm, no longer steered (in {mode}), avoided at its last good position",
                now_s - since
            );
            out.events.push(ev(now_s, K::EstimateLost, Some(v.sysid), detail).with(EventFacts {
                mode: Some(mode),
                bad_for_s: Some(now_s - since),
                ..Default::default()
            }));
            v.go(Role::EstimateLost);
            v.plan_at_good_fix(now_s);
        }
    }

    /// A vehicle of ours in the air whose battery is at or below `[safety]
    /// battery_low_pct` leaves the swarm (its group reconfigures around it)
    /// and returns home or lands (`battery_low_action`); at or below
    /// `battery_critical_pct` it lands where it is, on its way home too.
    /// Acting before the autopilot's own battery failsafe keeps it ours: it
    /// goes down while the swarm still avoids it as one of its own.
    pub(super) fn check_batteries(&mut self, now_s: f64, out: &mut TickOutput) {
        use crate::autopilot::FailsafeAction;
        let c = self.envelope.config();
        let (low, critical, rtl) =
            (c.battery_low_pct, c.battery_critical_pct, c.battery_low_action == FailsafeAction::Rtl);
        let mut down = Vec::new();
        for v in self.vehicles.values() {
            let Some(pct) = v.battery_pct() else { continue };
            let landing = matches!(v.role(), Role::Descending { rtl: false, .. });
            let going_home = matches!(v.role(), Role::RtlClimb { .. } | Role::Descending { rtl: true, .. });
            let ours = v.controlled_airborne() || going_home;
            if pct <= critical && ours && !landing {
                down.push((v.sysid, pct, true));
            } else if pct <= low && ours && !landing && !going_home {
                down.push((v.sysid, pct, false));
            }
        }
        for (id, pct, is_critical) in down {
            let (kind, key, limit, what) = if is_critical {
                (K::BatteryCritical, "battery_critical_pct", critical, "landing where it is")
            } else if rtl {
                (K::BatteryLow, "battery_low_pct", low, "returning to launch")
            } else {
                (K::BatteryLow, "battery_low_pct", low, "landing")
            };
            self.send_down(id, rtl && !is_critical, 0, now_s);
            let detail = format!(
                "battery {pct:.0} %, at or below [safety] {key} = {limit} %: out of the swarm, {what}"
            );
            out.events.push(ev(now_s, kind, Some(id), detail).with(EventFacts {
                remaining_pct: Some(pct),
                limit_pct: Some(limit),
                ..Default::default()
            }));
        }
    }

    /// "Took off" for each launch the link called done once the vehicle's
    /// own height (its telemetry, above where it armed) is near the
    /// altitude asked for. One that has not got there `takeoff_timeout_s`
    /// after its launch is landed: armed near the ground under nobody's
    /// setpoints is the worst place for it.
    pub(super) fn check_climbs(&mut self, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
        let timeout_s = self.cfg.mission.takeoff_timeout_s;
        for v in self.vehicles.values_mut() {
            let Role::Launching { alt_m, reported: true, join } = *v.role() else { continue };
            let h = v.state.as_ref().and_then(|s| s.height_m);
            if h.is_some_and(|h| crate::link::session::reached_takeoff_altitude(h, alt_m)) {
                let h = h.unwrap_or(alt_m);
                out.events.push(ev(
                    now_s,
                    K::Airborne,
                    Some(v.sysid),
                    format!("took off: {h:.1} m of {alt_m} m"),
                ));
                v.go(Role::Ready { join });
            } else if now_s - v.launch_s > timeout_s {
                let h = h.map_or("an unknown height".to_string(), |h| format!("{h:.1} m"));
                out.events.push(ev(
                    now_s,
                    K::LaunchFailed,
                    Some(v.sysid),
                    format!("still at {h} of {alt_m} m {timeout_s:.0} s after its launch: landing it"),
                ));
                match vehicles.land(v.sysid, now_s) {
                    Ok(()) => v.go(Role::Descending { rtl: false, t_s: now_s, sent: true }),
                    Err(e) => {
                        out.events.push(ev(now_s, K::DescendFailed, Some(v.sysid), e.to_string()));
                        v.go(Role::Descending { rtl: false, t_s: now_s, sent: false });
                    }
                }
            } else if let (Some(h), false) = (h, v.climb_wait_reported) {
                v.climb_wait_reported = true;
                tracing::info!(
                    sysid = v.sysid,
                    height_m = h,
                    alt_m,
                    "launch reported done below its altitude"
                );
                out.events.push(ev(
                    now_s,
                    K::Climbing,
                    Some(v.sysid),
                    format!("launch reported done at {h:.1} m of {alt_m} m: waiting for its height"),
                ));
            }
        }
    }

    /// Stale telemetry: hold and out of the core until fresh again.
    pub(super) fn check_freshness(&mut self, now_s: f64, out: &mut TickOutput) {
        let limit = self.cfg.safety.stale_telemetry_s;
        for v in self.vehicles.values_mut() {
            let age = v.state.as_ref().and_then(|s| s.telemetry_age_s).unwrap_or(f64::INFINITY);
            let lost = v.lifecycle() == Lifecycle::Lost;
            if !v.stale && *v.role() == Role::Swarm && age > limit && !lost {
                v.stale = true;
                let group = self.swarm.group_of(v.uav());
                let _ = self.swarm.release(v.uav());
                let pos = v.pos().unwrap_or_default();
                v.go(Role::Hold { pos, by: HeldBy::Mission, join: Some(Join::named(group)) });
                out.events.push(
                    ev(
                        now_s,
                        K::Stale,
                        Some(v.sysid),
                        format!("telemetry {age:.1} s old: holding, out of the core"),
                    )
                    .with(EventFacts { telemetry_age_s: Some(age), ..Default::default() }),
                );
            } else if v.stale && age <= limit {
                v.stale = false;
                out.events.push(ev(now_s, K::Fresh, Some(v.sysid), "telemetry fresh again"));
                if let Role::Hold { by: HeldBy::Mission, join, .. } = *v.role() {
                    v.go(Role::Ready { join });
                }
            }
        }
    }
}
