//! Rig selection: the one place that knows the kinds of rig and how to open each.
//!
//! - `sim`: the simulated lab robot (the core's `lab` plant), no hardware.
//! - `socketcan:IFACE`: the drivers on a SocketCAN interface (not available yet).
//! - `socketcand:HOST:PORT:IFACE`: the drivers on a socketcand server's bus (not available
//!   yet).

use cdcr_core::kinematics::RobotGeometry;
use cdcr_core::plant::PlantConfig;
use cdcr_rig::rig::{PlantRig, Rig};

/// Options every rig kind may use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RigOptions {
    /// Seed of a simulated rig's noise.
    pub seed: u64,
}

/// Why a rig could not be opened.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RigSelectError {
    /// Not a rig specification this bridge knows.
    #[error("unknown rig {0:?}: expected sim, socketcan:IFACE or socketcand:HOST:PORT:IFACE")]
    Unknown(String),
    /// A known kind with missing or bad parts.
    #[error("bad rig specification {spec:?}: {reason}")]
    Malformed {
        /// The specification.
        spec: String,
        /// What is wrong.
        reason: String,
    },
    /// A kind this build cannot drive yet.
    #[error("rig {0:?} is not available yet in this build: use --rig sim")]
    NotAvailable(String),
    /// The rig failed to come up.
    #[error(transparent)]
    Rig(#[from] cdcr_rig::RigError),
}

/// Opens the rig named by `spec`.
///
/// # Errors
/// [`RigSelectError`] for an unknown or malformed specification, a kind not available yet, or
/// a rig that fails to open.
pub fn open_rig(spec: &str, options: &RigOptions) -> Result<Box<dyn Rig>, RigSelectError> {
    let malformed = |reason: &str| RigSelectError::Malformed {
        spec: spec.to_owned(),
        reason: reason.to_owned(),
    };
    match spec
        .split_once(':')
        .map_or((spec, None), |(k, r)| (k, Some(r)))
    {
        ("sim", None) => Ok(Box::new(PlantRig::new(
            &PlantConfig::lab(),
            RobotGeometry::default(),
            options.seed,
        )?)),
        ("socketcan", Some(interface)) if !interface.is_empty() && !interface.contains(':') => {
            Err(RigSelectError::NotAvailable(spec.to_owned()))
        }
        ("socketcan", _) => Err(malformed("expected socketcan:IFACE, e.g. socketcan:can0")),
        ("socketcand", Some(rest)) => {
            let parts: Vec<&str> = rest.split(':').collect();
            match parts.as_slice() {
                [host, port, interface]
                    if !host.is_empty() && !interface.is_empty() && port.parse::<u16>().is_ok() =>
                {
                    Err(RigSelectError::NotAvailable(spec.to_owned()))
                }
                _ => Err(malformed(
                    "expected socketcand:HOST:PORT:IFACE, e.g. socketcand:127.0.0.1:29536:can0",
                )),
            }
        }
        ("socketcand", None) => Err(malformed("expected socketcand:HOST:PORT:IFACE")),
        _ => Err(RigSelectError::Unknown(spec.to_owned())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specifications_are_parsed() {
        let o = RigOptions::default();
        assert_eq!(open_rig("sim", &o).unwrap().kind(), "sim");
        assert!(matches!(
            open_rig("socketcan:can0", &o),
            Err(RigSelectError::NotAvailable(_))
        ));
        assert!(matches!(
            open_rig("socketcand:localhost:29536:can0", &o),
            Err(RigSelectError::NotAvailable(_))
        ));
        assert!(matches!(
            open_rig("socketcan:", &o),
            Err(RigSelectError::Malformed { .. })
        ));
        assert!(matches!(
            open_rig("socketcand:localhost:port:can0", &o),
            Err(RigSelectError::Malformed { .. })
        ));
        assert!(matches!(
            open_rig("sim:x", &o),
            Err(RigSelectError::Unknown(_))
        ));
        assert!(matches!(
            open_rig("robot", &o),
            Err(RigSelectError::Unknown(_))
        ));
    }
}
