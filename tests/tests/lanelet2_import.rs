//! A Lanelet2 map written by the official Lanelet2 bindings (`tests/python/lanelet2_map.py`:
//! lanelet2's API, `lanelet2.io.write` with a UTM projector, Autoware's `local_x` /
//! `local_y` / `ele` point tags) goes through `v2xpnp map import` (the function the
//! binary runs) into a map bag, is read back as the map node reads it
//! (`v2xpnp_data::mapfile::load`), and its lanes match what lanelet2 itself makes of
//! the file (bounds and centrelines, written by the script as JSON).
//!
//! Needs the test tools' Python (`V2XPNP_PYTHON`, made by `scripts/setup.sh`); a venv
//! without the `lanelet2` package (pinned in `scripts/requirements-test.txt`) skips the
//! test, saying so.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

use serde_json::Value;
use v2xpnp_data::mapfile;
use v2xpnp_msgs::v2xpnp_msgs::{Polyline, VectorMap};
use v2xpnp_tests::python;

type P = [f64; 3];

fn points(v: &Value) -> Vec<P> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let p = p.as_array().unwrap();
            [
                p[0].as_f64().unwrap(),
                p[1].as_f64().unwrap(),
                p[2].as_f64().unwrap(),
            ]
        })
        .collect()
}

fn of(p: &Polyline) -> Vec<P> {
    p.points.iter().map(|q| [q.x, q.y, q.z]).collect()
}

fn d2(a: P, b: P) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Planar distance from `p` to the polyline, and the height there.
fn nearest(p: P, line: &[P]) -> (f64, f64) {
    let mut best = (f64::INFINITY, 0.0);
    for w in line.windows(2) {
        let (a, b) = (w[0], w[1]);
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = dx * dx + dy * dy;
        let t = if len2 > 0.0 {
            (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = [a[0] + t * dx, a[1] + t * dy, a[2] + t * (b[2] - a[2])];
        let d = d2(p, q);
        if d < best.0 {
            best = (d, q[2]);
        }
    }
    best
}

/// `got` runs along `want` (same ends, in order, every point on it, height too), with
/// points evenly spaced at most 1 m apart.
fn assert_follows(what: &str, got: &[P], want: &[P], tol: f64) {
    assert!(got.len() >= 2, "{what}: {} points", got.len());
    assert!(
        d2(got[0], want[0]) < tol && d2(got[got.len() - 1], want[want.len() - 1]) < tol,
        "{what}: ends {:?} .. {:?}, lanelet2 {:?} .. {:?}",
        got[0],
        got[got.len() - 1],
        want[0],
        want[want.len() - 1]
    );
    for p in got {
        let (d, z) = nearest(*p, want);
        assert!(d < tol, "{what}: {p:?} is {d} m off lanelet2's line");
        assert!((p[2] - z).abs() < tol, "{what}: {p:?} height, lanelet2 {z}");
    }
    let gaps: Vec<f64> = got.windows(2).map(|w| d2(w[0], w[1])).collect();
    let (lo, hi) = gaps
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(l, h), &g| (l.min(g), h.max(g)));
    assert!(hi <= 1.0 + 1e-9, "{what}: gap {hi} m > 1 m");
    assert!(
        hi - lo < 0.05 * hi + 1e-6,
        "{what}: uneven spacing {lo}..{hi}"
    );
}

fn has_lanelet2(python: &Path) -> bool {
    Command::new(python)
        .args(["-c", "import lanelet2.io, lanelet2.projection"])
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn a_map_written_by_lanelet2_imports_with_its_geometry() {
    let py = python::interpreter();
    if !has_lanelet2(&py) {
        eprintln!(
            "SKIPPED: {} has no `lanelet2` package (pinned in scripts/requirements-test.txt; \
             run `bash scripts/setup.sh`)",
            py.display()
        );
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let (osm, json, bag) = (
        dir.path().join("town.osm"),
        dir.path().join("town.json"),
        dir.path().join("town.mcap"),
    );
    let out = python::run_script("lanelet2_map.py", &[&osm, &json]);
    assert!(
        out.status.success(),
        "lanelet2_map.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let expected: Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let lanelets = expected["lanelets"].as_array().unwrap();
    assert_eq!(lanelets.len(), 6);

    let mut stdout = Vec::new();
    v2xpnp_cli::run_args(
        [
            "v2xpnp",
            "map",
            "import",
            osm.to_str().unwrap(),
            "--out",
            bag.to_str().unwrap(),
        ],
        &mut stdout,
    )
    .unwrap();
    let text = String::from_utf8(stdout).unwrap();
    assert!(
        text.contains("map town: 9 polylines (4 driving, 3 boundary, 1 sidewalk, 1 crosswalk)"),
        "{text}"
    );
    let map: VectorMap = mapfile::load(&bag).unwrap();
    assert_eq!(map.map_id, "town");
    assert_eq!(map.header.frame_id, "map");
    // The .osm itself loads to the same map (the map node takes either).
    assert_eq!(mapfile::load(&osm).unwrap(), map);

    let lines = |t: u8| -> Vec<Vec<P>> {
        map.polylines
            .iter()
            .filter(|p| p.lane_type == t)
            .map(of)
            .collect()
    };
    let (driving, bounds, walks, crosswalks) = (
        lines(Polyline::LANE_DRIVING),
        lines(Polyline::LANE_BOUNDARY),
        lines(Polyline::LANE_SIDEWALK),
        lines(Polyline::LANE_CROSSWALK),
    );
    let mut road_bounds = Vec::new();
    let mut k = 0;
    for ll in lanelets {
        let name = ll["name"].as_str().unwrap();
        let centre = points(&ll["centerline"]);
        match ll["subtype"].as_str().unwrap() {
            "road" => {
                // Driving centrelines in lanelet id order, in the direction of travel.
                assert_follows(name, &driving[k], &centre, 0.05);
                k += 1;
                for side in ["left", "right"] {
                    if ll[format!("{side}_type")] != "virtual" {
                        road_bounds.push((ll[format!("{side}_way")].as_i64(), points(&ll[side])));
                    }
                }
            }
            "walkway" => assert_follows(name, &walks[0], &centre, 0.05),
            "crosswalk" => {
                let ring = &crosswalks[0];
                assert_eq!(ring.first(), ring.last(), "closed outline");
                for corner in points(&ll["left"]).iter().chain(&points(&ll["right"])) {
                    assert!(
                        ring.iter().any(|p| d2(*p, *corner) < 0.01),
                        "crosswalk corner {corner:?} not on the outline"
                    );
                }
                assert!(ring.windows(2).all(|w| d2(w[0], w[1]) <= 1.0 + 1e-9));
            }
            other => panic!("unexpected subtype {other}"),
        }
    }
    assert_eq!(k, driving.len());
    // Each drawn way once (the shared centre line, both curbs), in either direction;
    // the junction's virtual bounds not at all.
    road_bounds.sort_by_key(|(w, _)| *w);
    road_bounds.dedup_by_key(|(w, _)| *w);
    assert_eq!(road_bounds.len(), bounds.len());
    for (way, want) in &road_bounds {
        let rev: Vec<P> = want.iter().rev().copied().collect();
        let found = bounds.iter().any(|got| {
            let w = if d2(got[0], want[0]) < 0.05 {
                want
            } else {
                &rev
            };
            d2(got[0], w[0]) < 0.05 && got.iter().all(|p| nearest(*p, w).0 < 0.05)
        });
        assert!(found, "way {way:?} is not among the boundaries");
    }
}
