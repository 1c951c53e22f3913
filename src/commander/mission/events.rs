//! What the link's sessions report, applied to the vehicles' roles.

use super::*;

/// Taking an uncontrolled vehicle failed (`why`): it stays uncontrolled.
pub(super) fn take_over_failed(v: &mut Vehicle, why: &str, now_s: f64, out: &mut TickOutput) {
    out.events.push(ev(now_s, K::LaunchFailed, Some(v.sysid), format!("taking control failed: {why}")));
    v.go(Role::Uncontrolled);
}

impl Mission {
    /// Asks the link to take each vehicle the operator told us to take
    /// (see [`Role::TakingOver`]); a refusal leaves it uncontrolled.
    pub(super) fn take_over(&mut self, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
        for v in self.vehicles.values_mut() {
            let Role::TakingOver { asked: false, join } = *v.role() else { continue };
            match vehicles.take_control(v.sysid, now_s) {
                Ok(()) => v.go(Role::TakingOver { asked: true, join }),
                Err(e) => take_over_failed(v, &e.to_string(), now_s, out),
            }
        }
    }

    pub(super) fn on_session_event(&mut self, sysid: u8, e: SessionEvent, now_s: f64, out: &mut TickOutput) {
        let Some(v) = self.vehicles.get_mut(&sysid) else { return };
        match e {
            SessionEvent::Discovered { autopilot } => {
                let name = autopilot_name(Some(autopilot));
                if let Some(want) = v.expected_autopilot.filter(|w| *w != autopilot) {
                    tracing::warn!(
                        sysid,
                        expected = want.name(),
                        got = name,
                        "autopilot differs from the config"
                    );
                }
                out.events.push(ev(now_s, K::Discovered, Some(sysid), name));
            }
            SessionEvent::Lost => self.on_lost(sysid, now_s, out),
            SessionEvent::Recovered => {
                out.events.push(ev(now_s, K::Recovered, Some(sysid), "heartbeat back"));
                if *v.role() == Role::Lost {
                    let auto = self.cfg.safety.rejoin == crate::commander::safety::RejoinPolicy::Auto
                        && matches!(self.phase, Phase::Flying | Phase::Ending | Phase::Done);
                    v.go(Role::Recovered { join: auto.then_some(Join::Nearest) });
                }
            }
            SessionEvent::Preempted { mode } => self.on_preempted(sysid, mode, now_s, out),
            SessionEvent::OperationFinished { op, result } => operation_finished(v, op, result, now_s, out),
            SessionEvent::StatusText { severity, text } if severity <= 4 => {
                out.events.push(ev(now_s, K::Statustext, Some(sysid), text));
            }
            SessionEvent::SigningSetupSent { .. }
            | SessionEvent::SigningConfirmed { .. }
            | SessionEvent::SigningSetupFailed { .. } => signing(v, &e, now_s, out),
            SessionEvent::Fence { result: Ok(()) } => {
                let detail = format!("sysid {sysid} carries the mission's fence (read back, enabled)");
                out.events.push(ev(now_s, K::Fence, Some(sysid), detail));
            }
            SessionEvent::Lifecycle { to: Lifecycle::Landed, .. } => {
                if matches!(v.role(), Role::Descending { .. }) {
                    v.go(Role::Landed);
                    out.events.push(ev(now_s, K::Landed, Some(sysid), "landed and disarmed"));
                }
            }
            _ => {}
        }
    }

    /// A lost link is a failure for the swarm, whatever the vehicle was
    /// doing (the controller refuses ids it never knew).
    fn on_lost(&mut self, sysid: u8, now_s: f64, out: &mut TickOutput) {
        let Some(v) = self.vehicles.get_mut(&sysid) else { return };
        let was = v.role().clone();
        let failed = self.swarm.fail(v.uav()).is_ok();
        out.events.push(
            ev(now_s, K::Lost, Some(sysid), "link lost (no valid frame within the link timeout)")
                .with(EventFacts { failed, ..Default::default() }),
        );
        // A failure ends any pending (re)join, e.g. from stale telemetry
        // just before: only the rejoin policy or an operator brings it back.
        // One whose estimate failed stays planned at its last good fix.
        match was {
            Role::Idle { .. } => v.go(Role::Idle { join: None }),
            Role::Landed | Role::Preempted | Role::EstimateLost | Role::Killed { .. } => {}
            _ => v.go(Role::Lost),
        }
        v.stale = false;
        if matches!(was, Role::HoldMode { confirmed: None }) {
            v.go(Role::HoldMode { confirmed: Some(false) });
        }
    }

    /// A mode change that was not ours: the vehicle leaves the swarm, named
    /// for who changed it where that can be told.
    fn on_preempted(&mut self, sysid: u8, mode: String, now_s: f64, out: &mut TickOutput) {
        let Some(v) = self.vehicles.get_mut(&sysid) else { return };
        let by = battery_failsafe(v, self.envelope.config().battery_low_pct)
            .or_else(|| fence_breach(v))
            .unwrap_or_else(|| "someone else".to_string());
        out.events.push(
            ev(now_s, K::Preempted, Some(sysid), format!("mode changed to {mode} by {by}"))
                .with(EventFacts { mode: Some(mode), ..Default::default() }),
        );
        let _ = self.swarm.release(v.uav());
        // Its autopilot's failsafe on the estimate we already took it
        // out for (LAND, ALT_HOLD): it stays planned at its good fix.
        if !matches!(v.role(), Role::EstimateLost | Role::Killed { .. }) {
            v.go(Role::Preempted);
        }
    }
}

