//! `cdcr-rig commission` as a process, on the simulated rig that comes up slack
//! (`sim:commissioning`, moving in real time): it commissions and stores the zeros (exit 0),
//! aborts with every drive stopped and the file untouched (exit 1), and refuses what it cannot
//! commission (exit 2).
#![allow(clippy::unwrap_used, clippy::print_stdout)]

use std::fs;
use std::process::Command;

use cdcr_rig::select::RigConfig;

fn commission(args: &[&str]) -> (i32, serde_json::Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cdcr-rig"))
        .arg("commission")
        .args(args)
        .output()
        .expect("cdcr-rig runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let json = serde_json::from_str(&stdout).unwrap_or(serde_json::Value::Null);
    (
        out.status.code().unwrap_or(-1),
        json,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_command_commissions_aborts_and_refuses() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.json");
    let file = path.to_str().unwrap();

    // A cable that never tightens within 0.5 cm: exit 1, the file as it was.
    let short = r#"{ "commission": { "max_take_up_cm": 0.5 } }"#;
    fs::write(&path, short).unwrap();
    let (code, json, stderr) =
        commission(&["--rig", "sim:commissioning", "--rig-config", file, "--json"]);
    assert_eq!(code, 1, "{json} {stderr}");
    assert_eq!(json["error"]["code"], "never_tightens", "{json}");
    assert_eq!(fs::read_to_string(&path).unwrap(), short);
    assert!(!dir.path().join("rig.json.bak").exists());

    // Commissioned: exit 0, the zeros in the file, the previous one kept.
    fs::write(&path, "{}").unwrap();
    let (code, json, stderr) =
        commission(&["--rig", "sim:commissioning", "--rig-config", file, "--json"]);
    assert_eq!(code, 0, "{json} {stderr}");
    let zeros: Vec<f64> = serde_json::from_value(json["result"]["zeros"].clone()).unwrap();
    let config: RigConfig = serde_json::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(config.spools.map(|s| s.zero).to_vec(), zeros);
    assert_eq!(
        fs::read_to_string(dir.path().join("rig.json.bak")).unwrap(),
        "{}"
    );
    assert_eq!(json["saved"]["path"], file);
    let tilt = json["result"]["tilt"]["tilt_deg"].as_f64().unwrap();
    assert!(tilt < 2.0, "{json}");

    // What cannot be commissioned: exit 2.
    for rig in ["plant", "robot"] {
        let (code, _, stderr) = commission(&["--rig", rig, "--dry-run"]);
        assert_eq!(code, 2, "{rig}: {stderr}");
        assert!(stderr.starts_with("cdcr-rig commission: "), "{stderr}");
    }
}

/// Ctrl-C (SIGINT) in the middle cancels: the command stops every drive, says so and exits 1,
/// the file as it was.
#[cfg(unix)]
#[test]
fn ctrl_c_cancels_with_every_drive_stopped() {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    use std::time::{Duration, Instant};

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rig.json");
    fs::write(&path, "{}").unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_cdcr-rig"))
        .args(["commission", "--rig", "sim:commissioning", "--rig-config"])
        .arg(&path)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cdcr-rig runs");
    // Once it takes up the slack (its progress lines say so), interrupt it.
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let mut seen = String::new();
    let until = Instant::now() + Duration::from_secs(30);
    while Instant::now() < until {
        let mut line = String::new();
        if out.read_line(&mut line).unwrap() == 0 {
            break;
        }
        seen.push_str(&line);
        if line.contains("take_up") {
            break;
        }
    }
    assert!(seen.contains("take_up"), "{seen}");
    let sent = Instant::now();
    let kill = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut out, &mut rest).unwrap();
    let status = child.wait().unwrap();
    println!(
        "exited {:?} after {:?}: {rest}",
        status.code(),
        sent.elapsed()
    );
    assert_eq!(status.code(), Some(1), "{seen}{rest}");
    assert!(
        rest.contains("ABORTED") && rest.contains("cancel"),
        "{rest}"
    );
    assert_eq!(fs::read_to_string(&path).unwrap(), "{}");
}
