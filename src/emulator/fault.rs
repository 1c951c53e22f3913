//! Fault injection for the built-in vehicles: a pure, seeded model of a bad
//! link and a bad day (loss, delay and jitter, duplicates, reordering, link
//! cuts, crashes, garbage datagrams, a pilot taking over, a GPS failure).
//!
//! Nothing here touches a socket or a clock: [`LinkFaults`] takes datagrams
//! and `now_s` and says what to deliver when, so the same seed gives the same
//! faults in a unit test and in a fleet.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// One scheduled event, in seconds of fleet time (since the fleet started).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum FaultEvent {
    /// Both directions dropped from `at_s` until `until_s` (forever if none).
    Cut {
        /// Start, s.
        at_s: f64,
        /// End, s.
        until_s: Option<f64>,
    },
    /// The vehicle stops answering entirely at `at_s` (its process died);
    /// with `restart_s` it boots again from scratch then (a reboot).
    Crash {
        /// Time of the crash, s.
        at_s: f64,
        /// Time it boots again, s.
        restart_s: Option<f64>,
    },
    /// A pilot takes over on RC at `at_s`: the vehicle switches itself to
    /// LOITER (ArduPilot) or AUTO.LOITER (PX4).
    Pilot {
        /// Time of the takeover, s.
        at_s: f64,
    },
    /// The vehicle's GPS fails at `at_s`: its EKF dead reckons and drifts,
    /// reports its horizontal position bad, and its failsafe lands it.
    GpsLoss {
        /// Time of the failure, s.
        at_s: f64,
    },
    /// Extra loss probability (both directions) in a time window.
    Loss {
        /// Start, s.
        at_s: f64,
        /// End, s.
        until_s: Option<f64>,
        /// Probability a datagram is dropped, 0..1.
        rate: f64,
    },
    /// Garbage datagrams sent to the GCS at `rate_hz` in a time window.
    Garbage {
        /// Start, s.
        at_s: f64,
        /// End, s.
        until_s: Option<f64>,
        /// Datagrams per second.
        rate_hz: f64,
    },
}

/// Faults of one vehicle: steady link impairments plus a schedule.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultConfig {
    /// Probability each datagram (either direction) is lost, 0..1.
    pub loss: f64,
    /// Fixed one-way delay, ms.
    pub delay_ms: f64,
    /// Extra uniform random delay 0..jitter_ms, ms (reorders as a side effect).
    pub jitter_ms: f64,
    /// Probability a datagram is delivered twice, 0..1.
    pub duplicate: f64,
    /// Probability a datagram is held back `reorder_ms` so later ones pass it.
    pub reorder: f64,
    /// How long a reordered datagram is held back, ms (default 50 when 0).
    pub reorder_ms: f64,
    /// Garbage datagrams per second sent to the GCS, all the time.
    pub garbage_hz: f64,
    /// Scheduled events.
    pub events: Vec<FaultEvent>,
}

/// Why a fault configuration is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FaultError {
    /// A probability outside 0..1 or a negative or non-finite duration/rate.
    #[error("fault `{0}` out of range: {1}")]
    OutOfRange(&'static str, f64),
}

fn in_window(now_s: f64, at_s: f64, until_s: Option<f64>) -> bool {
    now_s >= at_s && until_s.is_none_or(|u| now_s < u)
}

