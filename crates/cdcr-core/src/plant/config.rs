//! The configuration of the simulated rig: a plain serde struct with two presets.
//!
//! Every `lab` value, its physical reason and its source are tabulated in `docs/plant.md`.
//! [`Default`] is `lab`, so a partial configuration (`{"imu": {"rate": 400}}`) is the lab rig
//! with one change.

use core::f64::consts::TAU;

use serde::{Deserialize, Serialize};

use crate::cost::{Range, check_range};
use crate::error::CoreError;
use crate::estimate::{EkfSettings, EstimatorConfig, FusionSettings, SensorModel};

/// One degree, rad.
const DEGREE: f64 = core::f64::consts::PI / 180.0;

/// Everything that makes the simulated rig differ from the controller's model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantConfig {
    /// Longest internal integration step, s: each control period is split into
    /// `⌈period/substep⌉` equal substeps so the servo dynamics are resolved at any period.
    /// Typical 0.001 (1 ms); at least 1e-5.
    pub substep: f64,
    /// Time the rig rests, straight and still, before the run starts, s: the IMU and the
    /// estimator run meanwhile, so the estimator starts converged (the EKF learns the
    /// accelerometer bias from zero-velocity updates). Typical 1.0.
    pub rest_time: f64,
    /// How the real robot differs from the nominal geometry the controller uses.
    pub mismatch: MismatchConfig,
    /// The four servos (position mode) and their encoders.
    pub servo: ServoConfig,
    /// The cables between the spools and the end disk.
    pub cable: CableConfig,
    /// A slowly varying joint-space disturbance.
    pub disturbance: DisturbanceConfig,
    /// The IMU on the end disk.
    pub imu: ImuConfig,
    /// Which estimator produces the measurement the controller sees.
    pub estimator: EstimatorConfig,
}

/// Relative errors of the nominal geometry: the true value is `nominal·(1 + error)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MismatchConfig {
    /// Relative error of the backbone length `l`, dimensionless. Typical −0.02 (the silicone
    /// backbone shortened 2 % by the cables' pretension).
    pub length: f64,
    /// Relative error of the cable routing radius `r`, dimensionless. Typical 0.03 (the
    /// paper gives no radius; the nominal 1.5 cm is an assumption).
    pub routing_radius: f64,
}

/// The servos in position mode: each spool tracks its target with a first-order lag under a
/// speed limit.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServoConfig {
    /// Time constant of the position loop's first-order lag, s; 0 follows the target exactly.
    /// Typical 0.03.
    pub time_constant: f64,
    /// Rated speed at the output (the spool), rpm; `None` is unlimited (unless
    /// [`motor_speed`](Self::motor_speed) is given). Typical 200: the QDD-NU80-6's rated
    /// full-load speed, an output figure (its datasheet: 180–250 rpm nominal, 250–367 rpm
    /// no-load, at the output; `docs/plant.md`).
    pub output_speed: Option<f64>,
    /// Rated speed of the motor, rpm on the motor side (the output speed times the
    /// reduction); when given it wins over [`output_speed`](Self::output_speed). Kept so that a
    /// configuration written before `output_speed` existed (`motor_speed: 200`, the `lab`
    /// preset's reading until December 2026) keeps its meaning. Default `None`.
    pub motor_speed: Option<f64>,
    /// Gear reduction between motor and spool, dimensionless. Typical 6 (6:1).
    pub reduction: f64,
    /// Radius of the cable spool, cm. Typical 1.0.
    pub spool_radius: f64,
    /// Resolution of the encoders, cm of cable; 0 reports the exact spool position. Typical
    /// 6.4e-5 (a 14-bit motor-side encoder through 6:1 on a 1 cm spool).
    pub encoder_resolution: f64,
}

impl ServoConfig {
    /// The output (spool) speed limit, rpm: `motor_speed / reduction` if the motor speed is
    /// given, else `output_speed`; `None` when unlimited.
    #[must_use]
    pub fn output_rpm(&self) -> Option<f64> {
        match (self.motor_speed, self.output_speed) {
            (Some(motor), _) => Some(motor / self.reduction),
            (None, output) => output,
        }
    }

