//! The V2XPnP network in tch: `AgentEncoder` (every CAV and RSU: its own LiDAR
//! history to one compressed BEV feature) and `EgoFusion` (the ego: received features,
//! relative poses, agent types and the vector map to boxes and trajectories).
//!
//! See `models/DESIGN.md` for the stages, their files and the tensor conventions.
//!
//! Owns the network and its inference runtime; frames and agent types come from
//! `v2xpnp_vocab`. Must not depend on: a transport, the bag format, the nodes.

pub mod anchors;
pub mod attention;
pub mod backbone;
pub mod box_coder;
pub mod compress;
pub mod config;
pub mod decode;
pub mod device;
pub mod error;
pub mod fusion;
pub mod head;
pub mod loss;
pub mod map;
pub mod network;
pub mod nms;
pub mod pillar;
pub mod runtime;
pub mod synthetic;
pub mod targets;
pub mod temporal;
pub mod voxel;
pub mod warp;
pub mod weights;
pub mod window;

pub use config::ModelConfig;
pub use error::ModelError;