/// A link operation (launch, hold, land, RTL, disarm) ended with `result`.
fn operation_finished(
    v: &mut Vehicle,
    op: Operation,
    result: Result<(), crate::link::session::OperationError>,
    now_s: f64,
    out: &mut TickOutput,
) {
    let sysid = v.sysid;
    match (op, &result, v.role().clone()) {
        (Operation::Launch, Ok(()), Role::TakingOver { join, .. }) => {
            let h = v.state.as_ref().and_then(|s| s.height_m).unwrap_or(f64::NAN);
            let detail =
                format!("taken under control where it is, at {h:.1} m (never armed or launched by us)");
            out.events.push(
                ev(now_s, K::Airborne, Some(sysid), detail)
                    .with(EventFacts { height_m: Some(h), ..Default::default() }),
            );
            v.go(Role::Ready { join });
        }
        (Operation::Launch, Err(e), Role::TakingOver { .. }) => {
            take_over_failed(v, &e.to_string(), now_s, out)
        }
        (Operation::Launch, Ok(()), Role::Launching { alt_m, join, .. }) => {
            // The vehicle's own height decides, here or in a later tick
            // (`check_climbs`): a launch the link calls done while the
            // vehicle sits near the ground is not a takeoff.
            v.go(Role::Launching { alt_m, reported: true, join });
        }
        (Operation::Launch, Err(e), Role::Launching { .. }) => {
            out.events.push(ev(now_s, K::LaunchFailed, Some(sysid), e.to_string()));
            v.go(Role::Idle { join: None });
        }
        (Operation::Hold, r, Role::HoldMode { .. }) => {
            let ok = r.is_ok();
            out.events.push(ev(
                now_s,
                if ok { K::HoldConfirmed } else { K::HoldFailed },
                Some(sysid),
                r.as_ref()
                    .err()
                    .map_or_else(|| "hold mode confirmed by heartbeat".into(), ToString::to_string),
            ));
            v.go(Role::HoldMode { confirmed: Some(ok) });
        }
        (Operation::Land | Operation::Rtl, Err(e), _) => {
            out.events.push(ev(now_s, K::DescendFailed, Some(sysid), e.to_string()));
        }
        (Operation::Disarm, r, Role::Killed { .. }) => {
            let detail = match r {
                Ok(()) => "disarmed: motors stopped".to_string(),
                Err(e) => format!("force-disarm not confirmed ({e}): sending it again"),
            };
            if r.is_err() {
                v.go(Role::Killed { sent: false, unsent_told: false });
            }
            out.events.push(ev(now_s, K::Killed, Some(sysid), detail));
        }
        _ => {}
    }
}

/// The signing handshake's progress (sent, confirmed, given up).
fn signing(v: &mut Vehicle, e: &SessionEvent, now_s: f64, out: &mut TickOutput) {
    let sysid = v.sysid;
    match *e {
        SessionEvent::SigningSetupSent { attempt } => {
            v.signing_confirmed = Some(false);
            let detail = format!("SETUP_SIGNING sent to sysid {sysid} (attempt {attempt}; the key in clear)");
            signing_event(out, now_s, sysid, K::Signing, detail, SigningState::Sent, attempt);
        }
        SessionEvent::SigningConfirmed { attempts } => {
            v.signing_confirmed = Some(true);
            let detail =
                format!("sysid {sysid} signs its frames with our key ({attempts} SETUP_SIGNING sent)");
            signing_event(out, now_s, sysid, K::Signing, detail, SigningState::Confirmed, attempts);
        }
        SessionEvent::SigningSetupFailed { attempts } => {
            let detail = format!("sysid {sysid} never signed with our key after {attempts} SETUP_SIGNING");
            signing_event(out, now_s, sysid, K::SigningFailed, detail, SigningState::Failed, attempts);
        }
        _ => {}
    }
}

/// When a mode change that was not ours looks like the vehicle's own
/// battery failsafe (ArduPilot BATT_FS_LOW_ACT, PX4 COM_LOW_BAT_ACT): its
/// last status text speaks of the battery ("Battery 1 is low", "Low battery
/// level!"), or its charge is at or below `low_pct`. Named so, with what
/// showed it.
fn battery_failsafe(v: &Vehicle, low_pct: f64) -> Option<String> {
    let text = recent_statustext(v).filter(|t| t.to_lowercase().contains("batt"));
    let pct = v.battery_pct().filter(|p| *p <= low_pct);
    let why = match (text, pct) {
        (None, None) => return None,
        (Some(t), None) => format!("\"{t}\""),
        (None, Some(p)) => format!("battery {p:.0} %"),
        (Some(t), Some(p)) => format!("\"{t}\", battery {p:.0} %"),
    };
    Some(format!("its own battery failsafe ({why})"))
}

/// When a mode change that was not ours is the vehicle's own fence acting
/// (ArduPilot "Fence Breached", PX4 "Geofence exceeded"): named so.
fn fence_breach(v: &Vehicle) -> Option<String> {
    let text = recent_statustext(v)?;
    text.to_lowercase().contains("fence").then(|| format!("its own fence (\"{text}\")"))
}

/// How recent a STATUSTEXT must be to explain a mode change: the vehicle
/// says why as it acts (a fence breach of minutes ago is not this one).
const REASON_WINDOW_S: f64 = 5.0;

/// The vehicle's last STATUSTEXT, if it came within `REASON_WINDOW_S`.
fn recent_statustext(v: &Vehicle) -> Option<&str> {
    let s = v.state.as_ref()?;
    s.last_statustext.as_deref().filter(|_| s.last_statustext_age_s.is_some_and(|a| a <= REASON_WINDOW_S))
}