impl FaultConfig {
    /// Checks every probability is in 0..1 and every duration/rate is >= 0.
    pub fn validate(&self) -> Result<(), FaultError> {
        let prob = [("loss", self.loss), ("duplicate", self.duplicate), ("reorder", self.reorder)];
        for (k, v) in prob {
            if !(0.0..=1.0).contains(&v) {
                return Err(FaultError::OutOfRange(k, v));
            }
        }
        let pos = [
            ("delay_ms", self.delay_ms),
            ("jitter_ms", self.jitter_ms),
            ("reorder_ms", self.reorder_ms),
            ("garbage_hz", self.garbage_hz),
        ];
        for (k, v) in pos {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(FaultError::OutOfRange(k, v));
            }
        }
        for e in &self.events {
            let (at, rate) = match e {
                FaultEvent::Cut { at_s, .. }
                | FaultEvent::Crash { at_s, .. }
                | FaultEvent::Pilot { at_s }
                | FaultEvent::GpsLoss { at_s } => (*at_s, 0.0),
                FaultEvent::Loss { at_s, rate, .. } => {
                    if !(0.0..=1.0).contains(rate) {
                        return Err(FaultError::OutOfRange("loss.rate", *rate));
                    }
                    (*at_s, 0.0)
                }
                FaultEvent::Garbage { at_s, rate_hz, .. } => (*at_s, *rate_hz),
            };
            if !(at >= 0.0 && at.is_finite()) {
                return Err(FaultError::OutOfRange("at_s", at));
            }
            if !(rate >= 0.0 && rate.is_finite()) {
                return Err(FaultError::OutOfRange("rate_hz", rate));
            }
        }
        Ok(())
    }

    /// Whether the link is cut at `now_s`.
    pub fn is_cut(&self, now_s: f64) -> bool {
        self.events
            .iter()
            .any(|e| matches!(e, FaultEvent::Cut { at_s, until_s } if in_window(now_s, *at_s, *until_s)))
    }

    /// Whether the vehicle is crashed (not running) at `now_s`.
    pub fn is_crashed(&self, now_s: f64) -> bool {
        self.events.iter().any(
            |e| matches!(e, FaultEvent::Crash { at_s, restart_s } if in_window(now_s, *at_s, *restart_s)),
        )
    }

    /// Loss probability at `now_s` (steady loss combined with any window).
    pub fn loss_at(&self, now_s: f64) -> f64 {
        let mut keep = 1.0 - self.loss;
        for e in &self.events {
            if let FaultEvent::Loss { at_s, until_s, rate } = e {
                if in_window(now_s, *at_s, *until_s) {
                    keep *= 1.0 - rate;
                }
            }
        }
        1.0 - keep
    }

    /// Garbage rate at `now_s`, datagrams per second.
    pub fn garbage_hz_at(&self, now_s: f64) -> f64 {
        let mut hz = self.garbage_hz;
        for e in &self.events {
            if let FaultEvent::Garbage { at_s, until_s, rate_hz } = e {
                if in_window(now_s, *at_s, *until_s) {
                    hz += rate_hz;
                }
            }
        }
        hz
    }

    /// Times of pilot takeovers, ascending.
    pub fn pilot_times(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self
            .events
            .iter()
            .filter_map(|e| if let FaultEvent::Pilot { at_s } = e { Some(*at_s) } else { None })
            .collect();
        v.sort_by(f64::total_cmp);
        v
    }

    /// Times of GPS failures, ascending.
    pub fn gps_loss_times(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self
            .events
            .iter()
            .filter_map(|e| if let FaultEvent::GpsLoss { at_s } = e { Some(*at_s) } else { None })
            .collect();
        v.sort_by(f64::total_cmp);
        v
    }

    /// Restart times of crashes that have one, ascending.
    pub fn restart_times(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self
            .events
            .iter()
            .filter_map(|e| if let FaultEvent::Crash { restart_s, .. } = e { *restart_s } else { None })
            .collect();
        v.sort_by(f64::total_cmp);
        v
    }

    /// Whether this configuration does anything at all.
    pub fn is_clean(&self) -> bool {
        self.loss == 0.0
            && self.delay_ms == 0.0
            && self.jitter_ms == 0.0
            && self.duplicate == 0.0
            && self.reorder == 0.0
            && self.garbage_hz == 0.0
            && self.events.is_empty()
    }
}

#[derive(Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Pending {
    due_us: i64,
    order: u64,
    bytes: Vec<u8>,
}

/// Counters of what the fault model did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FaultCounters {
    /// Datagrams offered.
    pub offered: u64,
    /// Datagrams dropped (loss, cut, crash).
    pub dropped: u64,
    /// Extra copies made.
    pub duplicated: u64,
    /// Datagrams held back to reorder.
    pub reordered: u64,
    /// Garbage datagrams produced.
    pub garbage: u64,
}

/// One direction of a faulty link: datagrams in, datagrams out when due.
#[derive(Debug)]
pub struct LinkFaults {
    cfg: FaultConfig,
    rng: ChaCha8Rng,
    queue: BinaryHeap<Reverse<Pending>>,
    order: u64,
    garbage_due_s: Option<f64>,
    /// What it did so far.
    pub counters: FaultCounters,
}

