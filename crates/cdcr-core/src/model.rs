//! The linear error model and its prediction (paper eqs 11–19).
//!
//! The state is `s = [x, y, z, θ, α]` and the control `h = [θ̇, α̇]`, with `ṡ = f(s, h) =
//! [J(Θ)·h; h]` (eqs 11–13). Linearised at the reference `(s_d, h_d)` (eq 14), the errors
//! `s̃ = s − s_d`, `w̃ = h − h_d` follow `ds̃/dt = E_t·s̃ + F_t·w̃` (eq 15), discretised by forward
//! Euler with period `T` (eq 16), augmented with the previous control error so the decision
//! variable is the increment `Δw` (eqs 17–18), and rolled out over the horizon (eq 19):
//! `Z = Ψ·ξ + Γ·ΔW`.

use nalgebra::{DMatrix, DVector, SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::error::CoreError;
use crate::kinematics::{JointState, RobotGeometry, jacobian, jacobian_partials};
use crate::trajectory::Reference;

/// Dimension of the state `s`.
pub const STATE_DIM: usize = 5;
/// Dimension of the control `h`.
pub const CONTROL_DIM: usize = 2;
/// Dimension of the augmented state `ξ = [s̃; w̃(k−1)]` (eq 17).
pub const AUGMENTED_DIM: usize = STATE_DIM + CONTROL_DIM;

/// A 5-vector of state.
pub type StateVector = SVector<f64, STATE_DIM>;
/// A 2-vector of control.
pub type ControlVector = SVector<f64, CONTROL_DIM>;
/// A 7-vector of augmented state.
pub type AugmentedVector = SVector<f64, AUGMENTED_DIM>;

/// Largest prediction horizon accepted, steps (a guard against absurd settings).
pub const MAX_PREDICTION_HORIZON: usize = 500;

/// How [`Horizon::control`] counts the control horizon `Md`.
///
/// The paper's Table 1 gives `Md = 1`, and its decision vector is printed
/// `ΔW = [Δw(t|t) … Δw(t+Md|t)]`: `Md + 1` increments. Read that way its `Md = 1` is two free
/// increments (a 4-variable QP); read as "`Md` control moves" (this project's reading, and the
/// usual one in MPC texts) it is one. `PAPER.md` discusses both.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ControlReading {
    /// `control` is the number of free increments (`Md` moves). The default.
    #[default]
    Moves,
    /// `control` is the paper's printed `Md`: `Md + 1` free increments.
    Paper,
}

impl ControlReading {
    /// Its name in configurations and table headers: `moves` or `paper`.
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            ControlReading::Moves => "moves",
            ControlReading::Paper => "paper",
        }
    }
}

/// Prediction and control horizons (Table 1: `Mq = 20`, `Md = 1`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Horizon {
    /// Prediction horizon `Mq`, steps.
    pub prediction: usize,
    /// Control horizon `Md`, steps, counted as [`reading`](Self::reading) says: the free
    /// increments are [`moves`](Self::moves); after them the last control error is held.
    pub control: usize,
    /// How `control` is read: `moves` (the default: `Md` free increments) or `paper` (the
    /// paper's printed `ΔW`, `Md + 1` free increments).
    #[serde(default)]
    pub reading: ControlReading,
}

impl Default for Horizon {
    fn default() -> Self {
        Self::new(20, 1)
    }
}

impl Horizon {
    /// `Mq = prediction`, `Md = control` moves.
    #[must_use]
    pub const fn new(prediction: usize, control: usize) -> Self {
        Self {
            prediction,
            control,
            reading: ControlReading::Moves,
        }
    }

    /// The number of free control increments: `control`, or `control + 1` under the paper's
    /// reading.
    #[must_use]
    pub const fn moves(&self) -> usize {
        match self.reading {
            ControlReading::Moves => self.control,
            ControlReading::Paper => self.control + 1,
        }
    }

    /// The same horizon with `control` counted in moves (what the optimisation uses).
    #[must_use]
    pub const fn in_moves(&self) -> Self {
        Self::new(self.prediction, self.moves())
    }

