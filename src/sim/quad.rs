//! A kinematic quadrotor: the vehicle model of the offline simulator and of
//! the built-in autopilots, so both fly the same physics.
//!
//! It tracks a position, a velocity, or a position + velocity-feed-forward
//! target: the commanded velocity is `v_ff + k_p (p_target - p)` capped at the
//! maximum speed (horizontal and vertical separately, as a multirotor's
//! position controller does), the actual velocity follows it with a
//! first-order lag `tau_s`, and the change per step is capped by the maximum
//! acceleration.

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
}

impl Default for QuadParams {
    fn default() -> Self {
        Self { max_speed_mps: 5.0, max_climb_mps: 2.5, max_accel_mps2: 3.0, tau_s: 0.3, pos_gain: 1.0 }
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
}

impl Quad {
    /// A quadrotor at rest at `pos`.
    pub fn new(params: QuadParams, pos: Vec3) -> Self {
        Self { params, pos, vel: Vec3::zeros() }
    }

    /// The velocity the position controller asks for to track `target`.
    pub fn commanded_velocity(&self, target: &QuadTarget) -> Vec3 {
        let p = &self.params;
        let v = match *target {
            QuadTarget::Position(t) => (t - self.pos) * p.pos_gain,
            QuadTarget::Velocity(v) => v,
            QuadTarget::PositionVelocity(t, v) => v + (t - self.pos) * p.pos_gain,
        };
        let mut h = nalgebra::Vector2::new(v.x, v.y);
        let hn = h.norm();
        if hn > p.max_speed_mps {
            h *= p.max_speed_mps / hn;
        }
        Vec3::new(h.x, h.y, v.z.clamp(-p.max_climb_mps, p.max_climb_mps))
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
        let v_new = self.vel + dv;
        if v_new.iter().all(|x| x.is_finite()) {
            self.pos += (self.vel + v_new) * 0.5 * dt_s;
            self.vel = v_new;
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
