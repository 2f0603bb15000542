//! The OpenCOOD / V2X-Real dataset layout (SPEC section 6), both ways: the simulator
//! writes it ([`write`](mod@write)), the converter reads it into a bag with the simulator's
//! topics ([`convert`]).
//!
//! # Layout
//!
//! ```text
//! DIR/<scenario>/<agent id>/<timestamp>.yaml    pose and the agent's own annotations
//! DIR/<scenario>/<agent id>/<timestamp>.pcd     its sweep, in <agent>/lidar
//!                                      (.bin)   or float32 N x 4 (x, y, z, intensity)
//! ```
//!
//! - `<agent id>`: the V2X-Real integer id, >= 0 for a CAV, < 0 for infrastructure
//!   (the V2X-Real loader sorts and filters agents by the sign of `int(dir name)`).
//! - `<timestamp>`: the frame number, zero-padded to six digits (`000000.yaml`,
//!   `000001.yaml`, ... at 10 Hz), as OpenCOOD's loaders expect (`'000078'` in their
//!   docs; they take the file stem as the key and sort the stems as text). The
//!   converter orders stems by their integer value and numbers the frames of the
//!   scenario by rank in the union of all agents' stems, so OPV2V's every-other-number
//!   stems (`000068`, `000070`) still give one frame per period.
//! - Clouds: binary PCD (`FIELDS x y z intensity`, `TYPE F F F F`) by default, or
//!   `.bin` float32 x, y, z, intensity records as V2X-Real's `load_lidar_bin` reads.
//!   The converter also reads ASCII PCD, any numeric field types, extra fields, and
//!   rejects `binary_compressed` with a message.
//!
//! # Yaml keys
//!
//! ```yaml
//! lidar_pose: [x, y, z, roll, yaw, pitch]   # map_from_lidar, metres and DEGREES
//! ego_speed: 39.6                           # km/h
//! true_ego_pos: [x, y, z, roll, yaw, pitch] # writer only: true map_from_base_link
//! vehicles:
//!   17:                                     # the agent's own annotation id
//!     location: [x, y, z]                   # map, metres
//!     center: [0.0, 0.0, 0.0]               # box centre = location + center
//!     extent: [2.3, 0.925, 0.75]            # HALF length, width, height
//!     angle: [roll, yaw, pitch]             # degrees
//!     obj_type: Car
//!     speed: 36.0                           # writer only: km/h
//! ```
//!
//! Angles follow OpenCOOD's `x_to_world`, the rotation the dataset's own code builds
//! from `[roll, yaw, pitch]`: it equals ROS's `Rz(yaw) Ry(pitch) Rx(roll)` with the
//! signs of roll and pitch flipped (the CARLA convention OpenCOOD inherited), so
//! `ros (roll, pitch, yaw) = (-roll, -pitch, yaw)` in radians ([`pose_to_isometry`],
//! [`isometry_to_pose`]). Yaw, the angle that matters in BEV, is the same in both.
//!
//! # Agents and classes
//!
//! The converter names agents as SPEC section 3 does ([`agent_names`]): CAVs (id >=
//! 0) `cav1`, `cav2`, ... by increasing id; infrastructure (id < 0) `rsu1`, `rsu2`,
//! ... by increasing |id|. Class names are V2X-Real's ([`obj_type_name`],
//! [`parse_obj_type`]); names outside the ten classes (`TrashCan`, `FireHydrant`, ...)
//! are skipped and counted.

pub mod convert;
pub mod label;
pub mod merge;
pub mod pcd;
pub mod write;

use std::path::PathBuf;

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use v2xpnp_sim::ObjectClass;

pub use pcd::PcdError;

/// Name of the bag metadata record the converter writes.
pub const METADATA_NAME: &str = "v2xpnp_convert";

/// The file stem of frame `index`: six digits, zero-padded.
pub fn timestamp_stem(index: usize) -> String {
    format!("{index:06}")
}

/// Cloud file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum CloudFormat {
    /// Binary PCD with x, y, z, intensity float32.
    Pcd,
    /// float32 N x 4 (x, y, z, intensity), little-endian, no header.
    Bin,
}