    /// The fastest a spool can move cable, cm/s (`∞` when unlimited): `output_rpm / 60 · 2π ·
    /// spool_radius`, 20.9 cm/s for the lab servo (200 rpm at the output on a 1 cm spool).
    #[must_use]
    pub fn cable_speed_limit(&self) -> f64 {
        match self.output_rpm() {
            Some(rpm) => rpm / 60.0 * TAU * self.spool_radius,
            None => f64::INFINITY,
        }
    }
}

/// The cables' hysteresis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CableConfig {
    /// Width of each cable's play band, cm of cable: after a reversal the spool turns this much
    /// before the cable's end moves. Typical 0.05.
    pub backlash: f64,
}

/// A slowly varying joint-space drift (cable creep and stretch under changing tension, load
/// sag), in cable-length units: it adds `(d_u, d_v)` to the shape's `(Δl₁, Δl₂)`. Each axis is
/// a sum of three sinusoids of random frequency (uniform on `[bandwidth/10, bandwidth]`),
/// amplitude and phase, seeded, shifted to start at zero.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// Standard deviation of each axis' sinusoid sum, cm of cable (0 disables it). Typical 0.02
    /// (about 0.8° of bending on a 1.5 cm routing radius).
    pub amplitude: f64,
    /// Highest frequency of the drift, Hz. Typical 0.1.
    pub bandwidth: f64,
}

/// The IMU on the end disk (Xsens MTi-630).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImuConfig {
    /// Output rate, Hz (at most one sample per substep). Typical 100.
    pub rate: f64,
    /// Standard deviation of the orientation error about each of the sensor's three axes, rad:
    /// the measured orientation is `R·Exp(δ)` with `δ` a rotation vector. Typical 0.5° =
    /// 0.00873 rad (the paper: direction error < 0.5°).
    pub orientation_noise: f64,
    /// Correlation time of the orientation error, s (a first-order Gauss–Markov process); 0 is
    /// white noise, independent at every sample. Typical 1.0 (an AHRS filter's slow error).
    pub orientation_correlation_time: f64,
    /// Standard deviation of the accelerometer's white noise at each sample, cm/s². Typical 1.0.
    pub acceleration_noise: f64,
    /// Standard deviation of the accelerometer's constant bias on each axis, cm/s² (the bias
    /// itself is drawn from the seed). Typical 2.0.
    pub acceleration_bias: f64,
}

impl ImuConfig {
    /// The sensor model the estimators are tuned with: this IMU's datasheet figures.
    #[must_use]
    pub fn sensor_model(&self) -> SensorModel {
        SensorModel {
            orientation_noise: self.orientation_noise,
            acceleration_noise: self.acceleration_noise,
            acceleration_bias: self.acceleration_bias,
        }
    }
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self::lab()
    }
}

impl Default for MismatchConfig {
    fn default() -> Self {
        Self::lab()
    }
}

impl Default for ServoConfig {
    fn default() -> Self {
        Self::lab()
    }
}

impl Default for CableConfig {
    fn default() -> Self {
        Self::lab()
    }
}

impl Default for DisturbanceConfig {
    fn default() -> Self {
        Self::lab()
    }
}

impl Default for ImuConfig {
    fn default() -> Self {
        Self::lab()
    }
}

impl MismatchConfig {
    /// The lab rig's mismatch: `l` 2 % short, `r` 3 % wide.
    #[must_use]
    pub const fn lab() -> Self {
        Self {
            length: -0.02,
            routing_radius: 0.03,
        }
    }

    /// No mismatch.
    #[must_use]
    pub const fn none() -> Self {
        Self {
            length: 0.0,
            routing_radius: 0.0,
        }
    }
}

