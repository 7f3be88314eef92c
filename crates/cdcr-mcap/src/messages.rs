//! The messages and their JSON Schemas. The `foxglove.*` ones follow the Foxglove schemas of the
//! same names (the fields this crate writes; Foxglove and Lichtblick recognise a schema by its
//! name); the `cdcr.*` ones are plain objects of numbers for plots.

use serde::Serialize;
use serde_json::{Value, json};

/// A time as Foxglove's `time`: s and ns since the Unix epoch.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Time {
    pub sec: u32,
    pub nsec: u32,
}

impl Time {
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX),
            nsec: u32::try_from(ns % 1_000_000_000).unwrap_or(0),
        }
    }
}

#[derive(Clone, Copy, Debug, Serialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Clone, Copy, Debug, Serialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

#[derive(Clone, Copy, Debug, Serialize)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

impl Pose {
    pub const IDENTITY: Self = Self {
        position: Vector3 {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        },
        orientation: Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        },
    };
}

/// `foxglove.PoseInFrame`.
#[derive(Debug, Serialize)]
pub struct PoseInFrame<'a> {
    pub timestamp: Time,
    pub frame_id: &'a str,
    pub pose: Pose,
}

#[derive(Clone, Copy, Debug, Serialize)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

/// `foxglove.LinePrimitive`.
#[derive(Debug, Serialize)]
pub struct LinePrimitive {
    /// 0: line strip.
    #[serde(rename = "type")]
    pub kind: u8,
    pub pose: Pose,
    pub thickness: f64,
    pub scale_invariant: bool,
    pub points: Vec<Vector3>,
    pub color: Color,
    pub colors: [Color; 0],
    pub indices: [u32; 0],
}

#[derive(Debug, Serialize)]
pub struct Duration {
    pub sec: i32,
    pub nsec: u32,
}

/// `foxglove.SceneEntity` with line primitives only (the other primitive lists empty).
#[derive(Debug, Serialize)]
pub struct SceneEntity<'a> {
    pub timestamp: Time,
    pub frame_id: &'a str,
    pub id: &'a str,
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub metadata: [(); 0],
    pub arrows: [(); 0],
    pub cubes: [(); 0],
    pub spheres: [(); 0],
    pub cylinders: [(); 0],
    pub lines: Vec<LinePrimitive>,
    pub triangles: [(); 0],
    pub texts: [(); 0],
    pub models: [(); 0],
}

/// `foxglove.SceneUpdate`.
#[derive(Debug, Serialize)]
pub struct SceneUpdate<'a> {
    pub deletions: [(); 0],
    pub entities: Vec<SceneEntity<'a>>,
}

/// `foxglove.Log`.
#[derive(Debug, Serialize)]
pub struct Log<'a> {
    pub timestamp: Time,
    pub level: u8,
    pub message: String,
    pub name: &'a str,
    pub file: &'a str,
    pub line: u32,
}

/// A state in the core's units, for plots.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct StateCm {
    pub x_cm: f64,
    pub y_cm: f64,
    pub z_cm: f64,
    pub theta_rad: f64,
    pub alpha_rad: f64,
}

impl From<[f64; 5]> for StateCm {
    fn from(s: [f64; 5]) -> Self {
        Self {
            x_cm: s[0],
            y_cm: s[1],
            z_cm: s[2],
            theta_rad: s[3],
            alpha_rad: s[4],
        }
    }
}

/// `cdcr.State`.
#[derive(Debug, Serialize)]
pub struct StateMessage {
    pub timestamp: Time,
    pub k: u64,
    pub t_s: f64,
    pub reference: StateCm,
    pub measured: StateCm,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth: Option<StateCm>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub predicted: Option<StateCm>,
    pub error_cm: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub predicted_error_cm: Option<f64>,
}

#[derive(Clone, Copy, Debug, Serialize)]
pub struct Rates {
    pub theta_dot_rad_s: f64,
    pub alpha_dot_rad_s: f64,
}

impl From<[f64; 2]> for Rates {
    fn from(h: [f64; 2]) -> Self {
        Self {
            theta_dot_rad_s: h[0],
            alpha_dot_rad_s: h[1],
        }
    }
}

/// `cdcr.Control`.
#[derive(Debug, Serialize)]
pub struct ControlMessage {
    pub timestamp: Time,
    pub theta_dot_rad_s: f64,
    pub alpha_dot_rad_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub predicted: Option<Rates>,
}

#[derive(Clone, Copy, Debug, Serialize)]
pub struct Cables4 {
    pub dl1_cm: f64,
    pub dl2_cm: f64,
    pub dl3_cm: f64,
    pub dl4_cm: f64,
}

impl From<[f64; 4]> for Cables4 {
    fn from(d: [f64; 4]) -> Self {
        Self {
            dl1_cm: d[0],
            dl2_cm: d[1],
            dl3_cm: d[2],
            dl4_cm: d[3],
        }
    }
}

