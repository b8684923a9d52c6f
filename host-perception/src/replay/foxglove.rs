//! Foxglove message types in JSON encoding, with compact JSON Schemas named as
//! Foxglove's own (`foxglove.SceneUpdate`, …), so Foxglove shows them natively.
//!
//! Foxglove picks the panel by the schema name; the schemas here list the fields this
//! crate writes, with Foxglove's field names and types (times as `{sec, nsec}`).

use serde::Serialize;

/// A time as Foxglove's JSON messages write it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Time {
    /// Seconds.
    pub sec: u64,
    /// Nanoseconds.
    pub nsec: u32,
}

impl Time {
    /// From microseconds.
    pub fn from_micros(us: u64) -> Self {
        Self {
            sec: us / 1_000_000,
            nsec: ((us % 1_000_000) * 1_000) as u32,
        }
    }
}

/// `foxglove.Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

/// `foxglove.Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Quaternion {
    /// A rotation by `yaw` about z.
    pub fn yaw(yaw: f64) -> Self {
        let (s, c) = (yaw * 0.5).sin_cos();
        Self {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }
}

/// `foxglove.Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pose {
    /// Position.
    pub position: Vector3,
    /// Orientation.
    pub orientation: Quaternion,
}

impl Pose {
    /// A pose at `(x, y, z)` with heading `yaw`.
    pub fn new(x: f64, y: f64, z: f64, yaw: f64) -> Self {
        Self {
            position: Vector3 { x, y, z },
            orientation: Quaternion::yaw(yaw),
        }
    }
}

/// `foxglove.Color`, components in 0..1.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Color {
    /// Red.
    pub r: f64,
    /// Green.
    pub g: f64,
    /// Blue.
    pub b: f64,
    /// Alpha.
    pub a: f64,
}

/// `foxglove.CubePrimitive`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cube {
    /// Centre and orientation.
    pub pose: Pose,
    /// Size along each axis.
    pub size: Vector3,
    /// Colour.
    pub color: Color,
}

/// `foxglove.SpherePrimitive`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sphere {
    /// Centre.
    pub pose: Pose,
    /// Diameters.
    pub size: Vector3,
    /// Colour.
    pub color: Color,
}

/// `foxglove.ArrowPrimitive`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Arrow {
    /// Tail and direction (+x of the orientation).
    pub pose: Pose,
    /// Shaft length.
    pub shaft_length: f64,
    /// Shaft diameter.
    pub shaft_diameter: f64,
    /// Head length.
    pub head_length: f64,
    /// Head diameter.
    pub head_diameter: f64,
    /// Colour.
    pub color: Color,
}

/// `foxglove.TextPrimitive`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Text {
    /// Where the text is anchored.
    pub pose: Pose,
    /// Always face the camera.
    pub billboard: bool,
    /// Size.
    pub font_size: f64,
    /// Size in screen pixels rather than metres.
    pub scale_invariant: bool,
    /// Colour.
    pub color: Color,
    /// The text.
    pub text: String,
}

/// `foxglove.KeyValuePair`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct KeyValue {
    /// Key.
    pub key: String,
    /// Value.
    pub value: String,
}

/// `foxglove.SceneEntity` (the primitive lists this crate uses).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneEntity {
    /// Time of the entity.
    pub timestamp: Time,
    /// Frame of its primitives.
    pub frame_id: String,
    /// Identifier: a later entity with the same id replaces it.
    pub id: String,
    /// How long it stays (zero: until replaced).
    pub lifetime: Time,
    /// Whether it moves with `frame_id`.
    pub frame_locked: bool,
    /// Extra key–value data shown on selection.
    pub metadata: Vec<KeyValue>,
    /// Arrows.
    pub arrows: Vec<Arrow>,
    /// Cubes.
    pub cubes: Vec<Cube>,
    /// Spheres.
    pub spheres: Vec<Sphere>,
    /// Texts.
    pub texts: Vec<Text>,
}

impl SceneEntity {
    /// An empty entity.
    pub fn new(t: Time, frame_id: &str, id: &str, lifetime: Time) -> Self {
        Self {
            timestamp: t,
            frame_id: frame_id.to_owned(),
            id: id.to_owned(),
            lifetime,
            frame_locked: false,
            metadata: Vec::new(),
            arrows: Vec::new(),
            cubes: Vec::new(),
            spheres: Vec::new(),
            texts: Vec::new(),
        }
    }
}

/// `foxglove.SceneEntityDeletion`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneEntityDeletion {
    /// Time of the deletion.
    pub timestamp: Time,
    /// 0: the entity `id`; 1: all entities.
    #[serde(rename = "type")]
    pub kind: u8,
    /// The entity deleted (for kind 0).
    pub id: String,
}

