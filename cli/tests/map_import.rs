//! `v2xpnp map import` as the binary runs: a small Lanelet2 file becomes a map bag with
//! one transient-local /map/vector message; bad input exits non-zero naming the file
//! and the problem. (A map written by the Lanelet2 library itself:
//! `tests/tests/lanelet2_import.rs`.)

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Output};

use v2xpnp_msgs::v2xpnp_msgs::{Polyline, VectorMap};
use v2xpnp_ros::{Durability, Reliability};
use v2xpnp_rosbag::BagReader;

fn v2xpnp(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_v2xpnp"))
        .args(args)
        .output()
        .unwrap()
}

/// One 20 m lane along +x between two curbs.
const LANE: &str = r#"<?xml version="1.0"?>
<osm version="0.6" generator="test">
  <node id="1" lat="0" lon="0"><tag k="local_x" v="100"/><tag k="local_y" v="-2"/></node>
  <node id="2" lat="0" lon="0"><tag k="local_x" v="120"/><tag k="local_y" v="-2"/></node>
  <node id="3" lat="0" lon="0"><tag k="local_x" v="100"/><tag k="local_y" v="2"/></node>
  <node id="4" lat="0" lon="0"><tag k="local_x" v="120"/><tag k="local_y" v="2"/></node>
  <way id="10"><nd ref="1"/><nd ref="2"/><tag k="type" v="road_border"/></way>
  <way id="11"><nd ref="3"/><nd ref="4"/><tag k="type" v="road_border"/></way>
  <relation id="20">
    <member type="way" role="left" ref="11"/>
    <member type="way" role="right" ref="10"/>
    <tag k="type" v="lanelet"/><tag k="subtype" v="road"/>
  </relation>
</osm>
"#;

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_string_lossy().into_owned()
}

#[test]
fn imports_a_lanelet2_file_as_a_map_bag() {
    let dir = tempfile::tempdir().unwrap();
    let osm = write(dir.path(), "lane.osm", LANE);
    let out = dir.path().join("lane.mcap");
    let out_s = out.to_string_lossy().into_owned();
    let o = v2xpnp(&["map", "import", &osm, "--out", &out_s]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("map lane: 3 polylines (1 driving, 2 boundary), 63 points"),
        "{text}"
    );

    let bag = BagReader::open(&out).unwrap();
    let topic = bag.topic("/map/vector").unwrap();
    assert_eq!(topic.type_name, "v2xpnp_msgs/msg/VectorMap");
    let qos = &topic.offered_qos_profiles[0];
    assert_eq!(qos.durability, Durability::TransientLocal);
    assert_eq!(qos.reliability, Reliability::Reliable);
    let maps: Vec<VectorMap> = bag
        .messages::<VectorMap>("/map/vector")
        .unwrap()
        .map(|m| m.unwrap().msg)
        .collect();
    assert_eq!(maps.len(), 1);
    let lane = &maps[0].polylines[0];
    assert_eq!(lane.lane_type, Polyline::LANE_DRIVING);
    assert_eq!(lane.points.len(), 21);
    assert_eq!((lane.points[0].x, lane.points[0].y), (100.0, 0.0));
    assert_eq!((lane.points[20].x, lane.points[20].y), (120.0, 0.0));

    // An existing output is kept unless --force.
    let o = v2xpnp(&["map", "import", &osm, "--out", &out_s]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("exists (use --force"));
    let o = v2xpnp(&[
        "map", "import", &osm, "--out", &out_s, "--force", "--map-id", "x",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("map x:"));
}

#[test]
fn bad_files_exit_non_zero_naming_the_file_and_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.mcap").to_string_lossy().into_owned();
    for (name, text, want) in [
        (
            "missing_way.osm",
            LANE.replace("ref=\"10\"/>\n    <tag", "ref=\"12\"/>\n    <tag"),
            "relation 20 (lanelet): its `right` member references way 12, which the file lacks",
        ),
        (
            "missing_node.osm",
            LANE.replace("<nd ref=\"4\"/>", "<nd ref=\"5\"/>"),
            "way 11: references node 5, which the file lacks",
        ),
        (
            "bad_number.osm",
            LANE.replace(
                "v=\"120\"/><tag k=\"local_y\" v=\"2\"",
                "v=\"1,2e\"/><tag k=\"local_y\" v=\"2\"",
            ),
            "node 4: tag `local_x` \"1,2e\" is not a finite number",
        ),
        (
            "latlon_only.osm",
            LANE.replace(
                "<tag k=\"local_x\" v=\"100\"/><tag k=\"local_y\" v=\"-2\"/>",
                "",
            ),
            "node 1: (in way 10) has no `local_x`/`local_y` tags",
        ),
        (
            "empty.osm",
            "<osm version=\"0.6\"/>".into(),
            "no lanelet in the file",
        ),
    ] {
        let osm = write(dir.path(), name, &text);
        let o = v2xpnp(&["map", "import", &osm, "--out", &out]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{name}: exit 0");
        assert!(
            err.contains(&format!("{osm}: ")) && err.contains(want),
            "{name}: {err}"
        );
        assert!(!Path::new(&out).exists(), "{name}: wrote {out}");
    }
}
