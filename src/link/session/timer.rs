//! Timers as data: when a "so long since" check of the session first holds, to the last bit.

/// The first time `now` at which the session's own check `now - since >= period`
/// (or `now - since > period` when `strict`) holds, as f64 arithmetic
/// computes it. `since + period` alone can be one bit off either way, and a
/// `poll_timeout` that is one bit early wakes the caller for nothing, one bit
/// late misses the deadline; the checks themselves stay as they were, so the
/// session behaves exactly as before. `None` when no finite time makes the
/// check hold (a NaN or infinite setting).
pub(crate) fn first_time(since: f64, period: f64, strict: bool) -> Option<f64> {
    let holds = |now: f64| if strict { now - since > period } else { now - since >= period };
    let mut t = since + period;
    if !t.is_finite() {
        return None;
    }
    // Subtraction rounds monotonically, so the boundary is a few bits from
    // `since + period`: walk to it (bounded: far more steps than rounding needs).
    for _ in 0..64 {
        if holds(t) {
            let before = next_down(t);
            if holds(before) {
                t = before;
            } else {
                return Some(t);
            }
        } else {
            t = next_up(t);
        }
    }
    holds(t).then_some(t)
}

/// The earliest of some deadlines.
pub(crate) fn earliest(deadlines: impl IntoIterator<Item = Option<f64>>) -> Option<f64> {
    deadlines.into_iter().flatten().reduce(f64::min)
}

/// The next f64 above a finite `x` (`f64::next_up` is newer than the crate's
/// rust-version).
fn next_up(x: f64) -> f64 {
    if x == 0.0 {
        return f64::from_bits(1);
    }
    let b = x.to_bits();
    f64::from_bits(if x > 0.0 { b + 1 } else { b - 1 })
}

/// The next f64 below a finite `x`.
fn next_down(x: f64) -> f64 {
    -next_up(-x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_time_is_the_exact_boundary_of_the_check() {
        // Decimal clocks round: 3.1 - 0.1 > 3.0 already holds at 3.1.
        for &(since, period) in &[(0.1, 3.0), (0.0, 3.0), (12.3, 0.25), (1e6 + 0.7, 1.0), (5.0, 0.0)] {
            for strict in [false, true] {
                let t = first_time(since, period, strict).expect("finite");
                let holds = |now: f64| if strict { now - since > period } else { now - since >= period };
                assert!(holds(t), "{since} {period} {strict}: holds at {t}");
                assert!(!holds(next_down(t)), "{since} {period} {strict}: not before {t}");
            }
        }
    }

    #[test]
    fn no_deadline_for_a_nan_or_infinite_setting() {
        assert_eq!(first_time(1.0, f64::NAN, false), None);
        assert_eq!(first_time(1.0, f64::INFINITY, true), None);
    }

    #[test]
    fn earliest_skips_the_absent() {
        assert_eq!(earliest([None, Some(3.0), Some(2.0), None]), Some(2.0));
        assert_eq!(earliest([None, None]), None);
    }
}