impl LinkFaults {
    /// A faulty link direction with its own seeded randomness.
    pub fn new(cfg: FaultConfig, seed: u64) -> Self {
        Self {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(seed),
            queue: BinaryHeap::new(),
            order: 0,
            garbage_due_s: None,
            counters: FaultCounters::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &FaultConfig {
        &self.cfg
    }

    fn push(&mut self, due_s: f64, bytes: Vec<u8>) {
        self.order += 1;
        self.queue.push(Reverse(Pending { due_us: (due_s * 1e6) as i64, order: self.order, bytes }));
    }

    /// Offers a datagram at `now_s`; it comes out of [`due`](Self::due) later
    /// (or never).
    pub fn submit(&mut self, now_s: f64, bytes: Vec<u8>) {
        self.counters.offered += 1;
        let c = &self.cfg;
        if c.is_cut(now_s) || c.is_crashed(now_s) {
            self.counters.dropped += 1;
            return;
        }
        let loss = c.loss_at(now_s);
        if loss > 0.0 && self.rng.random::<f64>() < loss {
            self.counters.dropped += 1;
            return;
        }
        let copies = if c.duplicate > 0.0 && self.rng.random::<f64>() < c.duplicate { 2 } else { 1 };
        if copies == 2 {
            self.counters.duplicated += 1;
        }
        let mut delays = [0.0f64; 2];
        for d in delays.iter_mut().take(copies) {
            let c = &self.cfg;
            let mut delay_s = c.delay_ms * 1e-3;
            if c.jitter_ms > 0.0 {
                delay_s += self.rng.random::<f64>() * c.jitter_ms * 1e-3;
            }
            if c.reorder > 0.0 && self.rng.random::<f64>() < c.reorder {
                let hold = if c.reorder_ms > 0.0 { c.reorder_ms } else { 50.0 };
                delay_s += hold * 1e-3;
                self.counters.reordered += 1;
            }
            *d = delay_s;
        }
        if copies == 2 {
            self.push(now_s + delays[1], bytes.clone());
        }
        self.push(now_s + delays[0], bytes);
    }

    /// The datagrams due at `now_s`, in delivery order. A link cut or crash
    /// also swallows datagrams still in flight.
    pub fn due(&mut self, now_s: f64) -> Vec<Vec<u8>> {
        let now_us = (now_s * 1e6) as i64;
        let mut out = Vec::new();
        while self.queue.peek().is_some_and(|p| p.0.due_us <= now_us) {
            if let Some(Reverse(p)) = self.queue.pop() {
                out.push(p.bytes);
            }
        }
        if !out.is_empty() && (self.cfg.is_cut(now_s) || self.cfg.is_crashed(now_s)) {
            self.counters.dropped += out.len() as u64;
            out.clear();
        }
        out
    }

    /// When the next datagram in flight is due, if any.
    pub fn next_due_s(&self) -> Option<f64> {
        self.queue.peek().map(|p| p.0.due_us as f64 * 1e-6)
    }

    /// Garbage datagrams to send by `now_s` (random bytes, some of them
    /// starting with a MAVLink magic byte so a parser has to look further).
    pub fn garbage(&mut self, now_s: f64) -> Vec<Vec<u8>> {
        let hz = self.cfg.garbage_hz_at(now_s);
        if hz.is_nan() || hz <= 0.0 || self.cfg.is_crashed(now_s) {
            self.garbage_due_s = None;
            return Vec::new();
        }
        let period = 1.0 / hz;
        // Start when garbage starts; never burst more than a second's worth.
        let mut due = self.garbage_due_s.unwrap_or(now_s).max(now_s - 1.0);
        let mut out = Vec::new();
        while due <= now_s && out.len() < 100_000 {
            due += period;
            let n = self.rng.random_range(1..=280usize);
            let mut b: Vec<u8> = (0..n).map(|_| self.rng.random()).collect();
            match self.rng.random_range(0..3) {
                0 => b[0] = 0xFD,
                1 => b[0] = 0xFE,
                _ => {}
            }
            out.push(b);
        }
        self.garbage_due_s = Some(due);
        self.counters.garbage += out.len() as u64;
        out
    }

    /// When the next garbage datagram is due, if garbage is on.
    pub fn next_garbage_s(&self, now_s: f64) -> Option<f64> {
        (self.cfg.garbage_hz_at(now_s) > 0.0).then_some(self.garbage_due_s.unwrap_or(now_s).max(now_s))
    }
}
