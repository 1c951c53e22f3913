//! One clock for the built-in fleet and the commander, optionally sped up.
//!
//! Real ArduPilot SITL runs with `--speedup N`: simulated time passes N times
//! faster than the wall clock. The chaos tests want the same for the built-in
//! fleet and the commander together, so both must read one clock. A
//! [`ScaledClock`] is a start instant plus a speed-up factor; it is `Copy`, so
//! every task holds its own copy and they all agree. Speed-up 1 is the wall
//! clock (the default).

use std::time::Duration;
use tokio::time::Instant;

/// A scaled clock: simulated time = (wall time since start) x speed-up.
///
/// Built on `tokio::time::Instant`, so a test that pauses tokio's clock
/// (`tokio::time::pause`) drives a `ScaledClock` too.
#[derive(Debug, Clone, Copy)]
pub struct ScaledClock {
    start: Instant,
    speedup: f64,
}

impl Default for ScaledClock {
    fn default() -> Self {
        Self::wall()
    }
}

impl ScaledClock {
    /// The wall clock, starting now.
    pub fn wall() -> Self {
        Self::with_speedup(1.0)
    }

    /// A clock starting now that runs `speedup` times faster than the wall
    /// clock (clamped to 0.01..=1000; a non-finite factor means 1).
    pub fn with_speedup(speedup: f64) -> Self {
        let speedup = if speedup.is_finite() { speedup.clamp(0.01, 1000.0) } else { 1.0 };
        Self { start: Instant::now(), speedup }
    }

    /// The speed-up factor.
    pub fn speedup(&self) -> f64 {
        self.speedup
    }

    /// Simulated time since the clock started.
    pub fn now(&self) -> Duration {
        self.start.elapsed().mul_f64(self.speedup)
    }

    /// Simulated time since the clock started, seconds.
    pub fn now_s(&self) -> f64 {
        self.now().as_secs_f64()
    }

    /// The wall duration that spans `sim` of simulated time.
    pub fn to_wall(&self, sim: Duration) -> Duration {
        sim.div_f64(self.speedup)
    }

    /// The tokio instant at which simulated time reaches `sim`.
    pub fn instant_at(&self, sim: Duration) -> Instant {
        self.start + self.to_wall(sim)
    }

    /// Sleeps for `sim` of simulated time.
    pub async fn sleep(&self, sim: Duration) {
        tokio::time::sleep(self.to_wall(sim)).await;
    }

    /// Sleeps until simulated time reaches `sim` (returns at once if past).
    pub async fn sleep_until(&self, sim: Duration) {
        tokio::time::sleep_until(self.instant_at(sim)).await;
    }

    /// A fixed-rate ticker with `period` of simulated time between ticks.
    pub fn interval(&self, period: Duration) -> ScaledInterval {
        let period = period.max(Duration::from_micros(100));
        ScaledInterval { clock: *self, period, next: self.now() }
    }
}

/// Ticks at a fixed simulated period. A tick missed because the task was
/// late is not made up with a burst: the next tick is scheduled one period
/// after the late one (tokio's `MissedTickBehavior::Delay`), so a stalled
/// loop slows down instead of catching up in a storm.
#[derive(Debug, Clone)]
pub struct ScaledInterval {
    clock: ScaledClock,
    period: Duration,
    next: Duration,
}

impl ScaledInterval {
    /// Waits for the next tick and returns the simulated time of it.
    pub async fn tick(&mut self) -> Duration {
        self.clock.sleep_until(self.next).await;
        let now = self.clock.now();
        self.next = if now > self.next + self.period { now + self.period } else { self.next + self.period };
        now
    }

    /// The tick period (simulated).
    pub fn period(&self) -> Duration {
        self.period
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn speedup_scales_sleep() {
        let c = ScaledClock::with_speedup(100.0);
        c.sleep(Duration::from_secs(2)).await;
        // Never earlier than asked, in simulated time.
        assert!(c.now() >= Duration::from_secs(2));
        assert_eq!(c.to_wall(Duration::from_secs(2)), Duration::from_millis(20));
        // Ticks keep their schedule (first at once, then one period apart):
        // never earlier than scheduled, whatever the machine's load. (How
        // late they come is load, not a property: no bound on that.)
        let t0 = c.now();
        let mut iv = c.interval(Duration::from_secs(1));
        let a = iv.tick().await;
        let b = iv.tick().await;
        assert!(a >= t0 && b >= t0 + Duration::from_secs(1) && b > a, "{t0:?} {a:?} {b:?}");
    }
}
