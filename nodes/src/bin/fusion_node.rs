//! `fusion_node`: the ego's fusion of every agent's BEV feature with the vector map
//! into autoware PredictedObjects and markers (`v2xpnp_nodes::fusion`). Configured as
//! a ROS 2 node:
//!
//! ```text
//! fusion_node --ros-args -r __ns:=/cav1 --params-file launch_yaml/params/nodes.yaml \
//!     -p agent_id:=cav1 -p agent_index:=1 -p collaboration_mode:=vc
//! ```
//!
//! Parameters: `launch_yaml/README.md`. Over DDS it serves the ROS 2 parameter
//! services (`ros2 param list /cav1/fusion_node`; a few are settable at run time) and
//! publishes its log lines on `/rosout`. SIGINT or SIGTERM stops it (after fusing a
//! pending step).

use std::process::ExitCode;
use std::sync::Arc;

use v2xpnp_nodes::fusion::FusionNodeParams;
use v2xpnp_nodes::fusion::{self, FusionNode};
use v2xpnp_nodes::node::{self, NodeError};
use v2xpnp_nodes::parameters::LiveParams;
use v2xpnp_nodes::{clock, transport};
use v2xpnp_ros::params::NodeConfig;

fn run() -> Result<(), NodeError> {
    let cfg = NodeConfig::from_env("fusion_node", "/")?;
    node::init_tracing(&cfg);
    let params = cfg.typed::<FusionNodeParams>()?;
    let mut p = params.node.clone();
    p.validate(&cfg.fqn())?;
    // The parameters as configured (topics unresolved), for the parameter services.
    let live = Arc::new(LiveParams::new(&cfg, &params)?);
    fusion::resolve_topics(&cfg, &mut p)?;
    let stop = node::shutdown_flag()?;
    let runtime = node::load_runtime(&p.model_config, &p.weights, &p.device)?;
    let t = transport::open(p.transport, &node::transport_options(&cfg)?)?;
    // Over DDS: ~/list_parameters, ~/set_parameters, ... and /rosout.
    let _ros = node::ros_interfaces(&*t, &live)?;
    let clock = clock::open(params.use_sim_time, &*t)?;
    tracing::info!(
        "{}: ego {} mode {:?} on {}, model {}, range {} m, max delay {} s: {} -> {}",
        cfg.fqn(),
        p.agent_id,
        p.collaboration_mode,
        t.kind(),
        runtime.model_id,
        p.comm_range_m,
        p.max_delay_secs,
        p.features_topic,
        p.objects_topic
    );
    let mut node = FusionNode::new(&cfg.fqn(), p, &runtime, &*t, clock)?;
    node.follow(live);
    node.run(&stop)?;
    let s = node.stats();
    tracing::info!("{}: peers per step: {}", cfg.fqn(), node.peer_summary());
    tracing::info!(
        "{}: stopped after {} features, {} steps, {} peer features fused; dropped: {}",
        cfg.fqn(),
        s.features,
        s.steps,
        s.peers_fused,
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
            tracing::error!("fusion_node: {e}");
            eprintln!("fusion_node: error: {e}");
            ExitCode::FAILURE
        }
    }
}