    /// Checks `MAX_PREDICTION_HORIZON ≥ Mq ≥ moves ≥ 1` (and `control ≥ 1`).
    ///
    /// # Errors
    /// [`CoreError::InvalidHorizon`] otherwise.
    pub fn validate(&self) -> Result<(), CoreError> {
        if self.control == 0
            || self.moves() > self.prediction
            || self.prediction > MAX_PREDICTION_HORIZON
        {
            let at_fault = if self.prediction == 0 || self.prediction > MAX_PREDICTION_HORIZON {
                "prediction"
            } else {
                "control"
            };
            return Err(CoreError::InvalidHorizon {
                path: at_fault.into(),
                prediction: self.prediction,
                control: self.control,
            });
        }
        Ok(())
    }
}

/// The continuous-time error model at one reference point (eqs 14–15):
/// `E_t = ∂f/∂s` (5×5) and `F_t = ∂f/∂h` (5×2), both evaluated at `(s_d, h_d)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorModel {
    /// `E_t`: only its θ and α columns are non-zero, since `f` depends on `s` through `Θ` alone.
    pub e: SMatrix<f64, STATE_DIM, STATE_DIM>,
    /// `F_t = [J(Θ_d); I₂]`.
    pub f: SMatrix<f64, STATE_DIM, CONTROL_DIM>,
}

impl ErrorModel {
    /// Linearises `ṡ = [J(Θ)·h; h]` at `reference` (eq 14).
    #[must_use]
    pub fn linearize(geometry: &RobotGeometry, reference: &Reference) -> Self {
        let joint = JointState::new(reference.state[3], reference.state[4]);
        let rates = ControlVector::from(reference.control);
        let jac = jacobian(geometry, joint);
        let (d_theta, d_alpha) = jacobian_partials(geometry, joint);
        let col_theta = d_theta * rates;
        let col_alpha = d_alpha * rates;
        let mut e = SMatrix::<f64, STATE_DIM, STATE_DIM>::zeros();
        let mut f = SMatrix::<f64, STATE_DIM, CONTROL_DIM>::zeros();
        for row in 0..3 {
            e[(row, 3)] = col_theta[row];
            e[(row, 4)] = col_alpha[row];
            f[(row, 0)] = jac[(row, 0)];
            f[(row, 1)] = jac[(row, 1)];
        }
        f[(3, 0)] = 1.0;
        f[(4, 1)] = 1.0;
        Self { e, f }
    }

    /// Forward-Euler discretisation with period `T` (s), eq 16: `A = I₅ + T·E_t`, `B = T·F_t`.
    #[must_use]
    pub fn discretize(&self, period: f64) -> DiscreteModel {
        DiscreteModel {
            a: SMatrix::identity() + self.e * period,
            b: self.f * period,
        }
    }
}

/// The discrete error model `s̃(k+1) = A·s̃(k) + B·w̃(k)` (eq 16).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DiscreteModel {
    /// `A` (5×5).
    pub a: SMatrix<f64, STATE_DIM, STATE_DIM>,
    /// `B` (5×2).
    pub b: SMatrix<f64, STATE_DIM, CONTROL_DIM>,
}

impl DiscreteModel {
    /// The augmented system of eq 17, `ξ(k+1) = Ã·ξ(k) + B̃·Δw(k)` with
    /// `Ã = [[A, B], [0, I₂]]` and `B̃ = [B; I₂]`; its output is `s̃ = C̃·ξ`, `C̃ = [I₅ 0]` (eq 18).
    #[must_use]
    pub fn augment(&self) -> AugmentedModel {
        let mut a = SMatrix::<f64, AUGMENTED_DIM, AUGMENTED_DIM>::identity();
        a.fixed_view_mut::<STATE_DIM, STATE_DIM>(0, 0)
            .copy_from(&self.a);
        a.fixed_view_mut::<STATE_DIM, CONTROL_DIM>(0, STATE_DIM)
            .copy_from(&self.b);
        let mut b = SMatrix::<f64, AUGMENTED_DIM, CONTROL_DIM>::zeros();
        b.fixed_view_mut::<STATE_DIM, CONTROL_DIM>(0, 0)
            .copy_from(&self.b);
        b[(STATE_DIM, 0)] = 1.0;
        b[(STATE_DIM + 1, 1)] = 1.0;
        AugmentedModel { a, b }
    }
}

