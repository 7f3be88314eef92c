//! The core's typed errors.

use thiserror::Error;

/// Everything that can go wrong in the core. Each variant carries the numbers a user needs to
/// fix the input.
#[derive(Clone, Debug, Error, PartialEq)]
#[non_exhaustive]
pub enum CoreError {
    /// A scalar parameter is out of its valid range (NaN, infinite, negative, absurd).
    #[error("invalid {name} = {value}: {reason}")]
    InvalidParameter {
        /// Dotted name of the parameter, as in the configuration (e.g. `horizon.prediction`).
        name: &'static str,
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