impl ServoConfig {
    /// The paper's QDD-NU80-6 on a 1 cm spool with a 30 ms position loop: 200 rpm at the
    /// output (20.9 cm/s of cable).
    #[must_use]
    pub const fn lab() -> Self {
        Self {
            time_constant: 0.03,
            output_speed: Some(200.0),
            motor_speed: None,
            reduction: 6.0,
            spool_radius: 1.0,
            encoder_resolution: TAU * 1.0 / (16_384.0 * 6.0),
        }
    }

    /// The `lab` servo of the first presets (until December 2026), which read the paper's
    /// 200 rpm as the motor's speed: 3.49 cm/s of cable. For links made then
    /// ([`PlantConfig::preset_of`] generation 1).
    #[must_use]
    pub const fn lab_v1() -> Self {
        Self {
            output_speed: None,
            motor_speed: Some(200.0),
            ..Self::lab()
        }
    }

    /// Servos that follow their targets exactly, unlimited and unquantised.
    #[must_use]
    pub const fn exact() -> Self {
        Self {
            time_constant: 0.0,
            output_speed: None,
            motor_speed: None,
            reduction: 6.0,
            spool_radius: 1.0,
            encoder_resolution: 0.0,
        }
    }
}

impl CableConfig {
    /// 0.05 cm of play per cable.
    #[must_use]
    pub const fn lab() -> Self {
        Self { backlash: 0.05 }
    }

    /// No play.
    #[must_use]
    pub const fn none() -> Self {
        Self { backlash: 0.0 }
    }
}

impl DisturbanceConfig {
    /// 0.02 cm below 0.1 Hz.
    #[must_use]
    pub const fn lab() -> Self {
        Self {
            amplitude: 0.02,
            bandwidth: 0.1,
        }
    }

    /// No disturbance.
    #[must_use]
    pub const fn none() -> Self {
        Self {
            amplitude: 0.0,
            bandwidth: 0.1,
        }
    }
}

impl ImuConfig {
    /// An MTi-630 at 100 Hz.
    #[must_use]
    pub const fn lab() -> Self {
        Self {
            rate: 100.0,
            orientation_noise: 0.5 * DEGREE,
            orientation_correlation_time: 1.0,
            acceleration_noise: 1.0,
            acceleration_bias: 2.0,
        }
    }

    /// A perfect IMU at 100 Hz.
    #[must_use]
    pub const fn perfect() -> Self {
        Self {
            rate: 100.0,
            orientation_noise: 0.0,
            orientation_correlation_time: 0.0,
            acceleration_noise: 0.0,
            acceleration_bias: 0.0,
        }
    }
}

/// The range of a geometry mismatch (`mismatch.length`, `mismatch.routing_radius`), a fraction.
pub const MISMATCH: Range = Range::new(-0.5, 0.5);
/// The range of the servo's time constant, s.
pub const TIME_CONSTANT: Range = Range::new(0.0, 10.0);
/// The range of a servo speed limit (`motor_speed`, `output_speed`, when given), rpm.
pub const SERVO_SPEED: Range = Range::new(1e-3, 1e5);
/// The range of the cable backlash, cm.
pub const BACKLASH: Range = Range::new(0.0, 5.0);
/// The range of the IMU's orientation noise, rad.
pub const ORIENTATION_NOISE: Range = Range::new(0.0, 0.5);

impl PlantConfig {
    /// The robot exactly as the controller models it: no mismatch, servos that follow exactly,
    /// no play, no disturbance, a perfect IMU, the exact state as the measurement. A run on it
    /// reproduces [`IdealPlant`](super::IdealPlant) to rounding.
    #[must_use]
    pub fn ideal() -> Self {
        Self {
            substep: 1e-3,
            rest_time: 0.0,
            mismatch: MismatchConfig::none(),
            servo: ServoConfig::exact(),
            cable: CableConfig::none(),
            disturbance: DisturbanceConfig::none(),
            imu: ImuConfig::perfect(),
            estimator: EstimatorConfig::Exact,
        }
    }