impl CloudFormat {
    /// The file extension, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            CloudFormat::Pcd => "pcd",
            CloudFormat::Bin => "bin",
        }
    }
}

/// The dataset's name of a class (V2X-Real spelling).
pub fn obj_type_name(class: ObjectClass) -> &'static str {
    match class {
        ObjectClass::Car => "Car",
        ObjectClass::Pedestrian => "Pedestrian",
        ObjectClass::Scooter => "ScooterRider",
        ObjectClass::Motorcycle => "Motorcycle",
        ObjectClass::Bicycle => "BicycleRider",
        ObjectClass::Truck => "Truck",
        ObjectClass::Van => "Van",
        ObjectClass::ConcreteTruck => "ConcreteTruck",
        ObjectClass::Bus => "Bus",
        ObjectClass::RoadBarrier => "RoadBarrier",
    }
}

/// The class of an `obj_type`, ignoring case, spaces, `_` and `-`: the writer's names,
/// V2X-Real's (`PoliceCar`, `LongVehicle`, `Child`, `RoadWorker`, `ScooterRider`,
/// `MotorcyleRider` as its code spells it, `BicycleRider`, ...) and a few common
/// aliases. `None` for classes outside the ten.
pub fn parse_obj_type(name: &str) -> Option<ObjectClass> {
    let key: String = name
        .chars()
        .filter(|c| !matches!(c, ' ' | '_' | '-'))
        .map(|c| c.to_ascii_lowercase())
        .collect();
    Some(match key.as_str() {
        "car" | "policecar" | "longvehicle" | "vehicle" | "suv" | "pickup" => ObjectClass::Car,
        "pedestrian" | "child" | "roadworker" | "person" => ObjectClass::Pedestrian,
        "scooter" | "scooterrider" => ObjectClass::Scooter,
        "motorcycle" | "motorcyclerider" | "motorcylerider" | "motorbike" => {
            ObjectClass::Motorcycle
        }
        "bicycle" | "bicyclerider" | "cyclist" | "bike" => ObjectClass::Bicycle,
        "truck" | "boxtruck" => ObjectClass::Truck,
        "van" => ObjectClass::Van,
        "concretetruck" | "mixer" => ObjectClass::ConcreteTruck,
        "bus" => ObjectClass::Bus,
        "roadbarrier" | "barrier" => ObjectClass::RoadBarrier,
        _ => return None,
    })
}

/// Whether a V2X-Real id is a CAV's (>= 0) or infrastructure's (< 0).
pub fn is_cav_id(id: i32) -> bool {
    id >= 0
}

/// Agent names for V2X-Real ids, index for index: CAVs `cav1`, `cav2`, ... by
/// increasing id, infrastructure `rsu1`, `rsu2`, ... by increasing |id|.
pub fn agent_names(ids: &[i32]) -> Vec<String> {
    let mut cavs: Vec<i32> = ids.iter().copied().filter(|&i| is_cav_id(i)).collect();
    let mut rsus: Vec<i32> = ids.iter().copied().filter(|&i| !is_cav_id(i)).collect();
    cavs.sort_unstable();
    rsus.sort_unstable_by_key(|i| i.unsigned_abs());
    ids.iter()
        .map(|id| {
            if is_cav_id(*id) {
                let rank = cavs.iter().position(|c| c == id).unwrap_or(0);
                format!("cav{}", rank + 1)
            } else {
                let rank = rsus.iter().position(|c| c == id).unwrap_or(0);
                format!("rsu{}", rank + 1)
            }
        })
        .collect()
}

/// The rotation of OpenCOOD angles (degrees), as `x_to_world` builds it.
pub fn rotation_of_angles(roll_deg: f64, yaw_deg: f64, pitch_deg: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(
        -roll_deg.to_radians(),
        -pitch_deg.to_radians(),
        yaw_deg.to_radians(),
    )
}

/// OpenCOOD angles `[roll, yaw, pitch]` (degrees) of a rotation.
pub fn angles_of_rotation(rotation: &UnitQuaternion<f64>) -> [f64; 3] {
    let (roll, pitch, yaw) = rotation.euler_angles();
    [-roll.to_degrees(), yaw.to_degrees(), -pitch.to_degrees()]
}

