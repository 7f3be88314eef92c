//! A [`RunRecord`] as MCAP.

use std::collections::BTreeMap;
use std::io::{Cursor, Seek, Write};

use cdcr_core::experiment::tracking_error;
use cdcr_core::kinematics::{JointState, RobotGeometry, tip_position};
use mcap::records::{MessageHeader, Metadata};
use mcap::{WriteOptions, Writer};
use serde::Serialize;

use crate::messages::{
    self, Cables4, CablesMessage, Color, ControlMessage, Duration, LinePrimitive, Log, Pose,
    PoseInFrame, Quaternion, SceneEntity, SceneUpdate, SolverMessage, StateCm, StateMessage, Time,
    Vector3,
};
use crate::record::{RunRecord, State};
use crate::{ExportError, FRAME, topic};

/// What [`write()`] wrote.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Written {
    /// Messages per topic (topics without messages are not listed).
    pub messages: BTreeMap<String, u64>,
    /// Metadata records by name.
    pub metadata: Vec<String>,
}

/// Points along a drawn backbone.
const BACKBONE_POINTS: usize = 17;
/// cm → m.
const M_PER_CM: f64 = 0.01;

const BLUE: Color = Color {
    r: 0.16,
    g: 0.45,
    b: 0.85,
    a: 1.0,
};
const GREEN: Color = Color {
    r: 0.2,
    g: 0.65,
    b: 0.3,
    a: 1.0,
};
const ORANGE: Color = Color {
    r: 0.95,
    g: 0.55,
    b: 0.1,
    a: 0.9,
};
const GREY: Color = Color {
    r: 0.6,
    g: 0.6,
    b: 0.6,
    a: 0.8,
};

/// The writer's channels, by topic.
struct Channels<W: Write + Seek> {
    writer: Writer<W>,
    ids: BTreeMap<&'static str, u16>,
    sequence: BTreeMap<u16, u32>,
    written: Written,
}

impl<W: Write + Seek> Channels<W> {
    fn add(
        &mut self,
        topic: &'static str,
        schema: &str,
        definition: &serde_json::Value,
    ) -> Result<(), ExportError> {
        let schema_id =
            self.writer
                .add_schema(schema, "jsonschema", &serde_json::to_vec(definition)?)?;
        let id = self
            .writer
            .add_channel(schema_id, topic, "json", &BTreeMap::new())?;
        self.ids.insert(topic, id);
        Ok(())
    }

    fn send(&mut self, topic: &str, ns: u64, message: &impl Serialize) -> Result<(), ExportError> {
        let Some(&channel_id) = self.ids.get(topic) else {
            return Ok(());
        };
        let data = serde_json::to_vec(message)?;
        let sequence = self.sequence.entry(channel_id).or_insert(0);
        self.writer.write_to_known_channel(
            &MessageHeader {
                channel_id,
                sequence: *sequence,
                log_time: ns,
                publish_time: ns,
            },
            &data,
        )?;
        *sequence += 1;
        *self.written.messages.entry(topic.to_owned()).or_insert(0) += 1;
        Ok(())
    }
}

/// The end disk's orientation (eq 5, `Rz(α)·Ry(θ)·Rz(−α)`) as a unit quaternion: a turn by
/// `θ` about the axis `(−sin α, cos α, 0)`.
fn orientation(theta: f64, alpha: f64) -> Quaternion {
    let (s, c) = (theta / 2.0).sin_cos();
    Quaternion {
        x: -alpha.sin() * s,
        y: alpha.cos() * s,
        z: 0.0,
        w: c,
    }
}

fn point_m(x_cm: f64, y_cm: f64, z_cm: f64) -> Vector3 {
    Vector3 {
        x: x_cm * M_PER_CM,
        y: y_cm * M_PER_CM,
        z: z_cm * M_PER_CM,
    }
}

/// A drawn point, m, to the µm: the 3D scene needs no more, and the file is a third smaller
/// for it (17 digits of a full `f64` do not compress).
fn drawn_point_m(x_cm: f64, y_cm: f64, z_cm: f64) -> Vector3 {
    // Dividing the whole µm gives the double nearest the decimal, which prints short.
    let micrometres = |cm: f64| (cm * 1e4).round() / 1e6;
    Vector3 {
        x: micrometres(x_cm),
        y: micrometres(y_cm),
        z: micrometres(z_cm),
    }
}

fn tip_pose(state: &State) -> Pose {
    Pose {
        position: point_m(state[0], state[1], state[2]),
        orientation: orientation(state[3], state[4]),
    }
}