    /// The lab rig as this project models it: a few % of geometry mismatch, 0.05 cm of cable
    /// play, 30 ms servo lag under the QDD-NU80-6's speed limit (200 rpm at the output,
    /// 20.9 cm/s of cable), an
    /// MTi-630 (0.5° orientation error, accelerometer noise and bias), a slow drift, and the
    /// [`Fusion`] estimator.
    ///
    /// Why not the paper's [`Ekf`]: it does track the paper's single-lap tasks (circle 3.9 cm
    /// mean error against fusion's 3.3 cm), but only because the run is short. Between
    /// zero-velocity updates its position drifts without bound: on a three-lap circle its RMS
    /// position error is 9.6 cm against fusion's 0.6 cm and tracking falls to 5.8 cm against
    /// 1.8 cm (`docs/plant.md`). The preset `lab-ekf` is this rig with the EKF.
    ///
    /// [`Fusion`]: crate::estimate::Fusion
    /// [`Ekf`]: crate::estimate::Ekf
    #[must_use]
    pub fn lab() -> Self {
        Self {
            substep: 1e-3,
            rest_time: 1.0,
            mismatch: MismatchConfig::lab(),
            servo: ServoConfig::lab(),
            cable: CableConfig::lab(),
            disturbance: DisturbanceConfig::lab(),
            imu: ImuConfig::lab(),
            estimator: EstimatorConfig::Fusion(FusionSettings::default()),
        }
    }

    /// The `lab` rig measured by the paper's EKF instead of the fusion filter.
    #[must_use]
    pub fn lab_ekf() -> Self {
        Self {
            estimator: EstimatorConfig::Ekf(EkfSettings::default()),
            ..Self::lab()
        }
    }

    /// The names [`preset`](Self::preset) knows.
    pub const PRESETS: [&'static str; 3] = ["ideal", "lab", "lab-ekf"];

    /// A preset by name: `"ideal"`, `"lab"` or `"lab-ekf"`; `None` for another name.
    #[must_use]
    pub fn preset(name: &str) -> Option<Self> {
        Self::preset_of(name, crate::experiment::CONFIG_VERSION)
    }

    /// A preset as version `generation` of the configuration defined it
    /// ([`CONFIG_VERSION`](crate::experiment::CONFIG_VERSION) is the current one):
    /// generation 1, until December 2026, read the lab servo's 200 rpm as the motor's
    /// (3.49 cm/s of cable); generations 2 and 3 read it as the output's (20.9 cm/s). `None` for an
    /// unknown name or generation.
    #[must_use]
    pub fn preset_of(name: &str, generation: u32) -> Option<Self> {
        let mut preset = match name {
            "ideal" => Self::ideal(),
            "lab" => Self::lab(),
            "lab-ekf" => Self::lab_ekf(),
            _ => return None,
        };
        match generation {
            1 => {
                if name != "ideal" {
                    preset.servo = ServoConfig::lab_v1();
                }
            }
            // Version 3 changed solver defaults only: the plant presets are generation 2's.
            2 | crate::experiment::CONFIG_VERSION => {}
            _ => return None,
        }
        Some(preset)
    }

    /// Checks every field: finite, not negative where a negative is meaningless, and not
    /// absurd (nothing that would stall a browser tab, such as a substep below 1e-5 s).
    ///
    /// # Errors
    /// [`CoreError::InvalidParameter`] naming the first offending field.
    pub fn validate(&self) -> Result<(), CoreError> {
        check_range("substep", self.substep, 1e-5, 0.01)?;
        check_range("rest_time", self.rest_time, 0.0, 60.0)?;
        MISMATCH.check("mismatch.length", self.mismatch.length)?;
        MISMATCH.check("mismatch.routing_radius", self.mismatch.routing_radius)?;
        let servo = &self.servo;
        TIME_CONSTANT.check("servo.time_constant", servo.time_constant)?;
        if let Some(rpm) = servo.motor_speed {
            SERVO_SPEED.check("servo.motor_speed", rpm)?;
        }
        if let Some(rpm) = servo.output_speed {
            SERVO_SPEED.check("servo.output_speed", rpm)?;
        }
        check_range("servo.reduction", servo.reduction, 1e-2, 1e4)?;
        check_range("servo.spool_radius", servo.spool_radius, 1e-2, 100.0)?;
        check_range(
            "servo.encoder_resolution",
            servo.encoder_resolution,
            0.0,
            1.0,
        )?;
        BACKLASH.check("cable.backlash", self.cable.backlash)?;
        check_range(
            "disturbance.amplitude",
            self.disturbance.amplitude,
            0.0,
            5.0,
        )?;
        check_range(
            "disturbance.bandwidth",
            self.disturbance.bandwidth,
            1e-4,
            100.0,
        )?;
        let imu = &self.imu;
        check_range("imu.rate", imu.rate, 1.0, 1e5)?;
        ORIENTATION_NOISE.check("imu.orientation_noise", imu.orientation_noise)?;
        check_range(
            "imu.orientation_correlation_time",
            imu.orientation_correlation_time,
            0.0,
            1e4,
        )?;
        check_range("imu.acceleration_noise", imu.acceleration_noise, 0.0, 1e4)?;
        check_range("imu.acceleration_bias", imu.acceleration_bias, 0.0, 1e4)?;
        self.estimator.validate().map_err(|e| e.within("estimator"))
    }
}

#[cfg(test)]
mod tests {
    #[cfg(target_family = "wasm")]
    use wasm_bindgen_test::wasm_bindgen_test as test;

