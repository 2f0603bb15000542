"""Builds a small Lanelet2 map with the official lanelet2 bindings and writes it the way
Autoware's maps are: OSM XML through lanelet2.io.write with a UTM projector around an
origin, every point carrying its local coordinates as `local_x` / `local_y` tags and
its height as `ele`.

    python lanelet2_map.py OUT.osm OUT.json

The map: a two-way road along +x (eastbound and westbound lanes of 3.5 m sharing a
dashed centre line; the westbound lanelet uses the centre line inverted and carries an
explicit centerline), a junction after it (a straight lanelet and a right turn, both
with virtual bounds), a crosswalk across the road and a walkway beside it. OUT.json
holds what lanelet2 itself makes of each lanelet (subtype, its bounds in the lanelet's
direction, its centerline as lanelet2 computes or stores it), read back from OUT.osm
with lanelet2.io.load, for the Rust test (tests/tests/lanelet2_import.rs) to compare
the importer's lanes with.
"""

import json
import math
import sys

import lanelet2
from lanelet2.core import AttributeMap, Lanelet, LaneletMap, LineString3d, Point3d, getId
from lanelet2.io import Origin
from lanelet2.projection import UtmProjector

# Autoware's sample maps sit around here (any origin works: the importer reads the
# local coordinates).
ORIGIN = Origin(35.6812, 139.7671)
W = 3.5  # lane width (m)


def ele(x):
    """A gentle slope, so heights are tested too."""
    return 10.0 + 0.01 * x


def point(x, y):
    return Point3d(
        getId(),
        x,
        y,
        ele(x),
        AttributeMap({"local_x": f"{x:.4f}", "local_y": f"{y:.4f}"}),
    )


def line(points, kind, subtype=None):
    attrs = {"type": kind}
    if subtype:
        attrs["subtype"] = subtype
    return LineString3d(getId(), points, AttributeMap(attrs))


def straight(x0, x1, y, n):
    return [point(x0 + (x1 - x0) * k / n, y) for k in range(n + 1)]


def arc(cx, cy, r, a0, a1, n):
    return [
        point(cx + r * math.cos(a0 + (a1 - a0) * k / n), cy + r * math.sin(a0 + (a1 - a0) * k / n))
        for k in range(n + 1)
    ]


def lanelet(left, right, subtype):
    return Lanelet(
        getId(),
        left,
        right,
        AttributeMap(
            {"type": "lanelet", "subtype": subtype, "location": "urban", "one_way": "yes"}
        ),
    )


def build():
    m = LaneletMap()
    # The road, x 0..60, stored west to east.
    south = line(straight(0, 60, -W, 6), "road_border")
    centre = line(straight(0, 60, 0, 12), "line_thin", "dashed")
    north = line(straight(0, 60, W, 3), "road_border")
    east = lanelet(centre, south, "road")
    west = lanelet(centre.invert(), north.invert(), "road")
    # An explicit centerline on the westbound lane (Lanelet2's `centerline` role).
    west.centerline = line(straight(60, 0, W / 2, 4), "centerline")
    # The junction: straight on (x 60..80) and a right turn, virtual bounds. The turn
    # starts where the eastbound lane ends, heading +x, and turns to -y around
    # (60, -W - 5): left (outer) radius 5 + W, right (inner) radius 5.
    j_left = line([east.leftBound[-1], point(70, 0), point(80, 0)], "virtual")
    j_right = line([east.rightBound[-1], point(70, -W), point(80, -W)], "virtual")
    straight_on = lanelet(j_left, j_right, "road")
    c = (60.0, -W - 5.0)
    t_left = line(arc(c[0], c[1], 5.0 + W, math.pi / 2, 0.0, 12), "virtual")
    t_right = line(arc(c[0], c[1], 5.0, math.pi / 2, 0.0, 8), "virtual")
    turn = lanelet(t_left, t_right, "road")
    # A crosswalk across the road at x 50..53 (south to north) and a walkway south of it.
    # Walking north, the crosswalk's left bound is its west edge.
    cw = lanelet(
        line([point(50, -W), point(50, W)], "line_thin", "dashed"),
        line([point(53, -W), point(53, W)], "line_thin", "dashed"),
        "crosswalk",
    )
    # Walking east, the walkway's left bound is the road's south border (shared).
    walk = lanelet(south, line(straight(0, 60, -W - 2.0, 2), "line_thin", "solid"), "walkway")
    for ll in (east, west, straight_on, turn, cw, walk):
        m.add(ll)
    return m, {"east": east, "west": west, "straight": straight_on, "turn": turn, "crosswalk": cw, "walkway": walk}


def xyz(ls):
    return [[p.x, p.y, p.z] for p in ls]


def main():
    out_osm, out_json = sys.argv[1], sys.argv[2]
    m, names = build()
    projector = UtmProjector(ORIGIN)
    lanelet2.io.write(out_osm, m, projector)
    # What lanelet2 reads back from its own file (local frame of the projector).
    loaded = lanelet2.io.load(out_osm, projector)
    ids = {ll.id: name for name, ll in names.items()}
    lanes = []
    for ll in sorted(loaded.laneletLayer, key=lambda ll: ll.id):
        lanes.append(
            {
                "id": ll.id,
                "name": ids[ll.id],
                "subtype": ll.attributes["subtype"],
                "left_way": ll.leftBound.id,
                "right_way": ll.rightBound.id,
                "left_type": ll.leftBound.attributes["type"],
                "right_type": ll.rightBound.attributes["type"],
                "left": xyz(ll.leftBound),
                "right": xyz(ll.rightBound),
                "centerline": xyz(ll.centerline),
            }
        )
    with open(out_json, "w") as f:
        json.dump({"lanelet2_version": "1.2.3", "lanelets": lanes}, f, indent=1)


if __name__ == "__main__":
    main()
