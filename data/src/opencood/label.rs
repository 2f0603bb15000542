//! The per-agent, per-frame yaml files: reading with messages that name the key, and
//! the writer's serde form. See the [module docs](super) for the keys.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Point3, UnitQuaternion, Vector3};
use serde::Serialize;
use serde_norway::Value;

use super::{rotation_of_angles, LabelProblem, OpencoodError};

/// One agent's yaml at one frame, as read.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameLabel {
    /// `lidar_pose`: `[x, y, z, roll, yaw, pitch]`, metres and degrees.
    pub lidar_pose: [f64; 6],
    /// `ego_speed`, km/h, when present.
    pub ego_speed_kmh: Option<f64>,
    /// `vehicles`, in the file's order.
    pub objects: Vec<LabelObject>,
}

/// One entry of `vehicles`.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelObject {
    /// Its key: the agent's own annotation id.
    pub id: String,
    /// `location`, map, metres.
    pub location: [f64; 3],
    /// `center`: offset of the box centre from `location`, map axes, metres (0 when
    /// absent).
    pub center: [f64; 3],
    /// `extent`: half length, half width, half height, metres.
    pub extent: [f64; 3],
    /// `angle`: `[roll, yaw, pitch]`, degrees.
    pub angle: [f64; 3],
    /// `obj_type`.
    pub obj_type: String,
}

impl LabelObject {
    /// Box centre in `map`: `location + center`, as OpenCOOD's `project_world_objects`.
    pub fn box_center_m(&self) -> Point3<f64> {
        Point3::new(
            self.location[0] + self.center[0],
            self.location[1] + self.center[1],
            self.location[2] + self.center[2],
        )
    }

    /// Full length, width, height, metres.
    pub fn size_m(&self) -> Vector3<f64> {
        Vector3::new(
            2.0 * self.extent[0],
            2.0 * self.extent[1],
            2.0 * self.extent[2],
        )
    }

    /// Orientation in `map`.
    pub fn rotation(&self) -> UnitQuaternion<f64> {
        rotation_of_angles(self.angle[0], self.angle[1], self.angle[2])
    }
}

fn show(v: &Value) -> String {
    let text = serde_norway::to_string(v).unwrap_or_else(|_| format!("{v:?}"));
    let text = text.trim();
    if text.chars().count() > 40 {
        format!("{}...", text.chars().take(40).collect::<String>())
    } else {
        text.to_string()
    }
}

fn number(v: &Value, key: &str) -> Result<f64, LabelProblem> {
    match v.as_f64() {
        Some(x) if x.is_finite() => Ok(x),
        Some(x) => Err(LabelProblem::NotFinite {
            key: key.to_string(),
            value: x,
        }),
        None => Err(LabelProblem::NotANumber {
            key: key.to_string(),
            found: show(v),
        }),
    }
}

fn numbers<const N: usize>(v: &Value, key: &str) -> Result<[f64; N], LabelProblem> {
    let seq = v.as_sequence().ok_or_else(|| LabelProblem::WrongKind {
        key: key.to_string(),
        expected: "a list of numbers",
        found: show(v),
    })?;
    if seq.len() != N {
        return Err(LabelProblem::WrongLength {
            key: key.to_string(),
            expected: N,
            found: seq.len(),
        });
    }
    let mut out = [0.0; N];
    for (i, item) in seq.iter().enumerate() {
        out[i] = number(item, &format!("{key}[{i}]"))?;
    }
    Ok(out)
}

fn required<'a>(map: &'a Value, key: &str, path: &str) -> Result<&'a Value, LabelProblem> {
    match map.get(key) {
        Some(v) if !v.is_null() => Ok(v),
        _ => Err(LabelProblem::MissingKey {
            key: format!("{path}{key}"),
        }),
    }
}

/// Why [`parse_label`] failed.
#[derive(Debug, Clone, PartialEq)]
pub enum ParseError {
    /// The text is not YAML; the parser's message.
    NotYaml(String),
    /// A key is missing or malformed.
    Problem(LabelProblem),
}

impl From<LabelProblem> for ParseError {
    fn from(p: LabelProblem) -> Self {
        ParseError::Problem(p)
    }
}