/// `map_from_x` of an OpenCOOD pose `[x, y, z, roll, yaw, pitch]` (metres, degrees).
pub fn pose_to_isometry(pose: &[f64; 6]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(pose[0], pose[1], pose[2]),
        rotation_of_angles(pose[3], pose[4], pose[5]),
    )
}

/// The OpenCOOD pose `[x, y, z, roll, yaw, pitch]` (metres, degrees) of `map_from_x`.
pub fn isometry_to_pose(iso: &Isometry3<f64>) -> [f64; 6] {
    let t = iso.translation.vector;
    let [roll, yaw, pitch] = angles_of_rotation(&iso.rotation);
    [t.x, t.y, t.z, roll, yaw, pitch]
}

/// Maps an I/O error on `path` to [`OpencoodError::Io`].
pub(crate) fn io<'a>(
    path: &'a std::path::Path,
    action: &'static str,
) -> impl FnOnce(std::io::Error) -> OpencoodError + 'a {
    move |source| OpencoodError::Io {
        path: path.to_path_buf(),
        action,
        source,
    }
}

/// What is wrong in a yaml label file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LabelProblem {
    /// A required key is absent.
    #[error("missing `{key}`")]
    MissingKey {
        /// The key, with its path (`vehicles.17.extent`).
        key: String,
    },
    /// A value that must be a number is not.
    #[error("`{key}` is not a number (found {found})")]
    NotANumber {
        /// The key, with its path and index (`lidar_pose[3]`).
        key: String,
        /// What was found, as YAML.
        found: String,
    },
    /// A list of the wrong length.
    #[error("`{key}` must have {expected} numbers, found {found}")]
    WrongLength {
        /// The key.
        key: String,
        /// Expected length.
        expected: usize,
        /// Found length.
        found: usize,
    },
    /// A value of the wrong kind (a list where a mapping is needed, ...).
    #[error("`{key}` must be {expected} (found {found})")]
    WrongKind {
        /// The key.
        key: String,
        /// What it must be.
        expected: &'static str,
        /// What was found, as YAML.
        found: String,
    },
    /// A number that is NaN or infinite.
    #[error("`{key}` is not finite ({value})")]
    NotFinite {
        /// The key.
        key: String,
        /// The value.
        value: f64,
    },
}