/// The backbone of `state` under PCC in metres: the arc of its `θ` and `α` from the base, the
/// sub-arc of length `u·l` bent by `u·θ`, of the length `l` that puts its end at the state's tip
/// (the tip is linear in `l`): the true length for a simulated plant's truth, whatever the
/// nominal geometry says. A length off by more than half (an estimate gone astray) is drawn at
/// the nominal length.
fn backbone(geometry: &RobotGeometry, state: &State) -> Vec<Vector3> {
    let joint = JointState::new(state[3], state[4]);
    let end = tip_position(geometry, joint);
    let tip = (state[0] * state[0] + state[1] * state[1] + state[2] * state[2]).sqrt();
    let scale = tip / end.norm();
    let length = if (0.5..=1.5).contains(&scale) {
        geometry.length * scale
    } else {
        geometry.length
    };
    (0..BACKBONE_POINTS)
        .map(|i| {
            let u = i as f64 / (BACKBONE_POINTS - 1) as f64;
            let part = RobotGeometry {
                length: length * u,
                ..*geometry
            };
            let p = tip_position(&part, JointState::new(state[3] * u, state[4]));
            drawn_point_m(p.x, p.y, p.z)
        })
        .collect()
}

fn line(points: Vec<Vector3>, color: Color, thickness: f64) -> LinePrimitive {
    LinePrimitive {
        kind: 0,
        pose: Pose::IDENTITY,
        thickness,
        scale_invariant: true,
        points,
        color,
        colors: [],
        indices: [],
    }
}

fn entity<'a>(timestamp: Time, id: &'a str, lines: Vec<LinePrimitive>) -> SceneEntity<'a> {
    SceneEntity {
        timestamp,
        frame_id: FRAME,
        id,
        lifetime: Duration { sec: 0, nsec: 0 },
        frame_locked: false,
        metadata: [],
        arrows: [],
        cubes: [],
        spheres: [],
        cylinders: [],
        lines,
        triangles: [],
        texts: [],
        models: [],
    }
}

/// Run time `t` (s) as a log time, ns: the run's start (Unix s) plus `t` (negative: 0).
fn log_time(started_at: f64, t: f64) -> u64 {
    // f64 → u64 casts saturate, and NaN gives 0.
    let ns = |s: f64| (s * 1e9).round().max(0.0) as u64;
    ns(started_at).saturating_add(ns(t))
}

fn metadata(record: &RunRecord) -> Vec<Metadata> {
    let info = &record.info;
    let mut run = BTreeMap::new();
    let mut put = |key: &str, value: Option<String>| {
        if let Some(value) = value {
            run.insert(key.to_owned(), value);
        }
    };
    put("source", Some(info.source.clone()));
    put("id", info.id.map(|id| id.to_string()));
    put("task", info.task.clone());
    put("controller", info.controller.clone());
    put("rig", info.rig.clone());
    put("status", info.status.clone());
    put("period_s", Some(info.period.to_string()));
    put("steps", info.steps.map(|s| s.to_string()));
    put("samples", Some(record.samples.len().to_string()));
    put("started_at_unix_s", Some(info.started_at.to_string()));
    put("ended_at_unix_s", info.ended_at.map(|t| t.to_string()));
    put("mean_error_cm", info.mean_error_cm.map(|m| m.to_string()));
    put(
        "predicted",
        Some(
            if record.samples.iter().any(|s| s.predicted.is_some()) {
                "the core's simulation of the same configuration, from the straight robot"
            } else {
                "none"
            }
            .to_owned(),
        ),
    );
    put("cdcr_version", Some(env!("CARGO_PKG_VERSION").to_owned()));
    let mut out = vec![Metadata {
        name: "cdcr.run".into(),
        metadata: run,
    }];
    if let Some(config) = &record.config {
        out.push(Metadata {
            name: "cdcr.config".into(),
            metadata: BTreeMap::from([
                ("json".to_owned(), config.to_json()),
                ("version".to_owned(), config.version.to_string()),
            ]),
        });
    }
    out
}

