//! Crafted inputs for the fusion-node tests that bypass the agent node (the flood and
//! signed-feature tests): the four real agents, one-step features of the link's shape
//! and cav1's fusion parameters.

use std::path::Path;

use tch::Device;
use v2xpnp_models::config::ModelConfig;
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::Runtime;
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::feature::{self, Codec, Dtype, Shape};
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::v2xpnp_msgs::BevFeature;
use v2xpnp_nodes::fusion::FusionNodeParams;
use v2xpnp_vocab::{AgentType, CollaborationMode, Pose2};

use crate::repo;

/// The bags' first step stamp (ns).
pub const T0: i64 = 1_700_000_000_000_000_000;
/// The step period (ns): 0.5 s.
pub const STEP: i64 = 500_000_000;

/// (id, type, index, x, y) of the real agents; cav1 is the ego.
pub const AGENTS: [(&str, AgentType, i32, f64, f64); 4] = [
    ("cav1", AgentType::Cav, 1, 0.0, 0.0),
    ("cav2", AgentType::Cav, 2, 30.0, 4.0),
    ("rsu1", AgentType::Rsu, -1, 20.0, -20.0),
    ("rsu2", AgentType::Rsu, -2, -15.0, 10.0),
];

/// The lite network on the CPU with `weights` (fresh ones without).
///
/// # Panics
/// If the shipped config or the weights do not load.
#[allow(clippy::unwrap_used)]
pub fn runtime(weights: Option<&Path>) -> Runtime {
    let cfg = ModelConfig::load(&repo().join("models/configs/lite.yaml")).unwrap();
    Runtime::load(&cfg, weights, Device::Cpu, FusionMode::Attention).unwrap()
}

/// A well-formed, unsigned one-step feature of the link's shape at `(x, y)`; its
/// values are `((i * 7 + sequence + salt) % 13) * 0.05` for cell `i`.
///
/// # Panics
/// If the encoding fails (it does not for the link's shape).
#[allow(clippy::unwrap_used)]
pub fn feature(
    rt: &Runtime,
    (id, ty, index): (&str, AgentType, i32),
    (x, y): (f64, f64),
    stamp: i64,
    sequence: u32,
    salt: usize,
) -> BevFeature {
    let cfg = rt.cfg();
    let (c, h, w) = rt.link_shape();
    let pose = Pose2 {
        x,
        y,
        z: 1.9,
        yaw: 0.0,
    }
    .to_pose();
    let mut msg = BevFeature {
        header: Header::new(Time::from_nanos(stamp), format!("{id}/base_link")),
        agent_id: id.into(),
        agent_index: index,
        agent_type: ty.code(),
        sequence,
        model_id: rt.model_id.clone(),
        pose: pose.clone(),
        x_min_m: cfg.grid.x_min_m as f32,
        x_max_m: cfg.grid.x_max_m as f32,
        y_min_m: cfg.grid.y_min_m as f32,
        y_max_m: cfg.grid.y_max_m as f32,
        resolution_m: cfg.grid.feature_res_m() as f32,
        channels_full: cfg.backbone.out_channels as u32,
        history_frames: 1,
        frame_stamps: vec![Time::from_nanos(stamp)],
        frame_poses: vec![pose],
        ..Default::default()
    };
    let shape = Shape {
        frames: 1,
        channels: c as u32,
        height: h as u32,
        width: w as u32,
    };
    let values: Vec<f32> = (0..shape.len())
        .map(|i| ((i * 7 + sequence as usize + salt) % 13) as f32 * 0.05)
        .collect();
    feature::encode(&mut msg, shape, &values, Dtype::F16, Codec::Lz4).unwrap();
    msg
}

/// cav1's fusion node in VC mode publishing under `/cav1/perception/`; the tests
/// set what they exercise on top.
pub fn cav1_params() -> FusionNodeParams {
    FusionNodeParams {
        agent_id: "cav1".into(),
        agent_type: AgentType::Cav,
        agent_index: 1,
        collaboration_mode: CollaborationMode::Vc,
        objects_topic: "/cav1/perception/objects".into(),
        markers_topic: "/cav1/perception/markers".into(),
        ..FusionNodeParams::default()
    }
}
