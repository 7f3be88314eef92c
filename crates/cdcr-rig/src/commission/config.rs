//! Commissioning's figures: speeds, thresholds, the pretension and the tolerances, with units.

use crate::error::RigError;

/// What commissioning does and when it gives up (see the [module documentation](super)).
/// Currents are the drives' own readings (SCA current; CiA 402 the torque-producing current of
/// 0x6077, or 0x6078), as *loads*: `|I − I₀|`, the change from the rest current `I₀` read with
/// every cable slack. A load `L` (A) is a cable tension `T = L·N·k_t/r` (N: gear ratio, `k_t`
/// the motor's torque constant, N·m/A, `r` the spool radius, m); on the simulated rig
/// ([`crate::sim::cables::CableMechanics`]) 1 A is 20 N.
///
/// The defaults suit the simulated rig; on a real one, read the rest and take-up loads that
/// `cdcr-rig commission` prints and set `contact_a` a few times above the friction load seen
/// while the slack is taken up, and `pretension_a` to the tension the robot should hold.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CommissionConfig {
    /// How far every cable is paid out from where it is before the slack is taken up, cm:
    /// more than the stretch of a cable left pretensioned, so that the rest current `I₀` is
    /// read with every cable slack. Default 0.3.
    pub release_cm: f64,
    /// Cable speed of the release, the take-up and the balancing moves, cm/s. Default 0.25.
    pub speed_cm_s: f64,
    /// How far a cable is pulled in past its released position, at most, without tightening
    /// (the release included), cm: beyond it the cable "never tightens" (unhooked, broken,
    /// off its spool, or a contact threshold above what its drive reports). Default 3.0.
    pub max_take_up_cm: f64,
    /// The load at which a cable counts as tight while its slack is taken up, A: above the
    /// friction load of a slack cable moving at `speed_cm_s`, and above the noise. Default
    /// 0.05 (1 N on the simulated rig).
    pub contact_a: f64,
    /// The pretension: each cable's load at the commissioned straight pose, A. Default 0.25
    /// (5 N on the simulated rig).
    pub pretension_a: f64,
    /// How close a pair's mean load must come to `pretension_a`, A. Default 0.02.
    pub pretension_tolerance_a: f64,
    /// How close a pair's two loads must be, A: the pair is balanced, the robot straight in its
    /// plane. The bend this leaves is `ΔL/(c·k_b)` cm of the pair's shape (the simulated rig:
    /// 0.005 A is 0.005 cm, 0.2°). Default 0.005.
    pub balance_tolerance_a: f64,
    /// The largest current any drive may read during commissioning, A (in magnitude, the rest
    /// current included): beyond it commissioning stops every drive. Default 1.0.
    pub current_limit_a: f64,
    /// How long the cables rest after a move before their loads are read, s. Default 0.3.
    pub settle_s: f64,
    /// How long the loads are averaged at rest, s. Default 0.3.
    pub measure_s: f64,
    /// The largest balancing move of one cable, cm. Default 0.1.
    pub max_step_cm: f64,
    /// First guess of how fast a pair's mean load rises as both cables are pulled in, A per cm
    /// (the simulated rig: `c·k_ax` = 2.5); each move refines it. Default 2.5.
    pub common_a_per_cm: f64,
    /// First guess of how fast a pair's load difference changes as one cable is pulled in and
    /// the other paid out by as much, A per cm (the simulated rig: `c·k_b` = 1.0); each move
    /// refines it. Default 1.0.
    pub differential_a_per_cm: f64,
    /// Balancing moves at most, before the pairs "do not balance". Default 40.
    pub max_moves: u32,
    /// Whether the IMU's tilt is checked at the balanced pose (false: a rig without an IMU;
    /// the zeros then rest on the tensions alone). Default true.
    pub check_tilt: bool,
    /// How long the IMU's acceleration is averaged at the balanced pose, s. Default 2.0.
    pub tilt_window_s: f64,
    /// The largest tilt of the end disk from the base's vertical at the balanced pose, deg:
    /// beyond it the robot is not straight (a cable misrouted, friction holding a bend) or the
    /// IMU sits askew by more than a mounting correction should absorb. Default 2.0.
    pub tilt_tolerance_deg: f64,
    /// Upward in the robot's base frame (unit vector; the base's `z` up for a robot standing
    /// on its base, `[0, 0, −1]` for one hanging from it). Default `[0, 0, 1]`.
    pub up: [f64; 3],
    /// Whether the tilt measured at the balanced pose becomes the IMU's mounting correction
    /// (its roll and pitch on the end disk; heading is not observable from gravity). Default
    /// true.
    pub correct_mounting: bool,
}