/// Parses the text of a yaml label file.
pub fn parse_label(text: &str) -> Result<FrameLabel, ParseError> {
    let root: Value =
        serde_norway::from_str(text).map_err(|e| ParseError::NotYaml(e.to_string()))?;
    if root.as_mapping().is_none() {
        return Err(LabelProblem::WrongKind {
            key: "(file)".into(),
            expected: "a mapping of keys",
            found: show(&root),
        }
        .into());
    }
    let lidar_pose = numbers::<6>(required(&root, "lidar_pose", "")?, "lidar_pose")?;
    let ego_speed_kmh = match root.get("ego_speed") {
        None | Some(Value::Null) => None,
        Some(v) => Some(number(v, "ego_speed")?),
    };
    let mut objects = Vec::new();
    match root.get("vehicles") {
        None | Some(Value::Null) => {}
        Some(Value::Mapping(map)) => {
            for (k, v) in map {
                let id = match k {
                    Value::Number(n) => n.to_string(),
                    Value::String(s) => s.clone(),
                    other => {
                        return Err(LabelProblem::WrongKind {
                            key: "vehicles".into(),
                            expected: "a mapping keyed by object ids",
                            found: format!("key {}", show(other)),
                        }
                        .into())
                    }
                };
                objects.push(parse_object(id, v)?);
            }
        }
        Some(other) => {
            return Err(LabelProblem::WrongKind {
                key: "vehicles".into(),
                expected: "a mapping of object id to object",
                found: show(other),
            }
            .into())
        }
    }
    Ok(FrameLabel {
        lidar_pose,
        ego_speed_kmh,
        objects,
    })
}

fn parse_object(id: String, v: &Value) -> Result<LabelObject, LabelProblem> {
    let path = format!("vehicles.{id}.");
    if v.as_mapping().is_none() {
        return Err(LabelProblem::WrongKind {
            key: format!("vehicles.{id}"),
            expected: "a mapping",
            found: show(v),
        });
    }
    let vec3 = |key: &str| -> Result<[f64; 3], LabelProblem> {
        numbers::<3>(required(v, key, &path)?, &format!("{path}{key}"))
    };
    let center = match v.get("center") {
        None | Some(Value::Null) => [0.0; 3],
        Some(c) => numbers::<3>(c, &format!("{path}center"))?,
    };
    let obj_type = match required(v, "obj_type", &path)? {
        Value::String(s) => s.clone(),
        other => {
            return Err(LabelProblem::WrongKind {
                key: format!("{path}obj_type"),
                expected: "a class name",
                found: show(other),
            })
        }
    };
    Ok(LabelObject {
        location: vec3("location")?,
        center,
        extent: vec3("extent")?,
        angle: vec3("angle")?,
        obj_type,
        id,
    })
}

/// Reads and parses a yaml label file.
pub fn read_label(path: &Path) -> Result<FrameLabel, OpencoodError> {
    let text = std::fs::read_to_string(path).map_err(|source| OpencoodError::Io {
        path: path.to_path_buf(),
        action: "read",
        source,
    })?;
    parse_label(&text).map_err(|e| match e {
        ParseError::NotYaml(message) => OpencoodError::Yaml {
            path: path.to_path_buf(),
            message,
        },
        ParseError::Problem(problem) => OpencoodError::Label {
            path: path.to_path_buf(),
            problem,
        },
    })
}

/// A yaml label file as the writer writes it (key order as in the dataset).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrameLabelOut {
    /// `[x, y, z, roll, yaw, pitch]` of the estimated `map_from_lidar`, m and degrees.
    pub lidar_pose: [f64; 6],
    /// km/h.
    pub ego_speed: f64,
    /// `[x, y, z, roll, yaw, pitch]` of the true `map_from_base_link`.
    pub true_ego_pos: [f64; 6],
    /// The objects this agent sees, by annotation id.
    pub vehicles: BTreeMap<u32, VehicleOut>,
}

/// One entry of `vehicles` as written.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VehicleOut {
    /// Box centre in `map`, metres.
    pub location: [f64; 3],
    /// Always 0: `location` is the centre.
    pub center: [f64; 3],
    /// Half length, width, height, metres.
    pub extent: [f64; 3],
    /// `[roll, yaw, pitch]`, degrees.
    pub angle: [f64; 3],
    /// Class name.
    pub obj_type: &'static str,
    /// km/h.
    pub speed: f64,
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use super::*;

    const GOOD: &str = "\
lidar_pose: [1.5, -2, 3.25, 0.5, 90, -1]
ego_speed: 36
camera0: {cords: [1, 2, 3]}
vehicles:
  17:
    location: [10, 20, 1]
    center: [0, 0, 0.5]
    extent: [2.3, 0.9, 0.75]
    angle: [0, 45.5, 0]
    obj_type: Car
    speed: 12
  pedestrian_3:
    location: [1, 2, 3]
    extent: [0.3, 0.3, 0.85]
    angle: [0, 0, 0]
    obj_type: Pedestrian