/// The augmented system of eqs 17–18.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AugmentedModel {
    /// `Ã` (7×7).
    pub a: SMatrix<f64, AUGMENTED_DIM, AUGMENTED_DIM>,
    /// `B̃` (7×2).
    pub b: SMatrix<f64, AUGMENTED_DIM, CONTROL_DIM>,
}

/// The prediction matrices of eq 19 over a horizon: `Z = Ψ·ξ(k) + Γ·ΔW`, where
/// `Z = [s̃(k+1); …; s̃(k+Mq)]` (5·Mq) and `ΔW = [Δw(k); …; Δw(k+Md−1)]` (2·Md).
///
/// Row block `j` of `Ψ` is `C̃·Ãʲ`; block `(j, i)` of `Γ` is `C̃·Ãʲ⁻ⁱ·B̃` for `i ≤ min(j, Md)`,
/// zero above the diagonal. The matrices are kept between steps so a controller reuses their
/// storage.
#[derive(Clone, Debug, PartialEq)]
pub struct Prediction {
    horizon: Horizon,
    /// `Ψ`, 5·Mq × 7.
    pub psi: DMatrix<f64>,
    /// `Γ`, 5·Mq × 2·Md.
    pub gamma: DMatrix<f64>,
    /// Scratch: `Q_{m+1}` for `m < Mq`, reused between updates.
    blocks: Vec<SMatrix<f64, STATE_DIM, CONTROL_DIM>>,
}

impl Prediction {
    /// Zeroed matrices for `horizon` (its control horizon counted in
    /// [`moves`](Horizon::moves): [`horizon`](Self::horizon) returns it so).
    ///
    /// # Errors
    /// [`CoreError::InvalidHorizon`] for a bad horizon.
    pub fn new(horizon: Horizon) -> Result<Self, CoreError> {
        horizon.validate()?;
        let horizon = horizon.in_moves();
        let rows = STATE_DIM * horizon.prediction;
        Ok(Self {
            horizon,
            psi: DMatrix::zeros(rows, AUGMENTED_DIM),
            gamma: DMatrix::zeros(rows, CONTROL_DIM * horizon.control),
            blocks: Vec::with_capacity(horizon.prediction),
        })
    }

    /// `Ψ` and `Γ` of `model` (eq 19), written in place.
    ///
    /// Uses the block structure of `Ã`: `C̃·Ãʲ = [Aʲ, Qⱼ]` with `Qⱼ = Σ_{i<j} Aⁱ·B`, and
    /// `C̃·Ãᵐ·B̃ = Q_{m+1}`, so one pass of `Aʲ` builds both matrices.
    pub fn update(&mut self, model: &DiscreteModel) {
        let mq = self.horizon.prediction;
        let md = self.horizon.control;
        let mut power = SMatrix::<f64, STATE_DIM, STATE_DIM>::identity(); // A^(j-1)
        let mut sum = SMatrix::<f64, STATE_DIM, CONTROL_DIM>::zeros(); // Q_(j-1)
        // q[m] = Q_(m+1) = Σ_{i≤m} Aⁱ·B, the Γ block m steps below the diagonal.
        let q = &mut self.blocks;
        q.clear();
        for j in 1..=mq {
            sum += power * model.b; // Q_j = Q_(j-1) + A^(j-1)·B
            power = model.a * power; // A^j
            q.push(sum);
            let row = STATE_DIM * (j - 1);
            self.psi
                .fixed_view_mut::<STATE_DIM, STATE_DIM>(row, 0)
                .copy_from(&power);
            self.psi
                .fixed_view_mut::<STATE_DIM, CONTROL_DIM>(row, STATE_DIM)
                .copy_from(&sum);
        }
        for j in 1..=mq {
            let row = STATE_DIM * (j - 1);
            for i in 1..=md {
                let block = if i <= j { q[j - i] } else { SMatrix::zeros() };
                self.gamma
                    .fixed_view_mut::<STATE_DIM, CONTROL_DIM>(row, CONTROL_DIM * (i - 1))
                    .copy_from(&block);
            }
        }
    }

