//! `agent_node`: one CAV's or RSU's LiDAR history to one compressed BEV feature per
//! step (`v2xpnp_nodes::agent`). Configured as a ROS 2 node:
//!
//! ```text
//! agent_node --ros-args -r __ns:=/cav1 --params-file launch_yaml/params/nodes.yaml \
//!     -p agent_id:=cav1 -p agent_index:=1
//! ```
//!
//! Parameters: `launch_yaml/README.md`. Over DDS it serves the ROS 2 parameter
//! services (`ros2 param list /cav1/agent_node`; a few are settable at run time) and
//! publishes its log lines on `/rosout`. SIGINT or SIGTERM stops it.

use std::process::ExitCode;
use std::sync::Arc;

use v2xpnp_nodes::agent::AgentNodeParams;
use v2xpnp_nodes::agent::{self, AgentNode};
use v2xpnp_nodes::node::{self, NodeError};
use v2xpnp_nodes::parameters::LiveParams;
use v2xpnp_nodes::{clock, transport};
use v2xpnp_ros::params::NodeConfig;

fn run() -> Result<(), NodeError> {
    let cfg = NodeConfig::from_env("agent_node", "/")?;
    node::init_tracing(&cfg);
    let params = cfg.typed::<AgentNodeParams>()?;
    let mut p = params.node.clone();
    p.validate(&cfg.fqn())?;
    // The parameters as configured (topics unresolved), for the parameter services.
    let live = Arc::new(LiveParams::new(&cfg, &params)?);
    agent::resolve_topics(&cfg, &mut p)?;
    let stop = node::shutdown_flag()?;
    let runtime = node::load_runtime(&p.model_config, &p.weights, &p.device)?;
    let t = transport::open(p.transport, &node::transport_options(&cfg)?)?;
    // Over DDS: ~/list_parameters, ~/set_parameters, ... and /rosout.
    let _ros = node::ros_interfaces(&*t, &live)?;
    let clock = clock::open(params.use_sim_time, &*t)?;
    let pose = match p.pose_source {
        agent::PoseSource::Odometry => p.odometry_topic.clone(),
        agent::PoseSource::Tf => format!("tf {} -> {}", p.map_frame, p.base_frame()),
        agent::PoseSource::Static => format!("static pose {:?}", p.static_pose),
    };
    tracing::info!(
        "{}: {} ({}) on {}, model {}, {} Hz, T = {}: {} ({:?}) + {} -> {}",
        cfg.fqn(),
        p.agent_id,
        p.agent_type,
        t.kind(),
        runtime.model_id,
        p.step_hz,
        p.history_frames,
        p.points_topic,
        p.points_qos,
        pose,
        p.features_topic
    );
    let mut node = AgentNode::new(&cfg.fqn(), p, &runtime, &*t, clock)?;
    node.follow(live);
    node.run(&stop)?;
    let s = node.stats();
    tracing::info!(
        "{}: stopped after {} clouds, {} features, {} resets, {} steps skipped; dropped: {}",
        cfg.fqn(),
        s.clouds,
        s.steps,
        s.resets,
        s.skipped,
        match node.drops().summary() {
            d if d.is_empty() => "nothing".to_string(),
            d => d,
        }
    );
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("agent_node: {e}");
            eprintln!("agent_node: error: {e}");
            ExitCode::FAILURE
        }
    }
}