";

    fn problem(text: &str) -> LabelProblem {
        match parse_label(text) {
            Err(ParseError::Problem(p)) => p,
            other => panic!("expected a key problem, got {other:?}"),
        }
    }

    #[test]
    fn reads_the_keys() {
        let label = parse_label(GOOD).unwrap();
        assert_eq!(label.lidar_pose, [1.5, -2.0, 3.25, 0.5, 90.0, -1.0]);
        assert_eq!(label.ego_speed_kmh, Some(36.0));
        assert_eq!(label.objects.len(), 2);
        let car = &label.objects[0];
        assert_eq!(car.id, "17");
        assert_eq!(car.box_center_m(), Point3::new(10.0, 20.0, 1.5));
        assert_eq!(car.size_m(), Vector3::new(4.6, 1.8, 1.5));
        assert_eq!(label.objects[1].id, "pedestrian_3");
        assert_eq!(label.objects[1].center, [0.0; 3]);
    }

    #[test]
    fn missing_vehicles_is_no_objects() {
        let label = parse_label("lidar_pose: [0, 0, 0, 0, 0, 0]\n").unwrap();
        assert!(label.objects.is_empty());
        assert_eq!(label.ego_speed_kmh, None);
    }

    #[test]
    fn problems_name_the_key() {
        assert_eq!(
            problem("ego_speed: 3\n"),
            LabelProblem::MissingKey {
                key: "lidar_pose".into()
            }
        );
        assert_eq!(
            problem("lidar_pose: [0, 0, 0, abc, 0, 0]\n"),
            LabelProblem::NotANumber {
                key: "lidar_pose[3]".into(),
                found: "abc".into()
            }
        );
        assert_eq!(
            problem("lidar_pose: [0, 0, 0]\n"),
            LabelProblem::WrongLength {
                key: "lidar_pose".into(),
                expected: 6,
                found: 3
            }
        );
        assert!(matches!(
            problem("lidar_pose: [0, 0, .nan, 0, 0, 0]\n"),
            LabelProblem::NotFinite { .. }
        ));
        let no_extent = GOOD.replace("    extent: [2.3, 0.9, 0.75]\n", "");
        assert_eq!(
            problem(&no_extent),
            LabelProblem::MissingKey {
                key: "vehicles.17.extent".into()
            }
        );
        let bad_angle = GOOD.replace("[0, 45.5, 0]", "[0, \"north\", 0]");
        assert_eq!(
            problem(&bad_angle),
            LabelProblem::NotANumber {
                key: "vehicles.17.angle[1]".into(),
                found: "north".into()
            }
        );
        assert!(matches!(
            problem("- 1\n- 2\n"),
            LabelProblem::WrongKind { .. }
        ));
        assert!(matches!(
            parse_label("lidar_pose: [0, 0\n"),
            Err(ParseError::NotYaml(_))
        ));
    }

    #[test]
    fn written_labels_read_back_exactly() {
        let mut vehicles = BTreeMap::new();
        vehicles.insert(
            3,
            VehicleOut {
                location: [1.0 / 3.0, -1e-7, 123456.789],
                center: [0.0; 3],
                extent: [2.3, 0.925, 0.75],
                angle: [-0.1, 179.999, 1e-20],
                obj_type: "Car",
                speed: 30.5,
            },
        );
        let out = FrameLabelOut {
            lidar_pose: [0.1, 0.2, 0.3, -1.0, 2.0, 3.0],
            ego_speed: 0.0,
            true_ego_pos: [0.0; 6],
            vehicles,
        };
        let text = serde_norway::to_string(&out).unwrap();
        let back = parse_label(&text).unwrap();
        assert_eq!(back.lidar_pose, out.lidar_pose);
        assert_eq!(back.objects[0].location, [1.0 / 3.0, -1e-7, 123456.789]);
        assert_eq!(back.objects[0].angle, [-0.1, 179.999, 1e-20]);
        assert_eq!(back.objects[0].id, "3");
    }
}
