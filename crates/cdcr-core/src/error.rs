//! The core's typed errors.

use std::borrow::Cow;

use thiserror::Error;

/// Everything that can go wrong in the core. Each variant carries the numbers a user needs to
/// fix the input.
#[derive(Clone, Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum CoreError {
    /// A scalar parameter is out of its valid range (NaN, infinite, negative, absurd).
    #[error("invalid {path} = {value}: {reason}")]
    InvalidParameter {
        /// The parameter's JSON path: its fields' names joined by dots, an array's element by
        /// its index (`controller.weights.state.3`, `plant.servo.time_constant`), the path
        /// `cdcr run --set` takes. A sub-struct's own validation gives the path within it
        /// (`swarm.eta_start`); each parent prefixes its field's name on the way up
        /// ([`CoreError::within`]), so [`ExperimentConfig::validate`](crate::experiment::ExperimentConfig::validate)
        /// names the path within the whole configuration.
        path: Cow<'static, str>,
        /// The rejected value.
        value: f64,
        /// What the value must satisfy.
        reason: &'static str,
    },
    /// The control horizon exceeds the prediction horizon, or one of them is zero.
    #[error(
        "invalid horizons: prediction Mq = {prediction}, control Md = {control}; need Mq ≥ Md ≥ 1"
    )]
    InvalidHorizon {
        /// The JSON path of the horizon that is at fault (`prediction` when it is zero or
        /// above the largest, else `control`), prefixed like
        /// [`InvalidParameter`](Self::InvalidParameter)'s.
        path: Cow<'static, str>,
        /// Prediction horizon `Mq`, steps.
        prediction: usize,
        /// Control horizon `Md`, steps.
        control: usize,
    },
    /// A measured or reference state holds a NaN or an infinity.
    #[error("non-finite {what} at component {index}")]
    NonFinite {
        /// Which quantity (`"measured state"`, `"reference"`, …).
        what: &'static str,
        /// Index of the first non-finite component.
        index: usize,
    },
    /// The reference window is shorter than the controller needs.
    #[error("reference window has {given} samples, the controller needs at least {needed}")]
    ReferenceTooShort {
        /// Samples given.
        given: usize,
        /// Samples needed (`Mq + 1`).
        needed: usize,
    },
    /// The exact QP solver did not reach an optimum.
    #[error("QP solver stopped with status {status} after {iterations} iterations")]
    QpNotSolved {
        /// The solver's own status string.
        status: String,
        /// Interior-point iterations taken.
        iterations: u32,
    },
    /// A problem's dimensions disagree with each other.
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    DimensionMismatch {
        /// Which array.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Actual length.
        got: usize,
    },
}

impl CoreError {
    /// An [`InvalidParameter`](Self::InvalidParameter) at `path` (a JSON path, see there).
    #[must_use]
    pub fn invalid(path: impl Into<Cow<'static, str>>, value: f64, reason: &'static str) -> Self {
        CoreError::InvalidParameter {
            path: path.into(),
            value,
            reason,
        }
    }

    /// The same error seen from the parent that keeps the erring value in its field `field`
    /// (a name, or an array's index): a path `p` becomes `field.p`. Errors without a path are
    /// returned as they are.
    #[must_use]
    pub fn within(self, field: &str) -> Self {
        match self {
            CoreError::InvalidParameter {
                path,
                value,
                reason,
            } => CoreError::InvalidParameter {
                path: prefixed(field, &path),
                value,
                reason,
            },
            CoreError::InvalidHorizon {
                path,
                prediction,
                control,
            } => CoreError::InvalidHorizon {
                path: prefixed(field, &path),
                prediction,
                control,
            },
            other => other,
        }
    }

    /// The JSON path of the erring parameter, for the errors that name one.
    #[must_use]
    pub fn path(&self) -> Option<&str> {
        match self {
            CoreError::InvalidParameter { path, .. } | CoreError::InvalidHorizon { path, .. } => {
                Some(path)
            }
            _ => None,
        }
    }
}

fn prefixed(field: &str, path: &str) -> Cow<'static, str> {
    let mut out = String::with_capacity(field.len() + 1 + path.len());
    out.push_str(field);
    if !path.is_empty() {
        out.push('.');
        out.push_str(path);
    }
    Cow::Owned(out)
}