/// Writes `record` as MCAP to `out` (zstd chunks, with the summary, indexes and statistics),
/// the channels of the crate documentation; a channel is declared only if the record has its
/// data (`/tip/truth` with a true state, `/tip/predicted` with a prediction, `/events` with an
/// event).
///
/// # Errors
/// [`ExportError::Mcap`] (the writer, or `out`), [`ExportError::Json`].
pub fn write<W: Write + Seek>(record: &RunRecord, out: W) -> Result<Written, ExportError> {
    let options = WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        // The caller owns the threads: compress on this one.
        .compression_threads(0)
        .profile("");
    let mut c = Channels {
        writer: options.create(out)?,
        ids: BTreeMap::new(),
        sequence: BTreeMap::new(),
        written: Written::default(),
    };
    let has_truth = record.samples.iter().any(|s| s.truth.is_some());
    let has_prediction = record.samples.iter().any(|s| s.predicted.is_some());
    let pose = messages::pose_in_frame();
    let scene = messages::scene_update();
    c.add(topic::REFERENCE, "foxglove.PoseInFrame", &pose)?;
    c.add(topic::MEASURED, "foxglove.PoseInFrame", &pose)?;
    if has_truth {
        c.add(topic::TRUTH, "foxglove.PoseInFrame", &pose)?;
    }
    if has_prediction {
        c.add(topic::PREDICTED, "foxglove.PoseInFrame", &pose)?;
    }
    c.add(topic::ROBOT, "foxglove.SceneUpdate", &scene)?;
    c.add(topic::REFERENCE_PATH, "foxglove.SceneUpdate", &scene)?;
    c.add(topic::STATE, "cdcr.State", &messages::state())?;
    c.add(topic::CONTROL, "cdcr.Control", &messages::control())?;
    c.add(topic::CABLES, "cdcr.Cables", &messages::cables())?;
    c.add(topic::SOLVER, "cdcr.Solver", &messages::solver())?;
    if !record.events.is_empty() {
        c.add(topic::EVENTS, "foxglove.Log", &messages::log())?;
    }

    let geometry = record
        .config
        .as_ref()
        .map(|config| config.geometry)
        .unwrap_or_default();
    let start = record.info.started_at;
    let name = if record.info.source.starts_with("bridge") {
        "cdcr-bridge"
    } else {
        "cdcr"
    };
    let mut events = record.events.iter().peekable();
    let mut send_events_until = |c: &mut Channels<W>, t: f64| -> Result<(), ExportError> {
        while let Some(event) = events.next_if(|e| e.t <= t) {
            let ns = log_time(start, event.t);
            c.send(
                topic::EVENTS,
                ns,
                &Log {
                    timestamp: Time::from_ns(ns),
                    level: event.level(),
                    message: if event.detail.is_empty() {
                        event.kind.clone()
                    } else {
                        format!("{}: {}", event.kind, event.detail)
                    },
                    name,
                    file: "",
                    line: 0,
                },
            )?;
        }
        Ok(())
    };

    if let Some(first) = record.samples.first() {
        let ns = log_time(start, first.t);
        // The whole planned path where the configuration is known (a stopped run's too), else
        // the references of the steps recorded.
        let planned: Option<Vec<State>> = record
            .config
            .as_ref()
            .and_then(|config| config.reference().ok())
            .map(|r| {
                let steps = r.steps();
                r.samples.iter().take(steps).map(|s| s.state).collect()
            });
        let path = planned
            .unwrap_or_else(|| record.samples.iter().map(|s| s.reference).collect())
            .iter()
            .map(|r| drawn_point_m(r[0], r[1], r[2]))
            .collect();
        c.send(
            topic::REFERENCE_PATH,
            ns,
            &SceneUpdate {
                deletions: [],
                entities: vec![entity(
                    Time::from_ns(ns),
                    "reference_path",
                    vec![line(path, GREY, 1.5)],
                )],
            },
        )?;
    }
    for s in &record.samples {
        send_events_until(&mut c, s.t)?;
        let ns = log_time(start, s.t);
        let timestamp = Time::from_ns(ns);
        let pose = |state: &State| PoseInFrame {
            timestamp,
            frame_id: FRAME,
            pose: tip_pose(state),
        };
        c.send(topic::REFERENCE, ns, &pose(&s.reference))?;
        c.send(topic::MEASURED, ns, &pose(&s.measured))?;
        if let Some(truth) = &s.truth {
            c.send(topic::TRUTH, ns, &pose(truth))?;
        }
        if let Some(predicted) = &s.predicted {
            c.send(topic::PREDICTED, ns, &pose(&predicted.state))?;
        }
        let mut entities = vec![entity(
            timestamp,
            "measured",
            vec![line(backbone(&geometry, &s.measured), BLUE, 4.0)],
        )];
        if let Some(truth) = &s.truth {
            entities.push(entity(
                timestamp,
                "truth",
                vec![line(backbone(&geometry, truth), GREEN, 2.0)],
            ));
        }
        if let Some(predicted) = &s.predicted {
            entities.push(entity(
                timestamp,
                "predicted",
                vec![line(backbone(&geometry, &predicted.state), ORANGE, 2.0)],
            ));
        }
        c.send(
            topic::ROBOT,
            ns,
            &SceneUpdate {
                deletions: [],
                entities,
            },
        )?;
        c.send(
            topic::STATE,
            ns,
            &StateMessage {
                timestamp,
                k: s.k,
                t_s: s.t,
                reference: s.reference.into(),
                measured: s.measured.into(),
                truth: s.truth.map(StateCm::from),
                predicted: s.predicted.map(|p| p.state.into()),
                error_cm: s.error_cm,
                predicted_error_cm: s.predicted.map(|p| tracking_error(&p.state, &s.reference)),
            },
        )?;
        c.send(
            topic::CONTROL,
            ns,
            &ControlMessage {
                timestamp,
                theta_dot_rad_s: s.control[0],
                alpha_dot_rad_s: s.control[1],
                predicted: s.predicted.map(|p| p.control.into()),
            },
        )?;
        c.send(
            topic::CABLES,
            ns,
            &CablesMessage {
                timestamp,
                measured: s.cables.into(),
                target: s.cable_targets.map(Cables4::from),
                predicted: s.predicted.map(|p| p.cables.into()),
            },
        )?;
        c.send(
            topic::SOLVER,
            ns,
            &SolverMessage {
                timestamp,
                solver_us: s.solver.time_us,
                iterations: s.solver.iterations,
                cost: s.solver.cost,
                slack: s.solver.slack,
                fallback: s.solver.fallback,
                late_us: s.timing.map(|t| t.late_us),
                busy_us: s.timing.map(|t| t.busy_us),
                deadline_misses: s.timing.map(|t| t.deadline_misses),
            },
        )?;
    }
    send_events_until(&mut c, f64::INFINITY)?;
    for m in metadata(record) {
        c.writer.write_metadata(&m)?;
        c.written.metadata.push(m.name);
    }
    c.writer.finish()?;
    Ok(c.written)
}