/// `cdcr.Cables`.
#[derive(Debug, Serialize)]
pub struct CablesMessage {
    pub timestamp: Time,
    pub measured: Cables4,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target: Option<Cables4>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub predicted: Option<Cables4>,
}

/// `cdcr.Solver`.
#[derive(Debug, Serialize)]
pub struct SolverMessage {
    pub timestamp: Time,
    pub solver_us: f64,
    pub iterations: u32,
    pub cost: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub slack: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fallback: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub late_us: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub busy_us: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub deadline_misses: Option<u64>,
}

// The schemas.

fn number(description: &str) -> Value {
    json!({"type": "number", "description": description})
}

fn object(title: Option<&str>, description: &str, properties: &[(&str, Value)]) -> Value {
    let mut props = serde_json::Map::new();
    for (name, schema) in properties {
        props.insert((*name).to_owned(), schema.clone());
    }
    let required: Vec<&str> = properties.iter().map(|(n, _)| *n).collect();
    let mut schema = json!({
        "type": "object",
        "description": description,
        "properties": props,
        "required": required,
    });
    if let Some(title) = title {
        schema["title"] = json!(title);
    }
    schema
}

/// An object whose listed `optional` properties may be absent.
fn object_with_optional(
    title: Option<&str>,
    description: &str,
    properties: &[(&str, Value)],
    optional: &[&str],
) -> Value {
    let mut schema = object(title, description, properties);
    schema["required"] = json!(
        properties
            .iter()
            .map(|(n, _)| *n)
            .filter(|n| !optional.contains(n))
            .collect::<Vec<_>>()
    );
    schema
}

fn time(description: &str) -> Value {
    json!({
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
        "required": ["sec", "nsec"],
    })
}

fn vector3(description: &str) -> Value {
    object(
        Some("foxglove.Vector3"),
        description,
        &[
            ("x", number("x, m")),
            ("y", number("y, m")),
            ("z", number("z, m")),
        ],
    )
}

fn pose(description: &str) -> Value {
    object(
        Some("foxglove.Pose"),
        description,
        &[
            ("position", vector3("position, m")),
            (
                "orientation",
                object(
                    Some("foxglove.Quaternion"),
                    "orientation",
                    &[
                        ("x", number("x")),
                        ("y", number("y")),
                        ("z", number("z")),
                        ("w", number("w")),
                    ],
                ),
            ),
        ],
    )
}

fn color() -> Value {
    object(
        Some("foxglove.Color"),
        "RGBA, each 0 to 1",
        &[
            ("r", number("red")),
            ("g", number("green")),
            ("b", number("blue")),
            ("a", number("alpha")),
        ],
    )
}

fn empty_array(description: &str) -> Value {
    json!({"type": "array", "maxItems": 0, "description": description})
}

pub fn pose_in_frame() -> Value {
    object(
        Some("foxglove.PoseInFrame"),
        "A timestamped pose in a frame: the robot's tip",
        &[
            ("timestamp", time("time of the step")),
            (
                "frame_id",
                json!({"type": "string", "description": "frame of the pose"}),
            ),
            (
                "pose",
                pose("the tip's position (m) and the end disk's orientation"),
            ),
        ],
    )
}

pub fn scene_update() -> Value {
    let line = object(
        Some("foxglove.LinePrimitive"),
        "points joined by lines",
        &[
            (
                "type",
                json!({"title": "foxglove.LineType", "description": "0: line strip", "oneOf": [
                    {"title": "LINE_STRIP", "const": 0},
                    {"title": "LINE_LOOP", "const": 1},
                    {"title": "LINE_LIST", "const": 2},
                ]}),
            ),
            ("pose", pose("origin of the points")),
            ("thickness", number("line thickness, px (scale invariant)")),
            ("scale_invariant", json!({"type": "boolean"})),
            (
                "points",
                json!({"type": "array", "items": object(Some("foxglove.Point3"), "a point, m", &[
                    ("x", number("x, m")), ("y", number("y, m")), ("z", number("z, m")),
                ])}),
            ),
            ("color", color()),
            ("colors", json!({"type": "array", "items": color()})),
            (
                "indices",
                json!({"type": "array", "items": {"type": "integer", "minimum": 0}}),
            ),
        ],
    );
    let entity = object(
        Some("foxglove.SceneEntity"),
        "a visual element of the 3D scene",
        &[
            ("timestamp", time("time of the entity")),
            ("frame_id", json!({"type": "string"})),
            ("id", json!({"type": "string"})),
            (
                "lifetime",
                json!({"type": "object", "title": "duration", "properties": {
                    "sec": {"type": "integer"},
                    "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
                }, "required": ["sec", "nsec"]}),
            ),
            ("frame_locked", json!({"type": "boolean"})),
            ("metadata", empty_array("key-value pairs (none)")),
            ("arrows", empty_array("arrow primitives (none)")),
            ("cubes", empty_array("cube primitives (none)")),
            ("spheres", empty_array("sphere primitives (none)")),
            ("cylinders", empty_array("cylinder primitives (none)")),
            (
                "lines",
                json!({"type": "array", "items": line, "description": "the backbone or the path"}),
            ),
            ("triangles", empty_array("triangle primitives (none)")),
            ("texts", empty_array("text primitives (none)")),
            ("models", empty_array("model primitives (none)")),
        ],
    );
    object(
        Some("foxglove.SceneUpdate"),
        "An update to the entities of a 3D scene",
        &[
            ("deletions", empty_array("deletions (none)")),
            ("entities", json!({"type": "array", "items": entity})),
        ],
    )
}