    /// The horizon these matrices are for, `control` in moves.
    #[must_use]
    pub fn horizon(&self) -> Horizon {
        self.horizon
    }

    /// The free response `Ψ·ξ` (the paper's `D(t)`), 5·Mq.
    #[must_use]
    pub fn free_response(&self, xi: &AugmentedVector) -> DVector<f64> {
        &self.psi * xi
    }

    /// The predicted errors `Z = Ψ·ξ + Γ·ΔW` (eq 19).
    ///
    /// # Errors
    /// [`CoreError::DimensionMismatch`] if `increments` is not 2·Md long.
    pub fn predict(
        &self,
        xi: &AugmentedVector,
        increments: &[f64],
    ) -> Result<DVector<f64>, CoreError> {
        if increments.len() != self.gamma.ncols() {
            return Err(CoreError::DimensionMismatch {
                what: "control increments ΔW",
                expected: self.gamma.ncols(),
                got: increments.len(),
            });
        }
        Ok(self.free_response(xi) + &self.gamma * DVector::from_column_slice(increments))
    }
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;
    use crate::kinematics::tip_position;
    use proptest::prelude::*;

    fn reference(theta: f64, alpha: f64, rates: [f64; 2]) -> Reference {
        let p = tip_position(&RobotGeometry::default(), JointState::new(theta, alpha));
        Reference {
            state: [p.x, p.y, p.z, theta, alpha],
            control: rates,
        }
    }

    /// `f(s, h) = [J(Θ)·h; h]`, eq 13.
    fn dynamics(s: &StateVector, h: &ControlVector) -> StateVector {
        let jac = jacobian(&RobotGeometry::default(), JointState::new(s[3], s[4]));
        let v = jac * h;
        StateVector::new(v[0], v[1], v[2], h[0], h[1])
    }

    #[test]
    fn linearisation_matches_finite_differences_of_f() {
        let r = reference(1.2, -0.6, [0.4, 1.3]);
        let model = ErrorModel::linearize(&RobotGeometry::default(), &r);
        let s0 = StateVector::from(r.state);
        let h0 = ControlVector::from(r.control);
        let step = 1e-6;
        for c in 0..STATE_DIM {
            let mut up = s0;
            let mut down = s0;
            up[c] += step;
            down[c] -= step;
            let numeric = (dynamics(&up, &h0) - dynamics(&down, &h0)) / (2.0 * step);
            assert!((model.e.column(c) - numeric).norm() < 1e-6, "E column {c}");
        }
        for c in 0..CONTROL_DIM {
            let mut up = h0;
            let mut down = h0;
            up[c] += step;
            down[c] -= step;
            let numeric = (dynamics(&s0, &up) - dynamics(&s0, &down)) / (2.0 * step);
            assert!((model.f.column(c) - numeric).norm() < 1e-6, "F column {c}");
        }
    }