/// [`write()`] into memory: the file's bytes.
///
/// # Errors
/// As [`write()`].
pub fn write_to_vec(record: &RunRecord) -> Result<(Vec<u8>, Written), ExportError> {
    let mut buffer = Cursor::new(Vec::new());
    let written = write(record, &mut buffer)?;
    Ok((buffer.into_inner(), written))
}

#[cfg(test)]
mod tests {
    use super::*;
    use cdcr_core::kinematics::orientation as rotation;

    #[test]
    fn the_quaternion_is_the_end_disks_orientation() {
        for (theta, alpha) in [(0.0, 0.0), (0.7, 1.1), (2.9, -2.5), (1.3, 3.1)] {
            let q = orientation(theta, alpha);
            let r = rotation(JointState::new(theta, alpha));
            // The rotation matrix of the unit quaternion (x, y, z, w).
            let (x, y, z, w) = (q.x, q.y, q.z, q.w);
            let m = [
                [
                    1.0 - 2.0 * (y * y + z * z),
                    2.0 * (x * y - z * w),
                    2.0 * (x * z + y * w),
                ],
                [
                    2.0 * (x * y + z * w),
                    1.0 - 2.0 * (x * x + z * z),
                    2.0 * (y * z - x * w),
                ],
                [
                    2.0 * (x * z - y * w),
                    2.0 * (y * z + x * w),
                    1.0 - 2.0 * (x * x + y * y),
                ],
            ];
            for i in 0..3 {
                for j in 0..3 {
                    assert!((m[i][j] - r[(i, j)]).abs() < 1e-12, "θ {theta} α {alpha}");
                }
            }
        }
    }

    #[test]
    fn the_backbone_ends_at_the_tip() {
        let geometry = RobotGeometry::default();
        // A plant whose true length is 2 % short of the nominal 30 cm.
        let short = RobotGeometry {
            length: 29.4,
            ..geometry
        };
        let tip = tip_position(&short, JointState::new(1.2, -0.4));
        let state = [tip.x, tip.y, tip.z, 1.2, -0.4];
        let points = backbone(&geometry, &state);
        let last = points.last().unwrap();
        assert!((last.y - tip.y * M_PER_CM).abs() <= 0.5e-6);
        assert!((last.x - tip.x * M_PER_CM).abs() <= 0.5e-6);
        assert!((last.z - tip.z * M_PER_CM).abs() <= 0.5e-6);
        let text = serde_json::to_string(last).unwrap();
        assert!(text.len() <= 45, "µm digits only: {text}");
        assert_eq!((points[0].x, points[0].y, points[0].z), (0.0, 0.0, 0.0));
    }

    #[test]
    fn log_times_are_the_start_plus_the_run_time() {
        assert_eq!(log_time(1_700_000_000.0, 0.05), 1_700_000_000_050_000_000);
        assert_eq!(log_time(0.0, 0.0), 0);
        assert_eq!(log_time(0.0, 6.25), 6_250_000_000);
        assert_eq!(
            log_time(f64::NAN, 1.0),
            1_000_000_000,
            "an unknown start is 0"
        );
        assert_eq!(
            log_time(5.0, -1.0),
            5_000_000_000,
            "nothing before the start"
        );
    }
}
