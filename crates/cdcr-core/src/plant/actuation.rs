//! From servo targets to the backbone's shape: the servo's position loop, the cable's play and
//! the antagonistic pairs' slack. Pure functions of one substep, in cable-length units (cm):
//! positive is cable paid out, i.e. a longer path from the base to the end disk (eq 2's sign).

/// One substep of a servo in position mode: a first-order lag towards `target` (the exact
/// discretisation: the error shrinks by `lag_gain = 1 − exp(−dt/τ)`, 1 for `τ = 0`), the step
/// limited to `max_step = v_max·dt`. Returns the new spool position, cm.
#[must_use]
pub fn servo_step(position: f64, target: f64, lag_gain: f64, max_step: f64) -> f64 {
    let desired = if lag_gain >= 1.0 {
        target
    } else {
        position + (target - position) * lag_gain
    };
    if desired.is_nan() {
        // A NaN command propagates to the state, where the controller reports it.
        return desired;
    }
    // `max`/`min`, not `clamp`, which panics on NaN bounds.
    desired.max(position - max_step).min(position + max_step)
}

/// The play operator (backlash): the cable's driven end stays put while the spool moves within
/// `±half_width` of it, and is dragged along beyond. Returns the new driven position, cm.
#[must_use]
pub fn play(driven: f64, spool: f64, half_width: f64) -> f64 {
    driven.max(spool - half_width).min(spool + half_width)
}

/// The shape of one antagonistic pair, cm: cable `a` (1 or 2) needs a path change of `+u`, its
/// opposite `b` (3 or 4) of `−u` (eq 2). A cable cannot be longer than the cable available to
/// it (`u ≤ a`, `−u ≤ b`) but can be slack, so the shape lies in `[−b, a]`; the backbone's
/// elasticity takes it as close to straight (`u = 0`) as that interval allows: a cable paid out
/// beyond what the shape needs goes slack and does not push. If both are pulled in past each
/// other (`a + b < 0`) both are taut and the backbone compresses: the shape is their mean,
/// `(a − b)/2`, as eqs 3–4 read it.
#[must_use]
pub fn pair_shape(a: f64, b: f64) -> f64 {
    let (lo, hi) = (-b, a);
    if lo <= hi {
        0.0_f64.max(lo).min(hi)
    } else {
        0.5 * (a - b)
    }
}

/// Which cables of a pair hang slack for the shape `u` (cm), with a tolerance of `1e-9` cm.
#[must_use]
pub fn pair_slack(a: f64, b: f64, u: f64) -> (bool, bool) {
    const TOLERANCE: f64 = 1e-9;
    (a - u > TOLERANCE, b + u > TOLERANCE)
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;

    #[test]
    fn exact_servo_lands_on_target_and_limited_servo_does_not_overshoot() {
        assert_eq!(servo_step(0.1, 0.3, 1.0, f64::INFINITY), 0.3);
        assert_eq!(servo_step(0.0, 1.0, 1.0, 0.01), 0.01);
        assert_eq!(servo_step(0.0, -1.0, 0.5, 0.01), -0.01);
        assert!((servo_step(0.0, 0.004, 0.5, 0.01) - 0.002).abs() < 1e-18);
        assert!(servo_step(0.0, f64::NAN, 0.5, 0.01).is_nan());
    }

    #[test]
    fn play_is_a_dead_band_on_reversal() {
        let half = 0.025;
        let mut driven = 0.0;
        // Forward: the driven end trails the spool by the half width.
        for k in 1..=100 {
            driven = play(driven, 0.01 * f64::from(k), half);
        }
        assert!((driven - (1.0 - half)).abs() < 1e-12);
        // Reversing: nothing moves for the first 2·half of spool travel.
        let top = driven;
        for k in 1..=5 {
            driven = play(driven, 1.0 - 0.01 * f64::from(k), half);
            assert_eq!(driven, top, "moved within the dead band");
        }
        driven = play(driven, 1.0 - 0.06, half);
        assert!(driven < top);
        assert!((driven - (0.94 + half)).abs() < 1e-12);
        assert_eq!(play(0.3, 0.7, 0.0), 0.7);
    }

    #[test]
    fn a_slack_cable_never_pushes() {
        // Cable 1 paid out by 1 cm, cable 3 untouched: the robot stays straight, cable 1 slack.
        assert_eq!(pair_shape(1.0, 0.0), 0.0);
        assert_eq!(pair_slack(1.0, 0.0, 0.0), (true, false));
        // Cable 3 pulled in by 0.5 cm with cable 1 paid out by 1 cm: cable 3 sets the shape.
        assert_eq!(pair_shape(1.0, -0.5), 0.5);
        assert_eq!(pair_slack(1.0, -0.5, 0.5), (true, false));
        // Matched: both taut.
        assert_eq!(pair_shape(0.5, -0.5), 0.5);
        assert_eq!(pair_slack(0.5, -0.5, 0.5), (false, false));
        // Pulled past each other: both taut, the mean.
        assert_eq!(pair_shape(0.4, -0.6), 0.5);
        // Paying out both never bends the robot either way.
        for a in [0.0, 0.1, 2.0] {
            for b in [0.0, 0.3, 1.0] {
                assert_eq!(pair_shape(a, b), 0.0);
            }
        }
    }
}
