//! Storing commissioning's result in the rig configuration file: only the zeros and the IMU
//! mounting change, the file is replaced atomically (a temporary file renamed over it) and the
//! previous one is kept as `NAME.bak`; a file that cannot be updated is left as it was.
#![allow(clippy::unwrap_used)]

use std::fs;

use cdcr_rig::commission::{
    CommissionResult, ConfigFileError, backup_path, file::commissioned_json, save_commissioning,
};
use cdcr_rig::imu::ImuMounting;
use cdcr_rig::select::{RigConfig, ServoProtocol};
use nalgebra::UnitQuaternion;

fn result(zeros: [f64; 4]) -> CommissionResult {
    CommissionResult {
        zeros,
        previous_zeros: [0.0; 4],
        slack_cm: [0.5; 4],
        take_up_cm: [0.6; 4],
        rest_currents_a: [0.0; 4],
        loads_a: [0.25; 4],
        pretension_a: 0.25,
        moves: 2,
        tilt: None,
        imu_misalignment_deg: Some(0.7),
        mounting: Some(ImuMounting {
            disk_from_sensor: UnitQuaternion::from_euler_angles(0.01, -0.004, 0.0),
            ..ImuMounting::default()
        }),
        mounting_corrected: true,
        alignment_advice: String::new(),
        duration_s: 10.0,
    }
}

fn entries(dir: &std::path::Path) -> Vec<String> {
    let mut names: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

#[test]
fn the_configuration_is_replaced_atomically_and_the_previous_one_kept() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.json");
    let original = r#"{ "servo": "cia402", "servo_ids": [5, 6, 7, 8],
        "spools": [
          { "radius": 1.0, "gear_ratio": 6.0, "direction": 1.0, "zero": 0.0 },
          { "radius": 1.0, "gear_ratio": 6.0, "direction": -1.0, "zero": 0.0 },
          { "radius": 1.2, "gear_ratio": 6.0, "direction": 1.0, "zero": 0.0 },
          { "radius": 1.0, "gear_ratio": 6.0, "direction": 1.0, "zero": 0.0 }
        ],
        "commission": { "pretension_a": 0.3 } }"#;
    fs::write(&path, original).unwrap();

    let first = result([1.5, -0.25, 2.0, -3.125]);
    let saved = save_commissioning(&path, &first).unwrap();
    assert_eq!(saved.path, path);
    assert_eq!(saved.previous, Some(dir.path().join("rig.json.bak")));
    assert_eq!(backup_path(&path), dir.path().join("rig.json.bak"));
    // The previous file, byte for byte; nothing else left behind.
    assert_eq!(
        fs::read_to_string(dir.path().join("rig.json.bak")).unwrap(),
        original
    );
    assert_eq!(entries(dir.path()), ["rig.json", "rig.json.bak"]);

    let config: RigConfig = serde_json::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(config.spools.map(|s| s.zero), first.zeros);
    assert_eq!(Some(config.imu_mounting), first.mounting);
    // Everything else as the file had it.
    assert_eq!(config.servo, ServoProtocol::Cia402);
    assert_eq!(config.servo_ids, [5, 6, 7, 8]);
    assert_eq!(config.spools[1].direction, -1.0);
    assert_eq!(config.spools[2].radius, 1.2);
    assert!((config.commission.pretension_a - 0.3).abs() < 1e-12);
    assert!(!config.absolute_encoders);

    // Again: the first commissioned file becomes the backup.
    let first_text = fs::read_to_string(&path).unwrap();
    let second = result([1.0, 1.0, 1.0, 1.0]);
    save_commissioning(&path, &second).unwrap();
    assert_eq!(
        fs::read_to_string(dir.path().join("rig.json.bak")).unwrap(),
        first_text
    );
    let config: RigConfig = serde_json::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(config.spools.map(|s| s.zero), second.zeros);
    assert_eq!(entries(dir.path()), ["rig.json", "rig.json.bak"]);
}

#[test]
fn a_new_file_is_created_and_a_bad_one_left_alone() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("new.json");
    let saved = save_commissioning(&path, &result([0.5; 4])).unwrap();
    assert_eq!(saved.previous, None);
    let config: RigConfig = serde_json::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(config.spools.map(|s| s.zero), [0.5; 4]);
    assert_eq!(config.servo, RigConfig::default().servo);

    // Not JSON, or not a configuration: refused, the file unchanged, no backup made.
    for bad in [
        "{ not json",
        r#"{ "servos": "sca" }"#,
        r#"{ "spools": [1, 2] }"#,
        "[1]",
    ] {
        let path = dir.path().join("bad.json");
        fs::write(&path, bad).unwrap();
        let e = save_commissioning(&path, &result([0.5; 4])).unwrap_err();
        assert!(
            matches!(
                e,
                ConfigFileError::Json { .. } | ConfigFileError::Invalid(_)
            ),
            "{bad}: {e}"
        );
        assert_eq!(fs::read_to_string(&path).unwrap(), bad);
        assert!(!dir.path().join("bad.json.bak").exists());
    }
    // A zero that is not finite does not validate.
    let e = commissioned_json(None, &result([f64::NAN; 4]), &path).unwrap_err();
    assert!(matches!(e, ConfigFileError::Invalid(_)), "{e}");
    // A directory that does not exist: an I/O error, nothing written.
    let missing = dir.path().join("no-such-dir").join("rig.json");
    let e = save_commissioning(&missing, &result([0.5; 4])).unwrap_err();
    assert!(matches!(e, ConfigFileError::Io { .. }), "{e}");
    assert_eq!(
        entries(dir.path()),
        ["bad.json", "new.json"],
        "no temporary file left behind"
    );
}