pub fn log() -> Value {
    let levels: Vec<Value> = ["UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"]
        .iter()
        .enumerate()
        .map(|(i, name)| json!({"title": name, "const": i}))
        .collect();
    object(
        Some("foxglove.Log"),
        "An event of the run",
        &[
            ("timestamp", time("when it happened")),
            (
                "level",
                json!({
                    "title": "foxglove.LogLevel",
                    "description": "2 info, 3 warning, 4 error",
                    "oneOf": levels,
                }),
            ),
            (
                "message",
                json!({"type": "string", "description": "kind: detail"}),
            ),
            (
                "name",
                json!({"type": "string", "description": "who logged it"}),
            ),
            ("file", json!({"type": "string"})),
            ("line", json!({"type": "integer", "minimum": 0})),
        ],
    )
}

fn state_cm(description: &str) -> Value {
    object(
        None,
        description,
        &[
            ("x_cm", number("tip x, cm")),
            ("y_cm", number("tip y, cm")),
            ("z_cm", number("tip z, cm")),
            ("theta_rad", number("bending angle θ, rad")),
            ("alpha_rad", number("bending-plane angle α, rad")),
        ],
    )
}

pub fn state() -> Value {
    object_with_optional(
        Some("cdcr.State"),
        "The step's states in cm and rad",
        &[
            ("timestamp", time("time of the step")),
            (
                "k",
                json!({"type": "integer", "minimum": 0, "description": "step"}),
            ),
            ("t_s", number("run time k·T, s")),
            ("reference", state_cm("the reference s_d(k)")),
            (
                "measured",
                state_cm("the state the controller was given (the estimate)"),
            ),
            ("truth", state_cm("the simulated true state")),
            (
                "predicted",
                state_cm("the core's simulation of the same configuration"),
            ),
            (
                "error_cm",
                number("tracking error, cm (from the truth where there is one)"),
            ),
            (
                "predicted_error_cm",
                number("the prediction's tracking error, cm"),
            ),
        ],
        &["truth", "predicted", "predicted_error_cm"],
    )
}

fn rates(description: &str) -> Value {
    object(
        None,
        description,
        &[
            ("theta_dot_rad_s", number("θ̇, rad/s")),
            ("alpha_dot_rad_s", number("α̇, rad/s")),
        ],
    )
}

pub fn control() -> Value {
    object_with_optional(
        Some("cdcr.Control"),
        "The commanded joint rates over the step",
        &[
            ("timestamp", time("time of the step")),
            ("theta_dot_rad_s", number("commanded θ̇, rad/s")),
            ("alpha_dot_rad_s", number("commanded α̇, rad/s")),
            ("predicted", rates("the prediction's controller")),
        ],
        &["predicted"],
    )
}

fn cables4(description: &str) -> Value {
    object(
        None,
        description,
        &[
            ("dl1_cm", number("cable 1, cm")),
            ("dl2_cm", number("cable 2, cm")),
            ("dl3_cm", number("cable 3, cm")),
            ("dl4_cm", number("cable 4, cm")),
        ],
    )
}

pub fn cables() -> Value {
    object_with_optional(
        Some("cdcr.Cables"),
        "Cable length changes Δl_i",
        &[
            ("timestamp", time("time of the step")),
            (
                "measured",
                cables4("the encoders on a rig, the truth in simulation"),
            ),
            ("target", cables4("the targets sent to the drives")),
            ("predicted", cables4("the prediction's")),
        ],
        &["target", "predicted"],
    )
}

pub fn solver() -> Value {
    object_with_optional(
        Some("cdcr.Solver"),
        "The controller's step",
        &[
            ("timestamp", time("time of the step")),
            ("solver_us", number("wall time of the controller step, µs")),
            (
                "iterations",
                json!({"type": "integer", "minimum": 0, "description": "optimiser iterations"}),
            ),
            ("cost", number("optimiser cost at its solution")),
            ("slack", number("slack ε of the state bounds")),
            (
                "fallback",
                json!({
                    "type": "boolean",
                    "description": "the exact solver's fallback was applied",
                }),
            ),
            ("late_us", number("tick lateness, µs")),
            ("busy_us", number("tick work time, µs")),
            (
                "deadline_misses",
                json!({
                    "type": "integer",
                    "minimum": 0,
                    "description": "the loop's deadline misses so far",
                }),
            ),
        ],
        &["slack", "fallback", "late_us", "busy_us", "deadline_misses"],
    )
}
