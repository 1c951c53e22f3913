//! A kinematic quadrotor: the vehicle model of the offline simulator and of
//! the built-in autopilots, so both fly the same physics, and what sizes
//! the commander's brake. A leaf module neither driver owns.
//!
//! It tracks a position, a velocity, or a position + velocity-feed-forward
//! target: the commanded velocity is `v_ff + k_p (p_target - p)` capped at the
//! maximum speed (horizontal and vertical separately, as a multirotor's
//! position controller does), the actual velocity follows it with a
//! first-order lag `tau_s`, and the change per step is capped by the maximum
//! acceleration.
//!
//! Two options shape it like a real flight stack, both off by default so the
//! offline simulator's runs stay bit-identical: a jerk cap (ArduCopter's and
//! PX4's position controllers ramp their acceleration) and ArduPilot's
//! square-root position loop (linear near the target, `sqrt(2 a d)` beyond,
//! so it decelerates at `a` rather than exponentially). The built-in
//! autopilots use them with parameters fitted to recorded real SITL
//! responses (`emulator::vehicle::AutopilotParams::for_autopilot`).

use crate::frame::Vec3;
use serde::{Deserialize, Serialize};

/// Performance limits of one quadrotor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QuadParams {
    /// Horizontal speed cap, m/s (ArduCopter WPNAV_SPEED is 5-10 m/s).
    pub max_speed_mps: f64,
    /// Vertical speed cap, m/s.
    pub max_climb_mps: f64,
    /// Acceleration cap, m/s^2.
    pub max_accel_mps2: f64,
    /// First-order velocity response time constant, s.
    pub tau_s: f64,
    /// Position-error gain of the position controller, 1/s.
    pub pos_gain: f64,
    /// Jerk cap, m/s^3: how fast the acceleration may change. `None` (the
    /// default): none, the acceleration may jump.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_jerk_mps3: Option<f64>,
    /// ArduPilot's `sqrt_controller` on the horizontal position error, with
    /// this deceleration, m/s^2: `k_p e` up to `e = a / k_p^2`, then
    /// `sqrt(2 a (e - a / (2 k_p^2)))`. `None` (the default): linear `k_p e`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sqrt_decel_mps2: Option<f64>,
}

impl Default for QuadParams {
    fn default() -> Self {
        Self {
            max_speed_mps: 5.0,
            max_climb_mps: 2.5,
            max_accel_mps2: 3.0,
            tau_s: 0.3,
            pos_gain: 1.0,
            max_jerk_mps3: None,
            sqrt_decel_mps2: None,
        }
    }
}

impl QuadParams {
    /// The ArduCopter-like vehicle: fitted to real ArduCopter 4.7 SITL's
    /// response to the commander's setpoints (`tests/data/response/`, checked by
    /// `tests/offline/response_fit.rs`): 5 m/s (WPNAV_SPEED), a square-root position
    /// loop and an acceleration ramped at 8 m/s^3 up to 2 m/s^2, so a 20 m
    /// step takes 5.1 s to 90 % and overshoots 0.61 m, and a target moving
    /// at 2.5 m/s that stops is overshot by 1.8 m (real: 2.1 m).
    /// Chosen among the fits within the figures' tolerances for the smallest
    /// position and velocity error over the whole recordings: a fit to the
    /// figures alone rang (it reversed a second late), and a swarm of
    /// ringing vehicles oscillated.
    pub const ARDUCOPTER: Self = Self {
        max_speed_mps: 5.0,
        max_climb_mps: 2.5,
        max_accel_mps2: 2.0,
        tau_s: 0.1,
        pos_gain: 1.0,
        max_jerk_mps3: Some(8.0),
        sqrt_decel_mps2: Some(2.5),
    };

    /// The PX4-like vehicle: fitted to real PX4 v1.15 SIH's response to the
    /// commander's setpoints (as [`Self::ARDUCOPTER`]): a linear position loop
    /// (MPC_XY_P about 0.9) up to about 8 m/s in OFFBOARD, a 20 m step in 3.6 s
    /// to 90 %, a stopping target overshot by about 1.2 m from 2.5 m/s.
    pub const PX4: Self = Self {
        max_speed_mps: 8.0,
        max_climb_mps: 2.5,
        max_accel_mps2: 5.0,
        tau_s: 0.6,
        pos_gain: 0.9,
        max_jerk_mps3: Some(10.0),
        sqrt_decel_mps2: None,
    };

    /// The response lag a braking law must allow for this vehicle, s: the
    /// largest `T` over stops from 0.5 m/s up to `v_max_mps` such that the
    /// vehicle, flying steadily and then told to stop, covers no more than
    /// `c T + c^2 / (2 a_brake_mps2)` (the controller's stopping distance
    /// for a reaction time `T` and its deceleration). Pure: a few hundred
    /// steps of the model per speed.
    pub fn braking_lag_s(&self, a_brake_mps2: f64, v_max_mps: f64) -> f64 {
        let a = if a_brake_mps2.is_finite() { a_brake_mps2.max(0.1) } else { 0.1 };
        let v_max = if v_max_mps.is_finite() { v_max_mps.clamp(0.5, 50.0) } else { 0.5 };
        let dt = 0.01;
        let mut lag = 0.0f64;
        let mut c = 0.5;
        while c <= v_max + 1e-9 {
            let mut q = Quad::new(*self, Vec3::zeros());
            q.vel = Vec3::new(c, 0.0, 0.0);
            // Bounded: 60 s of model time at most.
            for _ in 0..6000 {
                q.step(&QuadTarget::Velocity(Vec3::zeros()), dt);
                if q.vel.x <= 0.0 || q.vel.norm() < 1e-3 {
                    break;
                }
            }
            lag = lag.max((q.pos.x - c * c / (2.0 * a)) / c);
            c += 0.5;
        }
        lag
    }
}

