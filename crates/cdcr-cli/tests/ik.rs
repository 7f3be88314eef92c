//! `cdcr ik` end to end: the nearest reachable configuration, its residual, the tolerance.

use std::process::{Command, Output};

use cdcr_core::kinematics::{JointState, RobotGeometry, jacobian, tip_position};

fn cdcr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cdcr"))
        .args(args)
        .output()
        .expect("cdcr runs")
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

/// The JSON object `cdcr ik` prints, with its three numbers.
fn ik_ok(args: &[&str]) -> (f64, f64, f64) {
    let out = cdcr(&[&["ik"], args].concat());
    assert!(out.status.success(), "ik {args:?} failed: {}", stderr(&out));
    let value: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("ik prints JSON on stdout");
    let object = value.as_object().expect("a JSON object");
    let mut keys: Vec<&str> = object.keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(keys, ["alpha", "residual_cm", "theta"], "{value}");
    let number = |key: &str| value[key].as_f64().expect("a number");
    (number("theta"), number("alpha"), number("residual_cm"))
}

/// Exit code 2 and one line on stderr that contains every needle.
fn assert_refused(args: &[&str], needles: &[&str]) {
    let out = cdcr(&[&["ik"], args].concat());
    let message = stderr(&out);
    assert_eq!(out.status.code(), Some(2), "ik {args:?}: {message}");
    assert!(out.stdout.is_empty(), "nothing on stdout when refused");
    assert_eq!(
        message.trim_end().lines().count(),
        1,
        "one line: {message:?}"
    );
    for needle in needles {
        assert!(
            message.contains(needle),
            "{message:?} should name {needle:?}"
        );
    }
}

#[test]
fn the_readme_example_is_met_halfway() {
    // README: `cdcr ik --x 10.69 --y 18.52 --z 5.73`, the paper's check value rounded.
    let (theta, alpha, residual) = ik_ok(&["--x", "10.69", "--y", "18.52", "--z", "5.73"]);
    assert!(residual > 0.0 && residual < 0.01, "residual {residual} cm");
    assert!(
        (theta - 5.0 * std::f64::consts::PI / 6.0).abs() < 1e-3,
        "θ {theta}"
    );
    assert!(
        (alpha - std::f64::consts::PI / 3.0).abs() < 1e-3,
        "α {alpha}"
    );
}

#[test]
fn a_reachable_point_has_no_residual() {
    let theta = (5.0 * std::f64::consts::PI / 6.0).to_string();
    let alpha = (std::f64::consts::PI / 3.0).to_string();
    let out = cdcr(&["fk", "--theta", &theta, "--alpha", &alpha]);
    let p: serde_json::Value = serde_json::from_slice(&out.stdout).expect("fk JSON");
    let (x, y, z) = (p["x"].to_string(), p["y"].to_string(), p["z"].to_string());
    let (t, a, residual) = ik_ok(&["--x", &x, "--y", &y, "--z", &z]);
    assert!(residual < 1e-12, "residual {residual}");
    assert!((t - 5.0 * std::f64::consts::PI / 6.0).abs() < 1e-12);
    assert!((a - std::f64::consts::PI / 3.0).abs() < 1e-12);
    // The straight robot, exactly.
    assert_eq!(
        ik_ok(&["--x", "0", "--y", "0", "--z", "30"]),
        (0.0, 0.0, 0.0)
    );
}

#[test]
fn five_cm_off_is_refused_unless_tolerated() {
    // 5 cm above the straight tip.
    assert_refused(
        &["--x", "0", "--y", "0", "--z", "35"],
        &[
            "5.0000 cm off the surface",
            "tolerance of 0.3 cm",
            "--tolerance",
        ],
    );
    // 5 cm off a bent pose, along the surface normal.
    let g = RobotGeometry::default();
    let j = JointState::new(1.2, -0.7);
    let jac = jacobian(&g, j);
    let normal = jac.column(0).cross(&jac.column(1)).normalize();
    let p = tip_position(&g, j) + 5.0 * normal;
    let (x, y, z) = (p.x.to_string(), p.y.to_string(), p.z.to_string());
    let point = ["--x", x.as_str(), "--y", y.as_str(), "--z", z.as_str()];
    assert_refused(&point, &["5.0000 cm off the surface"]);
    let (theta, alpha, residual) = ik_ok(&[&point[..], &["--tolerance", "5.5"]].concat());
    assert!((residual - 5.0).abs() < 1e-6, "residual {residual}");
    assert!(
        (theta - 1.2).abs() < 1e-6 && (alpha + 0.7).abs() < 1e-6,
        "({theta}, {alpha})"
    );
    // The default tolerance is 1 % of the length.
    ik_ok(&["--x", "0", "--y", "0", "--z", "50.4", "--length", "50"]);
    assert_refused(
        &["--x", "0", "--y", "0", "--z", "50.6", "--length", "50"],
        &["0.6000 cm", "tolerance of 0.5 cm"],
    );
}

#[test]
fn bad_tolerances_exit_2() {
    for bad in ["-0.1", "NaN", "inf"] {
        assert_refused(
            &["--x", "0", "--y", "0", "--z", "30", "--tolerance", bad],
            &["tolerance"],
        );
    }
    // Zero accepts only what is on the surface to rounding.
    ik_ok(&["--x", "0", "--y", "0", "--z", "30", "--tolerance", "0"]);
    assert_refused(
        &[
            "--x",
            "10.69",
            "--y",
            "18.52",
            "--z",
            "5.73",
            "--tolerance",
            "0",
        ],
        &["0.0006 cm off the surface", "tolerance of 0 cm"],
    );
}
