//! ROS 2 messages of v2xpnp-ros, field for field as in ROS 2 Humble/Jazzy.
//!
//! The types are generated at build time from the `.msg` files in `upstream/`
//! (standard ROS 2 and Autoware definitions) and `v2xpnp_msgs/msg/` (our own ROS 2
//! interface package), so fields, constants and schema texts have one source.
//! Each type implements [`RosMessage`]: its ROS type name, its DDS type name and its
//! full `ros2msg` definition (the text rosbag2 stores as an MCAP schema).
//!
//! This crate is the protocol layer: it depends on neither tch nor any transport.
//! [`feature`] encodes and decodes the payload of `v2xpnp_msgs/BevFeature`;
//! [`auth`] signs and verifies `BevFeature` and `AgentState` (Ed25519).
//!
//! ```
//! use v2xpnp_msgs::{cdr, geometry_msgs::Point, RosMessage};
//!
//! let p = Point { x: 1.0, y: 2.0, z: 3.0 };
//! let bytes = cdr::encode(&p).unwrap();
//! assert_eq!(&bytes[..4], &[0, 1, 0, 0]); // plain CDR, little-endian
//! assert_eq!(cdr::decode::<Point>(&bytes).unwrap(), p);
//! assert_eq!(Point::TYPE_NAME, "geometry_msgs/msg/Point");
//! assert_eq!(Point::DDS_TYPE_NAME, "geometry_msgs::msg::dds_::Point_");
//! ```
//!
//! Owns the wire: message types, CDR, PointCloud2 I/O, the BevFeature payload codec.
//! Must not depend on: tch, any transport (iceoryx2, ros2-client, rustdds, tokio),
//! MCAP (`scripts/check_forbidden_deps.sh`).

#![allow(clippy::derive_partial_eq_without_eq)]

pub mod auth;
pub mod cdr;
mod ext;
pub mod feature;
pub mod pointcloud;

pub use cdr::CdrError;

/// A ROS 2 message type.
pub trait RosMessage:
    serde::Serialize
    + serde::de::DeserializeOwned
    + Clone
    + std::fmt::Debug
    + PartialEq
    + Default
    + Send
    + Sync
    + 'static
{
    /// ROS type name, `pkg/msg/Type` (also the MCAP schema name).
    const TYPE_NAME: &'static str;
    /// DDS type name, `pkg::msg::dds_::Type_`.
    const DDS_TYPE_NAME: &'static str;
    /// The `ros2msg` definition: this type's `.msg` text followed by every
    /// dependency's, each after a line of 80 `=` and `MSG: pkg/Type`.
    const DEFINITION: &'static str;
    /// Trailing 4-byte fields (u32s, sequence lengths) added to the type after
    /// recordings were made (the fields after a `#@tail` line of its `.msg`): a
    /// sample that ends before them decodes with them zero or empty
    /// ([`cdr::decode`]). 0 for every type without such fields.
    const LEGACY_TAIL_WORDS: usize = 0;
}

/// Name and definition of a message type, for code that handles types by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TypeInfo {
    /// `pkg/msg/Type`.
    pub type_name: &'static str,
    /// `pkg::msg::dds_::Type_`.
    pub dds_type_name: &'static str,
    /// Full `ros2msg` definition.
    pub definition: &'static str,
}

impl TypeInfo {
    /// The info of `T`.
    pub fn of<T: RosMessage>() -> Self {
        Self {
            type_name: T::TYPE_NAME,
            dds_type_name: T::DDS_TYPE_NAME,
            definition: T::DEFINITION,
        }
    }
}

/// Every message type this crate knows, sorted by type name.
pub fn all_types() -> Vec<TypeInfo> {
    let mut v = Vec::new();
    macro_rules! push {
        ($t:ty) => {
            v.push(TypeInfo::of::<$t>());
        };
    }
    for_each_message!(push);
    v.sort_by_key(|t| t.type_name);
    v
}

/// Looks a type up by its ROS name (`pkg/msg/Type` or `pkg/Type`).
pub fn type_info(name: &str) -> Option<TypeInfo> {
    let normalized = match name.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, ty] => format!("{pkg}/msg/{ty}"),
        _ => name.to_string(),
    };
    all_types().into_iter().find(|t| t.type_name == normalized)
}

#[allow(missing_docs, clippy::all)]
mod generated {
    include!(concat!(env!("OUT_DIR"), "/generated.rs"));
}
pub use generated::*;