impl Default for CommissionConfig {
    fn default() -> Self {
        Self {
            release_cm: 0.3,
            speed_cm_s: 0.25,
            max_take_up_cm: 3.0,
            contact_a: 0.05,
            pretension_a: 0.25,
            pretension_tolerance_a: 0.02,
            balance_tolerance_a: 0.005,
            current_limit_a: 1.0,
            settle_s: 0.3,
            measure_s: 0.3,
            max_step_cm: 0.1,
            common_a_per_cm: 2.5,
            differential_a_per_cm: 1.0,
            max_moves: 40,
            check_tilt: true,
            tilt_window_s: 2.0,
            tilt_tolerance_deg: 2.0,
            up: [0.0, 0.0, 1.0],
            correct_mounting: true,
        }
    }
}

impl CommissionConfig {
    /// Checks every figure is finite and in range: thresholds that order `contact_a <
    /// pretension_a < current_limit_a`, positive speeds, windows and tolerances, a unit `up`.
    ///
    /// # Errors
    /// [`RigError::Config`] naming the first bad field.
    pub fn validate(&self) -> Result<(), RigError> {
        let bad = |what: String| Err(RigError::Config(format!("commission: {what}")));
        for (name, value) in [
            ("speed_cm_s", self.speed_cm_s),
            ("max_take_up_cm", self.max_take_up_cm),
            ("contact_a", self.contact_a),
            ("pretension_a", self.pretension_a),
            ("pretension_tolerance_a", self.pretension_tolerance_a),
            ("balance_tolerance_a", self.balance_tolerance_a),
            ("current_limit_a", self.current_limit_a),
            ("measure_s", self.measure_s),
            ("max_step_cm", self.max_step_cm),
            ("common_a_per_cm", self.common_a_per_cm),
            ("differential_a_per_cm", self.differential_a_per_cm),
            ("tilt_window_s", self.tilt_window_s),
            ("tilt_tolerance_deg", self.tilt_tolerance_deg),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return bad(format!("{name} = {value} must be positive"));
            }
        }
        for (name, value) in [("release_cm", self.release_cm), ("settle_s", self.settle_s)] {
            if !(value.is_finite() && value >= 0.0) {
                return bad(format!("{name} = {value} must be ≥ 0"));
            }
        }
        if self.release_cm >= self.max_take_up_cm {
            return bad(format!(
                "release_cm = {} must be below max_take_up_cm = {}",
                self.release_cm, self.max_take_up_cm
            ));
        }
        if !(self.contact_a < self.pretension_a && self.pretension_a < self.current_limit_a) {
            return bad(format!(
                "the loads must order contact_a ({}) < pretension_a ({}) < current_limit_a ({})",
                self.contact_a, self.pretension_a, self.current_limit_a
            ));
        }
        if self.max_moves == 0 {
            return bad("max_moves must be at least 1".into());
        }
        let norm = self.up.iter().map(|u| u * u).sum::<f64>().sqrt();
        if !(norm.is_finite() && (norm - 1.0).abs() < 1e-6) {
            return bad(format!("up = {:?} must be a unit vector", self.up));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_figures_do_not() {
        assert!(CommissionConfig::default().validate().is_ok());
        for bad in [
            CommissionConfig {
                contact_a: 0.3,
                ..CommissionConfig::default()
            },
            CommissionConfig {
                speed_cm_s: 0.0,
                ..CommissionConfig::default()
            },
            CommissionConfig {
                up: [0.0, 0.0, 2.0],
                ..CommissionConfig::default()
            },
            CommissionConfig {
                release_cm: 3.0,
                ..CommissionConfig::default()
            },
            CommissionConfig {
                settle_s: f64::NAN,
                ..CommissionConfig::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
        let c: CommissionConfig = serde_json::from_str(r#"{"pretension_a": 0.3}"#).unwrap();
        assert!((c.pretension_a - 0.3).abs() < 1e-12);
        assert!(serde_json::from_str::<CommissionConfig>(r#"{"pretension": 0.3}"#).is_err());
    }
}