/// Why a dataset directory cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum OpencoodError {
    /// A file-system operation failed.
    #[error("{}: cannot {action}: {source}", .path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What was attempted.
        action: &'static str,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A yaml file that is not YAML.
    #[error("{}: not valid YAML: {message}", .path.display())]
    Yaml {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A yaml file with a missing or malformed key.
    #[error("{}: {problem}", .path.display())]
    Label {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: LabelProblem,
    },
    /// A point-cloud file that cannot be read.
    #[error("{}: {problem}", .path.display())]
    Cloud {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: PcdError,
    },
    /// An agent directory whose name is not an integer id.
    #[error(
        "{}: agent directory `{name}` is not an integer V2X-Real id (>= 0 for a CAV, \
         < 0 for infrastructure)", .path.display()
    )]
    AgentDirName {
        /// The directory.
        path: PathBuf,
        /// Its name.
        name: String,
    },
    /// Two agent directories with the same id (`1` and `01`).
    #[error("{}: agent directories `{first}` and `{second}` have the same id", .path.display())]
    DuplicateAgent {
        /// The scenario directory.
        path: PathBuf,
        /// One name.
        first: String,
        /// The other.
        second: String,
    },
    /// Two files of one agent for the same timestamp (`68.yaml` and `000068.yaml`).
    #[error("{}: `{first}` and `{second}` are the same timestamp", .path.display())]
    DuplicateTimestamp {
        /// The agent directory.
        path: PathBuf,
        /// One file.
        first: String,
        /// The other.
        second: String,
    },
    /// A yaml file without a point cloud of the same timestamp.
    #[error("{}: no point cloud for this frame (looked for {})", .yaml.display(), .looked_for.join(", "))]
    MissingCloud {
        /// The yaml file.
        yaml: PathBuf,
        /// The file names looked for.
        looked_for: Vec<String>,
    },
    /// Nothing to convert, or not a dataset layout.
    #[error("{}: {reason}", .path.display())]
    NotADataset {
        /// The directory.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// A bag error while writing.
    #[error(transparent)]
    Bag(#[from] v2xpnp_rosbag::BagError),
    /// A cloud that cannot be encoded as PointCloud2.
    #[error("{}: {source}", .path.display())]
    Points {
        /// The cloud file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: v2xpnp_msgs::pointcloud::PointCloudError,
    },
    /// A simulator error while writing.
    #[error("simulating a frame: {0}")]
    Sim(#[from] v2xpnp_sim::SimError),
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use nalgebra::{Matrix3, Point3};

    use super::*;

    /// OpenCOOD's `x_to_world` rotation, transcribed from its formula.
    fn x_to_world_rotation(roll_deg: f64, yaw_deg: f64, pitch_deg: f64) -> Matrix3<f64> {
        let (sy, cy) = yaw_deg.to_radians().sin_cos();
        let (sr, cr) = roll_deg.to_radians().sin_cos();
        let (sp, cp) = pitch_deg.to_radians().sin_cos();
        Matrix3::new(
            cp * cy,
            cy * sp * sr - sy * cr,
            -cy * sp * cr - sy * sr,
            sy * cp,
            sy * sp * sr + cy * cr,
            -sy * sp * cr + cy * sr,
            sp,
            -cp * sr,
            cp * cr,
        )
    }

    #[test]
    fn angles_match_opencood_x_to_world() {
        for (r, y, p) in [
            (0.0, 0.0, 0.0),
            (3.0, 40.0, -7.0),
            (-12.0, -170.0, 5.5),
            (1.0, 90.0, 2.0),
        ] {
            let ours = rotation_of_angles(r, y, p)
                .to_rotation_matrix()
                .into_inner();
            let theirs = x_to_world_rotation(r, y, p);
            assert!(
                (ours - theirs).abs().max() < 1e-12,
                "{r} {y} {p}:\n{ours}\n{theirs}"
            );
            let back = angles_of_rotation(&rotation_of_angles(r, y, p));
            for (a, b) in back.iter().zip([r, y, p]) {
                assert!((a - b).abs() < 1e-9, "{back:?} vs {r} {y} {p}");
            }
        }
    }

    #[test]
    fn pose_round_trip() {
        let iso = Isometry3::from_parts(
            Translation3::new(12.5, -3.25, 1.75),
            UnitQuaternion::from_euler_angles(0.01, -0.03, 2.9),
        );
        let back = pose_to_isometry(&isometry_to_pose(&iso));
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-12);
        // a point ahead of the sensor lands where both say
        let p = Point3::new(10.0, 0.0, 0.0);
        assert!((back * p - iso * p).norm() < 1e-9);
    }

    #[test]
    fn agents_are_named_by_sign_and_order_of_id() {
        assert_eq!(
            agent_names(&[2, -1, 1, -2]),
            ["cav2", "rsu1", "cav1", "rsu2"]
        );
        assert_eq!(
            agent_names(&[-5, 0, -3, 7, 3]),
            ["rsu2", "cav1", "rsu1", "cav3", "cav2"]
        );
        assert_eq!(agent_names(&[-1]), ["rsu1"]);
    }

    #[test]
    fn class_names_round_trip_and_aliases() {
        for class in ObjectClass::ALL {
            assert_eq!(parse_obj_type(obj_type_name(class)), Some(class));
            assert_eq!(
                parse_obj_type(class.name()),
                Some(class),
                "{}",
                class.name()
            );
        }
        assert_eq!(
            parse_obj_type("MotorcyleRider"),
            Some(ObjectClass::Motorcycle)
        );
        assert_eq!(
            parse_obj_type("concrete_truck"),
            Some(ObjectClass::ConcreteTruck)
        );
        assert_eq!(parse_obj_type("PoliceCar"), Some(ObjectClass::Car));
        assert_eq!(parse_obj_type("TrashCan"), None);
    }

    #[test]
    fn stems_are_six_digits() {
        assert_eq!(timestamp_stem(68), "000068");
        assert_eq!(timestamp_stem(1_234_567), "1234567");
    }
}
