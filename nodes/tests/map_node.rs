//! `map_node`'s logic over the in-process transport: the map of a Lanelet2 file or of
//! a bag is published transient-local, so a fusion node that starts afterwards gets
//! it; bad parameters and bad files are refused naming the file and the problem.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::time::Duration;

use tch::Device;
use v2xpnp_models::config::ModelConfig;
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::Runtime;
use v2xpnp_msgs::v2xpnp_msgs::{Polyline, VectorMap};
use v2xpnp_nodes::clock::ManualClock;
use v2xpnp_nodes::fusion::{FusionNode, FusionNodeParams};
use v2xpnp_nodes::map::{map_qos, MapNode, MapNodeParams};
use v2xpnp_nodes::transport::inproc::InprocTransport;
use v2xpnp_nodes::transport::{TransportExt, TransportKind};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

const LANE: &str = r#"<?xml version="1.0"?>
<osm version="0.6" generator="test">
  <node id="1"><tag k="local_x" v="0"/><tag k="local_y" v="-2"/><tag k="ele" v="3"/></node>
  <node id="2"><tag k="local_x" v="30"/><tag k="local_y" v="-2"/><tag k="ele" v="3"/></node>
  <node id="3"><tag k="local_x" v="0"/><tag k="local_y" v="2"/><tag k="ele" v="3"/></node>
  <node id="4"><tag k="local_x" v="30"/><tag k="local_y" v="2"/><tag k="ele" v="3"/></node>
  <way id="10"><nd ref="1"/><nd ref="2"/><tag k="type" v="line_thin"/></way>
  <way id="11"><nd ref="3"/><nd ref="4"/><tag k="type" v="line_thin"/></way>
  <relation id="20">
    <member type="way" role="left" ref="11"/><member type="way" role="right" ref="10"/>
    <tag k="type" v="lanelet"/><tag k="subtype" v="road"/>
  </relation>
</osm>
"#;

fn params(file: &Path) -> MapNodeParams {
    MapNodeParams {
        map_file: file.to_string_lossy().into_owned(),
        transport: TransportKind::Iceoryx2,
        ..MapNodeParams::default()
    }
}

#[test]
fn a_lanelet2_map_reaches_a_fusion_node_that_starts_later() {
    let dir = tempfile::tempdir().unwrap();
    let osm = dir.path().join("lane.osm");
    std::fs::write(&osm, LANE).unwrap();
    let p = MapNodeParams {
        map_id: "site".into(),
        ..params(&osm)
    };
    p.validate("/map_node").unwrap();
    let map = p.load_map("/map_node").unwrap();
    assert_eq!(map.map_id, "site");
    assert_eq!(map.polylines[0].lane_type, Polyline::LANE_DRIVING);
    assert_eq!(map.polylines[0].points.len(), 31);

    let bus = InprocTransport::new();
    let node = MapNode::new(&p, map.clone(), &bus).unwrap();
    // A late subscriber gets the map from the transient-local history.
    let mut late = bus
        .subscriber::<VectorMap>("/map/vector", &map_qos())
        .unwrap();
    let got = late.recv_timeout(Duration::from_secs(2)).unwrap().unwrap();
    assert_eq!(got.msg, map);
    assert_eq!(node.matched_subscribers(), 1);

    // And so does the fusion node (its map subscription is transient-local too).
    let rt = Runtime::load(
        &ModelConfig::lite(),
        None,
        Device::Cpu,
        FusionMode::Attention,
    )
    .unwrap();
    let fp = FusionNodeParams {
        agent_id: "cav1".into(),
        agent_index: 1,
        objects_topic: "/cav1/perception/objects".into(),
        markers_topic: "/cav1/perception/markers".into(),
        ..FusionNodeParams::default()
    };
    let mut fusion = FusionNode::new(
        "/cav1/fusion_node",
        fp,
        &rt,
        &bus,
        Box::new(ManualClock::new()),
    )
    .unwrap();
    for _ in 0..20 {
        fusion.spin_once(Duration::from_millis(50)).unwrap();
        if fusion.has_map() {
            break;
        }
    }
    assert!(fusion.has_map(), "the fusion node got no map");
}

#[test]
fn a_bag_map_is_served_as_stored() {
    let bag = repo().join("bags/sample_vc.mcap");
    let map = params(&bag).load_map("/map_node").unwrap();
    assert!(!map.polylines.is_empty());
    assert_eq!(map.header.frame_id, "map");
}

#[test]
fn bad_parameters_and_files_are_refused_naming_them() {
    let e = MapNodeParams::default()
        .validate("/map_node")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("/map_node") && e.contains("`map_file` must be set"),
        "{e}"
    );
    let inproc = MapNodeParams {
        transport: TransportKind::Inproc,
        ..params(Path::new("x.osm"))
    };
    assert!(inproc.validate("/map_node").is_err());

    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.osm");
    std::fs::write(&bad, LANE.replace("<nd ref=\"4\"/>", "<nd ref=\"9\"/>")).unwrap();
    let e = params(&bad).load_map("/map_node").unwrap_err().to_string();
    assert!(
        e.contains(&format!("{}: way 11: references node 9", bad.display())),
        "{e}"
    );
    let none = dir.path().join("none.mcap");
    let e = params(&none).load_map("/map_node").unwrap_err().to_string();
    assert!(e.contains("none.mcap"), "{e}");
}