/// What the vehicle is asked to track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum QuadTarget {
    /// Hold or fly to a position.
    Position(Vec3),
    /// Fly a velocity.
    Velocity(Vec3),
    /// Fly to a position with a velocity feed-forward.
    PositionVelocity(Vec3, Vec3),
}

/// State of one kinematic quadrotor (any NED frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quad {
    /// Performance limits.
    pub params: QuadParams,
    /// Position, NED metres.
    pub pos: Vec3,
    /// Velocity, NED m/s.
    pub vel: Vec3,
    /// Acceleration of the last step, NED m/s^2 (what the jerk cap limits
    /// the change of).
    pub acc: Vec3,
}

impl Quad {
    /// A quadrotor at rest at `pos`.
    pub fn new(params: QuadParams, pos: Vec3) -> Self {
        Self { params, pos, vel: Vec3::zeros(), acc: Vec3::zeros() }
    }

    /// The velocity the position controller asks for to track `target`.
    pub fn commanded_velocity(&self, target: &QuadTarget) -> Vec3 {
        let p = &self.params;
        let v = match *target {
            QuadTarget::Position(t) => self.position_correction(t - self.pos),
            QuadTarget::Velocity(v) => v,
            QuadTarget::PositionVelocity(t, v) => v + self.position_correction(t - self.pos),
        };
        let mut h = nalgebra::Vector2::new(v.x, v.y);
        let hn = h.norm();
        if hn > p.max_speed_mps {
            h *= p.max_speed_mps / hn;
        }
        Vec3::new(h.x, h.y, v.z.clamp(-p.max_climb_mps, p.max_climb_mps))
    }

    /// The position loop's velocity for a position error `err`: `k_p err`,
    /// or ArduPilot's square-root shape horizontally when configured.
    fn position_correction(&self, err: Vec3) -> Vec3 {
        let p = &self.params;
        let linear = err * p.pos_gain;
        let Some(a) = p.sqrt_decel_mps2.filter(|a| a.is_finite() && *a > 0.0) else {
            return linear;
        };
        let e = err.xy().norm();
        let k = p.pos_gain.max(1e-6);
        let linear_m = a / (k * k);
        if !(e > linear_m) {
            return linear;
        }
        let s = (2.0 * a * (e - linear_m / 2.0)).sqrt();
        Vec3::new(err.x / e * s, err.y / e * s, linear.z)
    }

    /// Advances the vehicle by `dt_s` seconds toward `target`.
    pub fn step(&mut self, target: &QuadTarget, dt_s: f64) {
        if !(dt_s > 0.0) {
            return;
        }
        let want = self.commanded_velocity(target);
        let p = &self.params;
        let alpha = (dt_s / p.tau_s.max(dt_s)).min(1.0);
        let mut dv = (want - self.vel) * alpha;
        let max_dv = p.max_accel_mps2 * dt_s;
        let n = dv.norm();
        if n > max_dv {
            dv *= max_dv / n;
        }
        if let Some(j) = p.max_jerk_mps3.filter(|j| j.is_finite() && *j > 0.0) {
            // The acceleration moves toward the one the lag and the cap ask
            // for by at most j dt per step.
            let mut da = dv / dt_s - self.acc;
            let max_da = j * dt_s;
            let m = da.norm();
            if m > max_da {
                da *= max_da / m;
            }
            dv = (self.acc + da) * dt_s;
        }
        let v_new = self.vel + dv;
        if v_new.iter().all(|x| x.is_finite()) {
            self.pos += (self.vel + v_new) * 0.5 * dt_s;
            self.vel = v_new;
            self.acc = dv / dt_s;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reaches_a_position_and_stops() {
        let mut q = Quad::new(QuadParams::default(), Vec3::zeros());
        let t = QuadTarget::Position(Vec3::new(11.0, 0.0, -10.0));
        for _ in 0..300 {
            q.step(&t, 0.05);
        }
        assert!((q.pos - Vec3::new(11.0, 0.0, -10.0)).norm() < 0.05, "{:?}", q.pos);
        assert!(q.vel.norm() < 0.05);
    }

    #[test]
    fn never_exceeds_speed_cap() {
        let mut q = Quad::new(QuadParams::default(), Vec3::zeros());
        let t = QuadTarget::Velocity(Vec3::new(100.0, 100.0, 0.0));
        for _ in 0..200 {
            q.step(&t, 0.05);
            assert!(q.vel.xy().norm() <= q.params.max_speed_mps + 1e-9);
        }
    }
}