    use super::*;

    #[test]
    fn presets_validate_and_lab_is_the_default() {
        for name in PlantConfig::PRESETS {
            let config = PlantConfig::preset(name).unwrap();
            assert!(config.validate().is_ok(), "{name}");
        }
        assert!(PlantConfig::preset("moon").is_none());
        assert_eq!(PlantConfig::default(), PlantConfig::lab());
        // 200 rpm at the output on a 1 cm spool.
        let limit = ServoConfig::lab().cable_speed_limit();
        assert!((limit - 20.943_951_023_931_955).abs() < 1e-12, "{limit}");
        assert_eq!(ServoConfig::lab().output_rpm(), Some(200.0));
        assert!(ServoConfig::exact().cable_speed_limit().is_infinite());
        // The first presets' reading: 200 rpm at the motor, 200/6 at the spool.
        let old = ServoConfig::lab_v1().cable_speed_limit();
        assert!((old - 3.490_658_503_988_659).abs() < 1e-12, "{old}");
        // A motor speed, when given, wins over the output speed.
        let both = ServoConfig {
            motor_speed: Some(600.0),
            ..ServoConfig::lab()
        };
        assert_eq!(both.output_rpm(), Some(100.0));
        // Presets by version: 1 is the first reading, 2 the current, others unknown.
        assert_eq!(
            PlantConfig::preset_of("lab", 1).unwrap().servo,
            ServoConfig::lab_v1()
        );
        assert_eq!(
            PlantConfig::preset_of("lab-ekf", 1).unwrap().servo,
            ServoConfig::lab_v1()
        );
        assert_eq!(
            PlantConfig::preset_of("ideal", 1),
            Some(PlantConfig::ideal())
        );
        assert_eq!(PlantConfig::preset_of("lab", 2), Some(PlantConfig::lab()));
        assert_eq!(PlantConfig::preset_of("lab", 3), Some(PlantConfig::lab()));
        assert_eq!(PlantConfig::preset_of("lab", 4), None);
    }