/// `foxglove.SceneUpdate`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneUpdate {
    /// Entities removed first.
    pub deletions: Vec<SceneEntityDeletion>,
    /// Entities added or replaced.
    pub entities: Vec<SceneEntity>,
}

/// `foxglove.PoseInFrame`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseInFrame {
    /// Time.
    pub timestamp: Time,
    /// Frame.
    pub frame_id: String,
    /// The pose.
    pub pose: Pose,
}

/// `foxglove.PosesInFrame`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PosesInFrame {
    /// Time.
    pub timestamp: Time,
    /// Frame.
    pub frame_id: String,
    /// The poses.
    pub poses: Vec<Pose>,
}

/// `foxglove.FrameTransform`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameTransform {
    /// Time.
    pub timestamp: Time,
    /// Parent frame.
    pub parent_frame_id: String,
    /// Child frame.
    pub child_frame_id: String,
    /// Child origin in the parent frame.
    pub translation: Vector3,
    /// Child orientation in the parent frame.
    pub rotation: Quaternion,
}

/// `foxglove.Point2`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Point2 {
    /// Column, pixels.
    pub x: f64,
    /// Row, pixels.
    pub y: f64,
}

/// `foxglove.CircleAnnotation`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Circle {
    /// Time.
    pub timestamp: Time,
    /// Centre in pixels.
    pub position: Point2,
    /// Diameter in pixels.
    pub diameter: f64,
    /// Outline thickness in pixels.
    pub thickness: f64,
    /// Fill.
    pub fill_color: Color,
    /// Outline.
    pub outline_color: Color,
}

/// `foxglove.TextAnnotation`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TextAnnotation {
    /// Time.
    pub timestamp: Time,
    /// Bottom-left of the text, pixels.
    pub position: Point2,
    /// The text.
    pub text: String,
    /// Size in pixels.
    pub font_size: f64,
    /// Text colour.
    pub text_color: Color,
    /// Background colour.
    pub background_color: Color,
}

/// `foxglove.ImageAnnotations` (circles and texts).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImageAnnotations {
    /// Circles.
    pub circles: Vec<Circle>,
    /// Point sets (unused, present for the schema).
    pub points: Vec<()>,
    /// Texts.
    pub texts: Vec<TextAnnotation>,
}

/// `subtrack.Command`: the commanded velocities and what produced them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CommandMsg {
    /// Time.
    pub timestamp: Time,
    /// Linear speed, m/s.
    pub v: f64,
    /// Angular speed, rad/s.
    pub omega: f64,
    /// Reference case (`both`, `camera_only`, `lidar_only`, `hold`).
    pub case: &'static str,
    /// Whether the reference came from the track's prediction.
    pub predicted: bool,
    /// Controller status.
    pub status: &'static str,
    /// Event clusters in the window.
    pub event_clusters: u32,
    /// LiDAR clusters in the scan.
    pub lidar_clusters: u32,
    /// Accepted pairs.
    pub pairs: u32,
}

const TIME: &str = r#"{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}}"#;
const VEC3: &str = r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}}"#;
const QUAT: &str = r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}"#;
const COLOR: &str = r#"{"type":"object","properties":{"r":{"type":"number"},"g":{"type":"number"},"b":{"type":"number"},"a":{"type":"number"}}}"#;
const POINT2: &str =
    r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"}}}"#;

