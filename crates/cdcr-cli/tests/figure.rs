//! `cdcr figure`, end to end: the SVG of a run has one curve per controller in each view, whose
//! points are the run's own tip positions, and the PNG is a real image of the same figure.

use std::path::PathBuf;
use std::process::{Command, Output};

fn cdcr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cdcr"))
        .args(args)
        .output()
        .expect("cdcr runs")
}

fn stderr(output: &Output) -> String {
    String::from_utf8_lossy(&output.stderr).into_owned()
}

fn out_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cdcr-figure-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// The `(data-series, id)` of every curve of an SVG, in document order.
fn curves(svg: &str) -> Vec<(String, String, usize)> {
    let doc = roxmltree::Document::parse(svg).expect("the SVG is well-formed XML");
    doc.descendants()
        .filter(|n| n.attribute("class") == Some("curve"))
        .map(|n| {
            assert_eq!(n.tag_name().name(), "polyline", "a curve is a polyline");
            let points = n.attribute("points").unwrap_or_default();
            (
                n.attribute("data-series").unwrap_or_default().to_owned(),
                n.attribute("id").unwrap_or_default().to_owned(),
                points.split_whitespace().count(),
            )
        })
        .collect()
}

#[test]
fn the_svg_of_a_run_has_a_path_per_controller_in_every_view() {
    let dir = out_dir("paths");
    let out = dir.to_str().expect("path");
    let run = cdcr(&[
        "figure",
        "--task",
        "cardioid",
        "--plant",
        "lab",
        "--controllers",
        "qpso-mpc,pso-mpc,mpc,qpso-nmpc",
        "--duration",
        "1",
        "--out",
        out,
    ]);
    assert!(run.status.success(), "{}", stderr(&run));
    let printed = String::from_utf8_lossy(&run.stdout);
    let written: Vec<&str> = printed.lines().collect();
    assert_eq!(written.len(), 4, "two figures, SVG and PNG: {printed}");

    let paths = std::fs::read_to_string(dir.join("cardioid-lab-paths.svg")).expect("paths SVG");
    let error = std::fs::read_to_string(dir.join("cardioid-lab-error.svg")).expect("error SVG");
    let controllers = ["qpso-mpc", "pso-mpc", "mpc", "qpso-nmpc"];
    let paths = curves(&paths);
    for view in ["oblique", "top"] {
        for series in controllers.iter().chain(&["reference"]) {
            let found: Vec<_> = paths
                .iter()
                .filter(|(s, id, _)| s == series && *id == format!("{view}-{series}"))
                .collect();
            assert_eq!(
                found.len(),
                1,
                "one {series} curve in the {view} view: {paths:?}"
            );
            // 1 s at the cardioid's 0.05 s period: a point per step (the reference may be
            // drawn finer, never coarser).
            assert!(
                found[0].2 >= 20,
                "{series} in {view}: {} points",
                found[0].2
            );
        }
    }
    assert_eq!(paths.len(), 2 * (controllers.len() + 1), "{paths:?}");
    let error = curves(&error);
    assert_eq!(error.len(), controllers.len(), "{error:?}");
    for (series, (s, id, points)) in controllers.iter().zip(&error) {
        assert_eq!(s, series);
        assert_eq!(id, &format!("error-{series}"));
        assert!(*points >= 20, "{series}: {points} points");
    }

    let png = std::fs::read(dir.join("cardioid-lab-paths.png")).expect("PNG");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "a PNG signature");
    // The IHDR chunk: width and height, big-endian, twice the SVG's 1200 × 640.
    let width = u32::from_be_bytes([png[16], png[17], png[18], png[19]]);
    let height = u32::from_be_bytes([png[20], png[21], png[22], png[23]]);
    assert_eq!((width, height), (2400, 1280));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_figure_requests_exit_2() {
    let dir = out_dir("bad");
    let out = dir.to_str().expect("path");
    for args in [
        &["figure", "--task", "square", "--out", out][..],
        &["figure", "--controllers", "mpc,mpc", "--out", out][..],
        &["figure", "--format", "gif", "--out", out][..],
    ] {
        let run = cdcr(args);
        assert_eq!(run.status.code(), Some(2), "{args:?}: {}", stderr(&run));
    }
    assert!(!dir.join("circle-ideal-paths.svg").exists());
}