    #[test]
    fn serde_round_trip_partial_and_strict() {
        for name in PlantConfig::PRESETS {
            let config = PlantConfig::preset(name).unwrap();
            let json = serde_json::to_string(&config).unwrap();
            let back: PlantConfig = serde_json::from_str(&json).unwrap();
            assert_eq!(back, config, "{json}");
        }
        let partial: PlantConfig =
            serde_json::from_str(r#"{"imu": {"rate": 400}, "estimator": {"kind": "exact"}}"#)
                .unwrap();
        assert!((partial.imu.rate - 400.0).abs() < 1e-12);
        assert!((partial.imu.orientation_noise - ImuConfig::lab().orientation_noise).abs() < 1e-15);
        assert_eq!(partial.estimator, EstimatorConfig::Exact);
        assert!(serde_json::from_str::<PlantConfig>(r#"{"imu": {"ratee": 1}}"#).is_err());
        assert!(serde_json::from_str::<PlantConfig>(r#"{"frobnicate": 1}"#).is_err());
        let unlimited: PlantConfig =
            serde_json::from_str(r#"{"servo": {"motor_speed": null}}"#).unwrap();
        assert_eq!(unlimited.servo.motor_speed, None);
    }

    fn rejected(config: &PlantConfig) -> String {
        match config.validate() {
            Err(CoreError::InvalidParameter { path, .. }) => path.into_owned(),
            other => panic!("expected a rejection, got {other:?}"),
        }
    }

    #[test]
    fn validation_names_the_field() {
        let lab = PlantConfig::lab();
        let cases: Vec<(PlantConfig, &str)> = vec![
            (
                PlantConfig {
                    substep: 1e-6,
                    ..lab.clone()
                },
                "substep",
            ),
            (
                PlantConfig {
                    substep: f64::NAN,
                    ..lab.clone()
                },
                "substep",
            ),
            (
                PlantConfig {
                    rest_time: -1.0,
                    ..lab.clone()
                },
                "rest_time",
            ),
            (
                PlantConfig {
                    mismatch: MismatchConfig {
                        length: -0.9,
                        ..MismatchConfig::lab()
                    },
                    ..lab.clone()
                },
                "mismatch.length",
            ),
            (
                PlantConfig {
                    servo: ServoConfig {
                        time_constant: -0.01,
                        ..ServoConfig::lab()
                    },
                    ..lab.clone()
                },
                "servo.time_constant",
            ),
            (
                PlantConfig {
                    servo: ServoConfig {
                        motor_speed: Some(0.0),
                        ..ServoConfig::lab()
                    },
                    ..lab.clone()
                },
                "servo.motor_speed",
            ),
            (
                PlantConfig {
                    servo: ServoConfig {
                        spool_radius: f64::INFINITY,
                        ..ServoConfig::lab()
                    },
                    ..lab.clone()
                },
                "servo.spool_radius",
            ),
            (
                PlantConfig {
                    cable: CableConfig { backlash: -0.05 },
                    ..lab.clone()
                },
                "cable.backlash",
            ),
            (
                PlantConfig {
                    disturbance: DisturbanceConfig {
                        bandwidth: 0.0,
                        ..DisturbanceConfig::lab()
                    },
                    ..lab.clone()
                },
                "disturbance.bandwidth",
            ),
            (
                PlantConfig {
                    imu: ImuConfig {
                        rate: 0.0,
                        ..ImuConfig::lab()
                    },
                    ..lab.clone()
                },
                "imu.rate",
            ),
            (
                PlantConfig {
                    imu: ImuConfig {
                        orientation_noise: f64::NAN,
                        ..ImuConfig::lab()
                    },
                    ..lab.clone()
                },
                "imu.orientation_noise",
            ),
            (
                PlantConfig {
                    imu: ImuConfig {
                        acceleration_bias: -1.0,
                        ..ImuConfig::lab()
                    },
                    ..lab.clone()
                },
                "imu.acceleration_bias",
            ),
            (
                PlantConfig {
                    estimator: EstimatorConfig::Ekf(EkfSettings {
                        zupt_noise: 0.0,
                        ..EkfSettings::default()
                    }),
                    ..lab.clone()
                },
                "estimator.zupt_noise",
            ),
        ];
        for (config, field) in &cases {
            assert_eq!(rejected(config), *field);
        }
    }
}
