//! `map_node`: serves the vector map from a file (`v2xpnp_nodes::map`): a Lanelet2
//! `.osm` map (Autoware's local coordinates) or a bag with `/map/vector` (a map bag
//! from `v2xpnp map import`), published once on `/map/vector`, transient-local, so
//! fusion nodes get the map without the simulator's bags. Configured as a ROS 2 node:
//!
//! ```text
//! map_node --ros-args -p map_file:=town.osm [-p transport:=dds] [-p map_id:=town]
//! ```
//!
//! Parameters: `launch_yaml/README.md`. SIGINT or SIGTERM stops it.

use std::process::ExitCode;

use v2xpnp_nodes::map::{self, MapNode, MapNodeParams};
use v2xpnp_nodes::node::{self, NodeError};
use v2xpnp_nodes::transport;
use v2xpnp_ros::params::NodeConfig;

fn run() -> Result<(), NodeError> {
    let cfg = NodeConfig::from_env("map_node", "/")?;
    node::init_tracing(&cfg);
    let params = cfg.typed::<MapNodeParams>()?;
    let mut p = params.node;
    p.validate(&cfg.fqn())?;
    map::resolve_topics(&cfg, &mut p)?;
    let stop = node::shutdown_flag()?;
    let m = p.load_map(&cfg.fqn())?;
    let points: usize = m.polylines.iter().map(|l| l.points.len()).sum();
    let t = transport::open(
        p.transport,
        &transport::TransportOptions::from_env(cfg.name())?,
    )?;
    let node = MapNode::new(&p, m, &*t)?;
    tracing::info!(
        "{}: map {} from {}: {} polylines, {points} points on {} over {} (transient-local)",
        cfg.fqn(),
        node.map().map_id,
        p.map_file,
        node.map().polylines.len(),
        p.map_topic,
        t.kind(),
    );
    node.run(&stop);
    tracing::info!("{}: stopped", cfg.fqn());
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("map_node: {e}");
            eprintln!("map_node: error: {e}");
            ExitCode::FAILURE
        }
    }
}