    /// Brute force: roll `ξ(k+1) = Ã·ξ + B̃·Δw` forward, with `Δw = 0` after `Md` steps, and
    /// read `s̃ = C̃·ξ` at each step.
    fn rollout(
        aug: &AugmentedModel,
        xi: &AugmentedVector,
        dw: &[f64],
        horizon: Horizon,
    ) -> Vec<f64> {
        let mut state = *xi;
        let mut out = Vec::new();
        for j in 0..horizon.prediction {
            let step = if j < horizon.control {
                ControlVector::new(dw[2 * j], dw[2 * j + 1])
            } else {
                ControlVector::zeros()
            };
            state = aug.a * state + aug.b * step;
            out.extend_from_slice(&state.as_slice()[..STATE_DIM]);
        }
        out
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        #[test]
        fn prediction_matches_a_rollout_of_the_augmented_system(
            theta in 1e-6f64..2.9,
            alpha in -3.1f64..3.1,
            rates in proptest::array::uniform2(-3.0f64..3.0),
            period in 0.005f64..0.1,
            mq in 1usize..30,
            md_frac in 0.0f64..1.0,
            xi_values in proptest::array::uniform7(-2.0f64..2.0),
            dw_seed in proptest::collection::vec(-1.0f64..1.0, 60),
        ) {
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, clippy::cast_precision_loss)]
            let md = 1 + ((mq - 1) as f64 * md_frac) as usize;
            let horizon = Horizon::new(mq, md);
            let discrete = ErrorModel::linearize(&RobotGeometry::default(), &reference(theta, alpha, rates))
                .discretize(period);
            let mut prediction = Prediction::new(horizon).expect("valid horizon");
            prediction.update(&discrete);
            let xi = AugmentedVector::from(xi_values);
            let dw = &dw_seed[..2 * md];
            let z = prediction.predict(&xi, dw).expect("right length");
            let brute = rollout(&discrete.augment(), &xi, dw, horizon);
            prop_assert_eq!(z.len(), brute.len());
            for (a, b) in z.iter().zip(&brute) {
                prop_assert!((a - b).abs() < 1e-9 * (1.0 + b.abs()), "{} vs {}", a, b);
            }
            // Ψ and Γ one column at a time, against the rollout of unit vectors.
            for c in 0..AUGMENTED_DIM {
                let unit = AugmentedVector::from_fn(|i, _| f64::from(u8::from(i == c)));
                let col = rollout(&discrete.augment(), &unit, &vec![0.0; 2 * md], horizon);
                for (r, v) in col.iter().enumerate() {
                    prop_assert!((prediction.psi[(r, c)] - v).abs() < 1e-9 * (1.0 + v.abs()));
                }
            }
            for c in 0..2 * md {
                let mut unit = vec![0.0; 2 * md];
                unit[c] = 1.0;
                let col = rollout(&discrete.augment(), &AugmentedVector::zeros(), &unit, horizon);
                for (r, v) in col.iter().enumerate() {
                    prop_assert!((prediction.gamma[(r, c)] - v).abs() < 1e-9 * (1.0 + v.abs()));
                }
            }
        }
    }

    #[test]
    fn horizons_are_validated() {
        assert!(Horizon::new(20, 1).validate().is_ok());
        assert!(Horizon::new(5, 5).validate().is_ok());
        assert!(matches!(
            Horizon::new(3, 4).validate(),
            Err(CoreError::InvalidHorizon {
                prediction: 3,
                control: 4,
                ..
            })
        ));
        assert_eq!(
            Horizon::new(3, 4).validate().unwrap_err().path(),
            Some("control")
        );
        assert_eq!(
            Horizon::new(0, 1).validate().unwrap_err().path(),
            Some("prediction")
        );
        assert!(Horizon::new(3, 0).validate().is_err());
        assert!(Horizon::new(100_000, 1).validate().is_err());
        // The paper's reading counts one more move: Md = 5 of Mq = 5 is 6 moves, too many.
        let paper = |prediction, control| Horizon {
            reading: ControlReading::Paper,
            ..Horizon::new(prediction, control)
        };
        assert_eq!(paper(20, 1).moves(), 2);
        assert_eq!(paper(20, 1).in_moves(), Horizon::new(20, 2));
        assert!(paper(5, 4).validate().is_ok());
        assert!(paper(5, 5).validate().is_err());
        let read: Horizon = serde_json::from_str(r#"{"prediction": 20, "control": 1}"#).unwrap();
        assert_eq!(read, Horizon::new(20, 1));
        let read: Horizon =
            serde_json::from_str(r#"{"prediction": 20, "control": 1, "reading": "paper"}"#)
                .unwrap();
        assert_eq!(read.moves(), 2);
    }

    #[test]
    fn predict_checks_its_input_length() {
        let p = Prediction::new(Horizon::default()).expect("valid");
        assert!(p.predict(&AugmentedVector::zeros(), &[0.0; 3]).is_err());
    }
}
