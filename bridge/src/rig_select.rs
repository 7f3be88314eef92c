//! Rig selection: the one place that knows the kinds of rig and how to open each.
//!
//! - `sim`: simulated servos and IMU on virtual buses, moved in real time by the core's `lab`
//!   plant, driven through the same drivers as the robot.
//! - `plant`: the core's simulated plant directly, no drivers.
//! - `socketcan:IFACE[,IMU_IFACE]`: the drivers on the robot PC's SocketCAN interfaces.
//! - `socketcand:HOST:PORT:BUS[,IMU_BUS]`: the drivers on a socketcand server's buses.
//!
//! The kinds themselves live in [`cdcr_rig::select`]; this module adds the bridge's options.

use cdcr_rig::rig::Rig;
use cdcr_rig::select::{RigConfig, RigSpec, open};

/// Options every rig kind may use.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RigOptions {
    /// Seed of a simulated rig's noise.
    pub seed: u64,
    /// The rig's configuration (servo protocol and ids, spools, IMU, estimator); `None` is the
    /// lab rig of `docs/rig.md`.
    pub config: Option<RigConfig>,
}

/// Why a rig could not be opened.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RigSelectError {
    /// Not a rig specification this bridge knows, or one with bad parts.
    #[error("bad rig specification {spec:?}: {reason}")]
    Malformed {
        /// The specification.
        spec: String,
        /// What is wrong.
        reason: String,
    },
    /// The rig failed to come up.
    #[error(transparent)]
    Rig(#[from] cdcr_rig::RigError),
}

/// Opens the rig named by `spec` (see [`cdcr_rig::select`]).
///
/// # Errors
/// [`RigSelectError`] for an unknown or malformed specification, or a rig that fails to open.
pub fn open_rig(spec: &str, options: &RigOptions) -> Result<Box<dyn Rig>, RigSelectError> {
    RigSpec::parse(spec).map_err(|e| RigSelectError::Malformed {
        spec: spec.to_owned(),
        reason: e.to_string(),
    })?;
    let config = RigConfig {
        seed: options.seed,
        ..options.config.clone().unwrap_or_default()
    };
    Ok(open(spec, &config)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specifications_are_parsed() {
        let o = RigOptions::default();
        assert_eq!(open_rig("sim", &o).unwrap().kind(), "sim");
        assert_eq!(open_rig("plant", &o).unwrap().kind(), "sim");
        // No kernel CAN on the machines that test this: a clear error, not a panic.
        assert!(matches!(
            open_rig("socketcan:cdcrtest0", &o),
            Err(RigSelectError::Rig(_))
        ));
        // Nobody listens there.
        assert!(matches!(
            open_rig("socketcand:127.0.0.1:9:can0", &o),
            Err(RigSelectError::Rig(_))
        ));
        for bad in ["socketcan:", "socketcand:localhost:port", "sim:x", "robot"] {
            assert!(
                matches!(open_rig(bad, &o), Err(RigSelectError::Malformed { .. })),
                "{bad}"
            );
        }
    }
}