fn pose() -> String {
    format!(r#"{{"type":"object","properties":{{"position":{VEC3},"orientation":{QUAT}}}}}"#)
}

fn obj(title: &str, props: &[(&str, String)]) -> String {
    let p: Vec<String> = props.iter().map(|(k, v)| format!("\"{k}\":{v}")).collect();
    format!(
        r#"{{"title":"{title}","type":"object","properties":{{{}}}}}"#,
        p.join(",")
    )
}

fn array(items: &str) -> String {
    format!(r#"{{"type":"array","items":{items}}}"#)
}

const NUM: &str = r#"{"type":"number"}"#;
const STR: &str = r#"{"type":"string"}"#;
const BOOL: &str = r#"{"type":"boolean"}"#;
const INT: &str = r#"{"type":"integer"}"#;

/// The JSON Schema of a message type this module writes, by its schema name.
pub fn schema(name: &str) -> Option<String> {
    let s = |x: &str| x.to_owned();
    let prim = |title: &str, size: &str| {
        obj(
            title,
            &[("pose", pose()), ("size", s(size)), ("color", s(COLOR))],
        )
    };
    Some(match name {
        "foxglove.SceneUpdate" => {
            let entity = obj(
                "foxglove.SceneEntity",
                &[
                    ("timestamp", s(TIME)),
                    ("frame_id", s(STR)),
                    ("id", s(STR)),
                    ("lifetime", s(TIME)),
                    ("frame_locked", s(BOOL)),
                    (
                        "metadata",
                        array(&obj(
                            "foxglove.KeyValuePair",
                            &[("key", s(STR)), ("value", s(STR))],
                        )),
                    ),
                    (
                        "arrows",
                        array(&obj(
                            "foxglove.ArrowPrimitive",
                            &[
                                ("pose", pose()),
                                ("shaft_length", s(NUM)),
                                ("shaft_diameter", s(NUM)),
                                ("head_length", s(NUM)),
                                ("head_diameter", s(NUM)),
                                ("color", s(COLOR)),
                            ],
                        )),
                    ),
                    ("cubes", array(&prim("foxglove.CubePrimitive", VEC3))),
                    ("spheres", array(&prim("foxglove.SpherePrimitive", VEC3))),
                    (
                        "texts",
                        array(&obj(
                            "foxglove.TextPrimitive",
                            &[
                                ("pose", pose()),
                                ("billboard", s(BOOL)),
                                ("font_size", s(NUM)),
                                ("scale_invariant", s(BOOL)),
                                ("color", s(COLOR)),
                                ("text", s(STR)),
                            ],
                        )),
                    ),
                ],
            );
            let deletion = obj(
                "foxglove.SceneEntityDeletion",
                &[("timestamp", s(TIME)), ("type", s(INT)), ("id", s(STR))],
            );
            obj(
                name,
                &[
                    ("deletions", array(&deletion)),
                    ("entities", array(&entity)),
                ],
            )
        }
        "foxglove.PoseInFrame" => obj(
            name,
            &[
                ("timestamp", s(TIME)),
                ("frame_id", s(STR)),
                ("pose", pose()),
            ],
        ),
        "foxglove.PosesInFrame" => obj(
            name,
            &[
                ("timestamp", s(TIME)),
                ("frame_id", s(STR)),
                ("poses", array(&pose())),
            ],
        ),
        "foxglove.FrameTransform" => obj(
            name,
            &[
                ("timestamp", s(TIME)),
                ("parent_frame_id", s(STR)),
                ("child_frame_id", s(STR)),
                ("translation", s(VEC3)),
                ("rotation", s(QUAT)),
            ],
        ),
        "foxglove.ImageAnnotations" => {
            let circle = obj(
                "foxglove.CircleAnnotation",
                &[
                    ("timestamp", s(TIME)),
                    ("position", s(POINT2)),
                    ("diameter", s(NUM)),
                    ("thickness", s(NUM)),
                    ("fill_color", s(COLOR)),
                    ("outline_color", s(COLOR)),
                ],
            );
            let text = obj(
                "foxglove.TextAnnotation",
                &[
                    ("timestamp", s(TIME)),
                    ("position", s(POINT2)),
                    ("text", s(STR)),
                    ("font_size", s(NUM)),
                    ("text_color", s(COLOR)),
                    ("background_color", s(COLOR)),
                ],
            );
            obj(
                name,
                &[
                    ("circles", array(&circle)),
                    ("points", array(r#"{"type":"object"}"#)),
                    ("texts", array(&text)),
                ],
            )
        }
        "subtrack.Command" => obj(
            name,
            &[
                ("timestamp", s(TIME)),
                ("v", s(NUM)),
                ("omega", s(NUM)),
                ("case", s(STR)),
                ("predicted", s(BOOL)),
                ("status", s(STR)),
                ("event_clusters", s(INT)),
                ("lidar_clusters", s(INT)),
                ("pairs", s(INT)),
            ],
        ),
        _ => return None,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn schemas_are_json_and_named() {
        for n in [
            "foxglove.SceneUpdate",
            "foxglove.PoseInFrame",
            "foxglove.PosesInFrame",
            "foxglove.FrameTransform",
            "foxglove.ImageAnnotations",
            "subtrack.Command",
        ] {
            let v: serde_json::Value = serde_json::from_str(&schema(n).unwrap()).unwrap();
            assert_eq!(v["title"], n);
            assert_eq!(v["type"], "object");
        }
    }

    #[test]
    fn messages_match_their_schema_fields() {
        let e = SceneEntity::new(Time::from_micros(1_500_001), "odom", "t", Time::default());
        let v = serde_json::to_value(SceneUpdate {
            deletions: vec![],
            entities: vec![e],
        })
        .unwrap();
        assert_eq!(v["entities"][0]["timestamp"]["sec"], 1);
        assert_eq!(v["entities"][0]["timestamp"]["nsec"], 500_001_000u64);
        let sch: serde_json::Value =
            serde_json::from_str(&schema("foxglove.SceneUpdate").unwrap()).unwrap();
        let props = &sch["properties"]["entities"]["items"]["properties"];
        for k in v["entities"][0].as_object().unwrap().keys() {
            assert!(props.get(k).is_some(), "{k} missing from the schema");
        }
    }
}
