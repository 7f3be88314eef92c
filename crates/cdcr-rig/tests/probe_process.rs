//! `cdcr-rig probe` against simulated rigs served by `cdcr-socketcand` in another process,
//! each built right or wrong by the daemon's flags: the report (`--json`) and the exit status.
#![allow(clippy::unwrap_used, clippy::print_stderr)]

use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;
use common::start;

/// How long each probe listens: forty MTi groups.
const LISTEN_MS: &str = "400";

/// Runs `cdcr-rig probe --json` with `args`; returns its exit status, report and duration.
fn probe(args: &[&str]) -> (i32, Value, Duration) {
    let started = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_cdcr-rig"))
        .args(["probe", "--json", "--listen-ms", LISTEN_MS])
        .args(args)
        .output()
        .unwrap();
    let took = started.elapsed();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let report = serde_json::from_str(&stdout).unwrap_or_else(|e| {
        panic!(
            "not a JSON report ({e}): {stdout}\nstderr: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out.status.code().unwrap(), report, took)
}

/// The daemon with `daemon_args`, probed on `buses` (`can0,can1`) with `probe_args`.
fn probe_daemon(daemon_args: &[&str], buses: &str, probe_args: &[&str]) -> (i32, Value) {
    let (_daemon, addr) = start(daemon_args);
    let rig = format!("socketcand:{addr}:{buses}");
    let mut args = vec!["--rig", rig.as_str()];
    args.extend_from_slice(probe_args);
    let (code, report, took) = probe(&args);
    eprintln!("probe of {daemon_args:?} on {buses}: {took:?}, exit {code}");
    assert!(took < Duration::from_secs(5), "{took:?}");
    (code, report)
}

/// The findings of one code, as (severity, device, message).
fn findings<'a>(report: &'a Value, code: &str) -> Vec<(&'a str, &'a str, &'a str)> {
    report["findings"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f["code"] == code)
        .map(|f| {
            (
                f["severity"].as_str().unwrap(),
                f["device"].as_str().unwrap_or(""),
                f["message"].as_str().unwrap(),
            )
        })
        .collect()
}

/// The codes of the findings that are errors, sorted.
fn errors(report: &Value) -> Vec<&str> {
    let mut codes: Vec<&str> = report["findings"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f["severity"] == "error")
        .map(|f| f["code"].as_str().unwrap())
        .collect();
    codes.sort_unstable();
    codes
}

fn present(report: &Value) -> Vec<bool> {
    report["servos"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["present"].as_bool().unwrap())
        .collect()
}

/// The MTi's measured rate is the configured 100 Hz, within 15 %.
fn assert_imu_rate(report: &Value) {
    let rate = report["imu"]["rate_hz"].as_f64().unwrap();
    assert!((85.0..115.0).contains(&rate), "{rate} Hz");
    assert_eq!(report["imu"]["expected_rate_hz"], 100.0);
}

#[test]
fn a_complete_sca_rig_is_all_there() {
    let (code, report) = probe_daemon(&["--sim"], "can0,can1", &[]);
    assert_eq!(code, 0, "{report:#}");
    assert_eq!(
        (report["complete"].as_bool(), report["ok"].as_bool()),
        (Some(true), Some(true))
    );
    assert!(errors(&report).is_empty(), "{report:#}");
    assert_eq!(present(&report), [true; 4]);
    for (i, s) in report["servos"].as_array().unwrap().iter().enumerate() {
        assert_eq!(s["id"], i + 1);
        assert_eq!(s["bus"], "can0");
        let sca = &s["sca"];
        assert_eq!(sca["online"], true, "{s:#}");
        assert_eq!(sca["powered"], false, "the probe powers nothing: {s:#}");
        assert_eq!(sca["mode"], "Current");
        assert_eq!(sca["alarms"], 0);
        assert!(
            sca["position_turns"].as_f64().unwrap().abs() < 0.01,
            "{s:#}"
        );
        assert!(sca["unanswered"].as_array().unwrap().is_empty(), "{s:#}");
    }
    let imu = &report["imu"];
    assert_eq!(
        (imu["present"].as_bool(), imu["bus"].as_str()),
        (Some(true), Some("can1"))
    );
    assert_eq!(imu["heard_on"], serde_json::json!(["can1"]));
    assert_eq!(imu["messages"].as_array().unwrap().len(), 7, "{imu:#}");
    assert_imu_rate(&report);
    let q: Vec<f64> = imu["quaternion"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_f64().unwrap())
        .collect();
    assert!(q[0] > 0.99, "the robot rests straight: {q:?}");
    assert_eq!(imu["status_word"], 3);
    assert!(report["unconfigured"].as_array().unwrap().is_empty());
    assert!(report["foreign"].as_array().unwrap().is_empty());
    for bus in report["buses"].as_array().unwrap() {
        assert!(bus["error"].is_null(), "{bus:#}");
        assert_eq!(bus["state"], "Unknown", "socketcand reports bus-off only");
    }
    // Reads only: heartbeat, power state, mode, alarms, combined read per servo (a retry on a
    // slow machine at most), nothing to the MTi.
    let sent = report["buses"][0]["sent"].as_u64().unwrap();
    assert!((20..=25).contains(&sent), "{sent}");
    assert_eq!(report["buses"][1]["sent"], 0);
}

#[test]
fn a_complete_cia402_rig_is_all_there() {
    let config =
        std::env::temp_dir().join(format!("cdcr-probe-cia402-{}.json", std::process::id()));
    std::fs::write(&config, r#"{"servo": "cia402"}"#).unwrap();
    let (code, report) = probe_daemon(
        &["--sim", "--servo", "cia402"],
        "can0,can1",
        &["--rig-config", config.to_str().unwrap()],
    );
    let _ = std::fs::remove_file(&config);
    assert_eq!(code, 0, "{report:#}");
    assert_eq!(report["servo_protocol"], "cia402");
    assert!(errors(&report).is_empty(), "{report:#}");
    assert_eq!(present(&report), [true; 4]);
    for (i, s) in report["servos"].as_array().unwrap().iter().enumerate() {
        let c = &s["cia402"];
        assert_eq!(c["device_type"], 0x0002_0192, "{c:#}");
        assert_eq!(c["identity"]["product_code"], 0x402);
        assert_eq!(c["identity"]["serial"], i + 1);
        assert_eq!(c["state"], "SWITCH ON DISABLED (statusword 0x0250)");
        assert_eq!(c["heartbeat_producer_ms"], 0);
        assert_eq!(c["heartbeats"], 0);
        let objects: Vec<(u64, bool)> = c["objects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|o| {
                (
                    o["index"].as_u64().unwrap(),
                    o["present"].as_bool().unwrap(),
                )
            })
            .collect();
        assert_eq!(
            objects,
            [
                (0x6075, true),
                (0x606C, true),
                (0x6077, false),
                (0x6078, true),
                (0x1016, true)
            ]
        );
        assert!(c["unanswered"].as_array().unwrap().is_empty(), "{c:#}");
    }
    // The simulated drives beat only once enabled: a note each, not a warning.
    let off = findings(&report, "heartbeat-off");
    assert_eq!(off.len(), 4);
    assert!(
        off.iter().all(|(severity, _, _)| *severity == "info"),
        "{off:?}"
    );
    assert_imu_rate(&report);
}

#[test]
fn a_missing_servo_is_named_and_fails_the_probe() {
    let (code, report) = probe_daemon(&["--sim", "--absent-servo", "3"], "can0,can1", &[]);
    assert_eq!(code, 1, "{report:#}");
    assert_eq!(report["complete"], false);
    assert_eq!(present(&report), [true, true, false, true]);
    assert_eq!(errors(&report), ["servo-absent"]);
    let absent = findings(&report, "servo-absent");
    assert_eq!(absent.len(), 1);
    assert_eq!(absent[0].1, "servo 3");
    assert!(absent[0].2.contains("SCA id 0x03"), "{absent:?}");
    // Asked on the MTi's bus too, in case it was plugged in there.
    assert!(absent[0].2.contains("nor on can1"), "{absent:?}");
    assert!(report["servos"][2]["bus"].is_null());
    assert_eq!(report["imu"]["present"], true);
}

#[test]
fn the_mti_on_the_servo_bus_is_found_there() {
    let (code, report) = probe_daemon(&["--sim", "--imu-on-servo-bus"], "can0,can1", &[]);
    assert_eq!(code, 1, "{report:#}");
    assert_eq!(present(&report), [true; 4]);
    assert_eq!(report["imu"]["present"], false);
    assert_eq!(report["imu"]["heard_on"], serde_json::json!(["can0"]));
    assert_eq!(errors(&report), ["imu-on-servo-bus"]);
    let wrong = findings(&report, "imu-on-servo-bus");
    assert_eq!(wrong[0].1, "MTi");
    assert!(wrong[0].2.contains("not on can1"), "{wrong:?}");
    // And why it matters there: its Error message shares servo 1's id.
    assert!(
        wrong[0].2.contains("0x001 is also servo 1's SCA id"),
        "{wrong:?}"
    );
}

#[test]
fn the_mti_error_id_colliding_with_servo_1_on_a_shared_bus_is_an_error() {
    // One bus for all, as docs/rig.md describes, but the MTi's ids left at their defaults.
    let (code, report) = probe_daemon(&["--sim", "--imu-on-servo-bus"], "can0,can0", &[]);
    assert_eq!(code, 1, "{report:#}");
    assert_eq!(report["complete"], true, "everything is there: {report:#}");
    assert_eq!(report["ok"], false);
    assert_eq!(present(&report), [true; 4]);
    assert_eq!(report["imu"]["present"], true);
    assert_imu_rate(&report);
    assert_eq!(report["buses"].as_array().unwrap().len(), 1);
    assert_eq!(report["buses"][0]["role"], "servos+imu");
    assert_eq!(errors(&report), ["id-collision"]);
    let collision = findings(&report, "id-collision");
    assert_eq!(collision.len(), 1, "{collision:?}");
    assert_eq!(collision[0].1, "can0");
    assert!(
        collision[0]
            .2
            .contains("MTi Error id 0x001 is also servo 1's SCA id"),
        "{collision:?}"
    );
}

#[test]
fn a_cia402_drive_at_another_node_id_is_found_by_the_scan() {
    let config = std::env::temp_dir().join(format!("cdcr-probe-scan-{}.json", std::process::id()));
    std::fs::write(&config, r#"{"servo": "cia402"}"#).unwrap();
    let (code, report) = probe_daemon(
        &["--sim", "--servo", "cia402", "--servo-ids", "1,2,3,9"],
        "can0,can1",
        &["--rig-config", config.to_str().unwrap(), "--scan"],
    );
    let _ = std::fs::remove_file(&config);
    assert_eq!(code, 1, "{report:#}");
    assert_eq!(report["scanned"], true);
    assert_eq!(present(&report), [true, true, true, false]);
    assert_eq!(errors(&report), ["servo-absent"]);
    let unconfigured = report["unconfigured"].as_array().unwrap();
    assert_eq!(unconfigured.len(), 1, "{unconfigured:#?}");
    assert_eq!(unconfigured[0]["id"], 9);
    assert_eq!(unconfigured[0]["device_type"], 0x0002_0192);
    let absent = findings(&report, "servo-absent");
    assert!(
        absent[0].2.contains("unconfigured ids on the bus: 9"),
        "{absent:?}"
    );
}

#[test]
fn no_bus_or_no_rig_is_exit_2() {
    // Nobody listens on port 1: both buses fail to open, and the report says so.
    let (code, report, _) = probe(&["--rig", "socketcand:127.0.0.1:1:can0,can1"]);
    assert_eq!(code, 2, "{report:#}");
    assert!(
        report["buses"]
            .as_array()
            .unwrap()
            .iter()
            .all(|b| !b["error"].is_null())
    );
    assert!(!findings(&report, "bus-error").is_empty());
    for args in [
        &["--rig", "plant"][..],
        &["--rig", "bogus"],
        &["--listen-ms", "5"],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_cdcr-rig"))
            .arg("probe")
            .args(args)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(!out.stderr.is_empty(), "{args:?}");
    }
}
