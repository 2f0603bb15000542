//! Lanelet2 maps (OSM XML, as Autoware ships them) into the vector map the model takes.
//!
//! # What is read
//!
//! - `node`s with Autoware's local coordinates: the tags `local_x`, `local_y` (m, in
//!   the map's local frame, which Autoware's `map` frame is) and `ele` (m, 0 when
//!   absent). `lat`/`lon` are not projected: a Lanelet2 file does not store the
//!   projection origin its local frame is relative to, so a node without local
//!   coordinates that a lane needs is an error naming the file and the node.
//! - `way`s (line strings): their `nd` references and their `type` tag (`virtual`
//!   bounds are not drawn as boundaries).
//! - `relation`s with `type=lanelet`: the `left` and `right` member ways, the optional
//!   `centerline` way and the `subtype` tag. Other relations (regulatory elements,
//!   multipolygons) and elements with `action=delete` are skipped.
//!
//! The OSM file stores each way in its own node order, whatever direction the
//! lanelets using it have (a centre line shared by two opposite lanes is inverted
//! for one of them). As Lanelet2, the reader puts the right bound in the left bound's
//! direction (the orientation whose ends are nearer), then turns both round if the
//! left bound is not on the left of travel (the outline left bound + reversed right
//! bound must run clockwise), so a lanelet's direction is the one its left/right
//! roles mean.
//!
//! # What comes out ([`Lanelet2Map::to_vector_map`])
//!
//! The simulator's map semantics (`v2xpnp_sim::VectorMap`), in its order, every
//! polyline resampled evenly at most [`MAP_POINT_SPACING_M`] apart (ends kept), so the
//! model sees the input it was trained on:
//!
//! | Lanelet2 | polyline |
//! |---|---|
//! | lanelet `road`, `highway`, `play_street`, `emergency_lane`, `bus_lane`, `exit`, no subtype | centreline, `LANE_DRIVING`, in the direction of travel |
//! | lanelet `road_shoulder` (Autoware) | centreline, `LANE_SHOULDER` |
//! | left/right ways of those lanelets, except `type=virtual` | `LANE_BOUNDARY`, once per way, in the way's order |
//! | lanelet `walkway`, `shared_walkway`, `pedestrian_lane` (Autoware), `stairs` | centreline, `LANE_SIDEWALK` |
//! | lanelet of another subtype (`bicycle_lane`, ...) | centreline, `LANE_UNKNOWN` |
//! | lanelet `crosswalk` | closed outline (left bound, end edge, right bound back, start edge), `LANE_CROSSWALK` |
//!
//! A lanelet's centreline is its `centerline` way when it has one, else computed as
//! Lanelet2 does in spirit: both bounds resampled to the same number of evenly spaced
//! points and averaged pairwise (Lanelet2's own algorithm differs in detail; on lanes
//! whose bounds are parallel or concentric both give the middle line).
//!
//! Not read: Autoware's `parking_lot` areas and `parking_space` lines (the simulator's
//! parking lanes have no Lanelet2 counterpart), regulatory elements, successors.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use quick_xml::events::{BytesStart, Event};
use quick_xml::{Reader, XmlVersion};
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::geometry_msgs::Point;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::v2xpnp_msgs::{Polyline, VectorMap};
use v2xpnp_sim::{LaneType, MAP_POINT_SPACING_M};

use crate::simbag::MAP_FRAME;

/// Why a Lanelet2 file cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum Lanelet2Error {
    /// The file cannot be read.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The XML is malformed.
    #[error("{}: line {line}: malformed XML: {reason}", path.display())]
    Xml {
        /// The file.
        path: PathBuf,
        /// Line of the error (1-based).
        line: usize,
        /// What the XML parser says.
        reason: String,
    },
    /// An element is wrong: a missing reference, a coordinate that is not a number, a
    /// lanelet without bounds.
    #[error("{}: {element}: {reason}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The element, e.g. `node 12`, `way 5`, `relation 7`.
        element: String,
        /// What is wrong.
        reason: String,
    },
}

/// `Result` of this module.
pub type Result<T, E = Lanelet2Error> = std::result::Result<T, E>;

/// A point in the map's local frame (m).
pub type P3 = [f64; 3];

/// What a lanelet becomes in the vector map (by its `subtype`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LaneletKind {
    /// A lane for vehicles: centreline `LANE_DRIVING` and its bounds.
    Driving,
    /// Autoware's `road_shoulder`: centreline `LANE_SHOULDER` and its bounds.
    Shoulder,
    /// A walkway: centreline `LANE_SIDEWALK`.
    Sidewalk,
    /// A crosswalk: closed outline `LANE_CROSSWALK`.
    Crosswalk,
    /// Another subtype: centreline `LANE_UNKNOWN`.
    Other,
}

impl LaneletKind {
    /// The kind of a lanelet `subtype` (empty: none given, a road).
    pub fn of_subtype(subtype: &str) -> Self {
        match subtype {
            "" | "road" | "highway" | "play_street" | "emergency_lane" | "bus_lane" | "exit" => {
                Self::Driving
            }
            "road_shoulder" => Self::Shoulder,
            "walkway" | "shared_walkway" | "pedestrian_lane" | "stairs" => Self::Sidewalk,
            "crosswalk" => Self::Crosswalk,
            _ => Self::Other,
        }
    }

    /// Whether the lanelet's bounds are boundaries of the map (lane markings, curbs).
    fn draws_bounds(self) -> bool {
        matches!(self, Self::Driving | Self::Shoulder)
    }
}

/// One bound (or centreline) of a lanelet, in the lanelet's direction.
#[derive(Debug, Clone, PartialEq)]
pub struct Bound {
    /// The way's id.
    pub way: i64,
    /// The way's `type` tag (`line_thin`, `road_border`, `virtual`, ...).
    pub way_type: String,
    /// Whether the lanelet runs against the way's node order.
    pub inverted: bool,
    /// Points in the lanelet's direction.
    pub points: Vec<P3>,
}

/// One lanelet relation.
#[derive(Debug, Clone, PartialEq)]
pub struct Lanelet {
    /// The relation's id.
    pub id: i64,
    /// Its `subtype` tag (empty when absent).
    pub subtype: String,
    /// The left bound.
    pub left: Bound,
    /// The right bound.
    pub right: Bound,
    /// The `centerline` member, if any.
    pub centerline: Option<Bound>,
}

impl Lanelet {
    /// What the lanelet becomes in the vector map.
    pub fn kind(&self) -> LaneletKind {
        LaneletKind::of_subtype(&self.subtype)
    }

    /// The centreline in the direction of travel: the `centerline` member, else the
    /// average of both bounds resampled to the same number of points.
    pub fn centerline_points(&self) -> Vec<P3> {
        if let Some(c) = &self.centerline {
            return c.points.clone();
        }
        let (l, r) = (&self.left.points, &self.right.points);
        let len = length(l).max(length(r));
        let n = ((len / MAP_POINT_SPACING_M).ceil() as usize).max(1);
        let (l, r) = (resample_n(l, n), resample_n(r, n));
        l.iter()
            .zip(&r)
            .map(|(a, b)| {
                [
                    0.5 * (a[0] + b[0]),
                    0.5 * (a[1] + b[1]),
                    0.5 * (a[2] + b[2]),
                ]
            })
            .collect()
    }

    /// The closed outline: left bound, end edge, right bound backwards, start edge
    /// (the last point equals the first), each side resampled on its own.
    pub fn outline_points(&self) -> Vec<P3> {
        let (l, r) = (&self.left.points, &self.right.points);
        let (Some(&l0), Some(&l1), Some(&r0), Some(&r1)) =
            (l.first(), l.last(), r.first(), r.last())
        else {
            return Vec::new();
        };
        let mut back = r.clone();
        back.reverse();
        let mut out: Vec<P3> = Vec::new();
        for side in [l.clone(), vec![l1, r1], back, vec![r0, l0]] {
            let skip = usize::from(!out.is_empty());
            out.extend(resample(&side, MAP_POINT_SPACING_M).into_iter().skip(skip));
        }
        out
    }
}

/// The lanelets of a Lanelet2 file, sorted by id.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Lanelet2Map {
    /// Every `type=lanelet` relation.
    pub lanelets: Vec<Lanelet>,
    /// Other relations skipped (regulatory elements, areas, ...).
    pub skipped_relations: usize,
}

/// Reads a Lanelet2 `.osm` file.
///
/// # Errors
///
/// [`Lanelet2Error`] naming the file, and the element where one is wrong.
pub fn read(path: &Path) -> Result<Lanelet2Map> {
    let text = std::fs::read_to_string(path).map_err(|source| Lanelet2Error::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&text, path)
}

/// Reads a Lanelet2 `.osm` file into the vector map message (`map_id` in it, stamp 0,
/// frame `map`).
///
/// # Errors
///
/// As [`read`].
pub fn import(path: &Path, map_id: &str) -> Result<VectorMap> {
    Ok(read(path)?.to_vector_map(map_id))
}

/// A `way` as stored.
#[derive(Debug, Default)]
struct RawWay {
    nodes: Vec<i64>,
    way_type: String,
}

/// A `relation` as stored.
#[derive(Debug, Default)]
struct RawRelation {
    /// (member type, role, ref).
    members: Vec<(String, String, i64)>,
    tags: BTreeMap<String, String>,
}

/// The element being read.
#[derive(Debug)]
enum Open {
    Node {
        id: i64,
        tags: BTreeMap<String, String>,
    },
    Way {
        id: i64,
        way: RawWay,
    },
    Relation {
        id: i64,
        rel: RawRelation,
    },
    Deleted,
}

/// Everything of the file the lanelets need.
#[derive(Debug, Default)]
struct Raw {
    /// Local coordinates, or `None` for a node without them.
    nodes: BTreeMap<i64, Option<P3>>,
    ways: BTreeMap<i64, RawWay>,
    relations: BTreeMap<i64, RawRelation>,
}

/// Parses the text of a Lanelet2 `.osm` file (`path` names it in errors).
///
/// # Errors
///
/// As [`read`].
pub fn parse(text: &str, path: &Path) -> Result<Lanelet2Map> {
    let raw = parse_raw(text, path)?;
    let invalid = |element: String, reason: String| Lanelet2Error::Invalid {
        path: path.to_path_buf(),
        element,
        reason,
    };
    let mut map = Lanelet2Map::default();
    for (&id, rel) in &raw.relations {
        if rel.tags.get("type").map(String::as_str) != Some("lanelet") {
            map.skipped_relations += 1;
            continue;
        }
        let element = format!("relation {id} (lanelet)");
        let member = |role: &str| -> Result<Option<Bound>> {
            let mut found = rel.members.iter().filter(|(_, r, _)| r == role);
            let Some((kind, _, way)) = found.next() else {
                return Ok(None);
            };
            if found.next().is_some() {
                return Err(invalid(
                    element.clone(),
                    format!("more than one `{role}` member"),
                ));
            }
            if kind != "way" {
                return Err(invalid(
                    element.clone(),
                    format!("its `{role}` member {way} is a {kind}, not a way"),
                ));
            }
            let w = raw.ways.get(way).ok_or_else(|| {
                invalid(
                    element.clone(),
                    format!("its `{role}` member references way {way}, which the file lacks"),
                )
            })?;
            let mut points = Vec::with_capacity(w.nodes.len());
            for n in &w.nodes {
                match raw.nodes.get(n) {
                    None => {
                        return Err(invalid(
                            format!("way {way}"),
                            format!("references node {n}, which the file lacks"),
                        ))
                    }
                    Some(None) => {
                        return Err(invalid(
                            format!("node {n}"),
                            format!(
                                "(in way {way}) has no `local_x`/`local_y` tags: only Autoware's \
                                 local coordinates are read (lat/lon would need the map's \
                                 projection origin, which a Lanelet2 file does not store)"
                            ),
                        ))
                    }
                    Some(Some(p)) => points.push(*p),
                }
            }
            if points.len() < 2 {
                return Err(invalid(
                    format!("way {way}"),
                    format!(
                        "the `{role}` of lanelet {id} has {} point(s), needs 2",
                        points.len()
                    ),
                ));
            }
            Ok(Some(Bound {
                way: *way,
                way_type: w.way_type.clone(),
                inverted: false,
                points,
            }))
        };
        let need = |role: &str| -> Result<Bound> {
            member(role)?
                .ok_or_else(|| invalid(element.clone(), format!("has no `{role}` member way")))
        };
        let (mut left, mut right) = (need("left")?, need("right")?);
        let mut centerline = member("centerline")?;
        orient(&mut left, &mut right);
        if let Some(c) = &mut centerline {
            // The centreline runs from the start of the bounds to their end.
            let (s, e) = (
                mid(&left.points, &right.points, true),
                mid(&left.points, &right.points, false),
            );
            if ends_distance(&c.points, s, e, false) > ends_distance(&c.points, s, e, true) {
                c.invert();
            }
        }
        map.lanelets.push(Lanelet {
            id,
            subtype: rel.tags.get("subtype").cloned().unwrap_or_default(),
            left,
            right,
            centerline,
        });
    }
    Ok(map)
}

impl Bound {
    fn invert(&mut self) {
        self.points.reverse();
        self.inverted = !self.inverted;
    }
}

/// Midpoint of the bounds' starts (or ends).
fn mid(l: &[P3], r: &[P3], start: bool) -> [f64; 2] {
    let pick = |p: &[P3]| if start { p[0] } else { p[p.len() - 1] };
    let (a, b) = (pick(l), pick(r));
    [0.5 * (a[0] + b[0]), 0.5 * (a[1] + b[1])]
}

/// Distance of a line's ends to `s` and `e`: as is (`reversed` false) or reversed.
fn ends_distance(p: &[P3], s: [f64; 2], e: [f64; 2], reversed: bool) -> f64 {
    let (a, b) = (p[0], p[p.len() - 1]);
    let (a, b) = if reversed { (b, a) } else { (a, b) };
    dist2(a, s) + dist2(b, e)
}

fn dist2(a: P3, b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Puts the right bound in the left's direction, then both in the direction of travel.
fn orient(left: &mut Bound, right: &mut Bound) {
    let (l, r) = (&left.points, &right.points);
    let (l0, l1) = (l[0], l[l.len() - 1]);
    let (r0, r1) = (r[0], r[r.len() - 1]);
    let d = |a: P3, b: P3| dist2(a, [b[0], b[1]]);
    if d(l0, r1) + d(l1, r0) < d(l0, r0) + d(l1, r1) {
        right.invert();
    }
    // Outline left forwards, right backwards: clockwise (negative area) when the left
    // bound is on the left of travel.
    let ring: Vec<&P3> = left
        .points
        .iter()
        .chain(right.points.iter().rev())
        .collect();
    let area2: f64 = (0..ring.len())
        .map(|i| {
            let (a, b) = (ring[i], ring[(i + 1) % ring.len()]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum();
    if area2 > 0.0 {
        left.invert();
        right.invert();
    }
}

/// The nodes, ways and relations of the file.
fn parse_raw(text: &str, path: &Path) -> Result<Raw> {
    let mut reader = Reader::from_str(text);
    let line_at = |pos: u64| {
        let pos = usize::try_from(pos).unwrap_or(usize::MAX).min(text.len());
        text.as_bytes()[..pos]
            .iter()
            .filter(|&&b| b == b'\n')
            .count()
            + 1
    };
    let xml_err = |pos: u64, reason: String| Lanelet2Error::Xml {
        path: path.to_path_buf(),
        line: line_at(pos),
        reason,
    };
    let invalid = |element: String, reason: String| Lanelet2Error::Invalid {
        path: path.to_path_buf(),
        element,
        reason,
    };
    let mut raw = Raw::default();
    let mut open: Option<Open> = None;
    let mut saw_osm = false;
    loop {
        let pos = reader.buffer_position();
        let event = reader
            .read_event()
            .map_err(|e| xml_err(reader.error_position(), e.to_string()))?;
        let (e, empty) = match &event {
            Event::Start(e) => (e, false),
            Event::Empty(e) => (e, true),
            Event::End(e) => {
                let qname = e.name();
                let name: &str = qname.as_ref();
                if matches!(name, "node" | "way" | "relation") {
                    if let Some(o) = open.take() {
                        close(&mut raw, o, path)?;
                    }
                }
                continue;
            }
            Event::Eof => break,
            _ => continue,
        };
        let attrs = attributes(e).map_err(|r| xml_err(pos, r))?;
        let get = |k: &str| attrs.get(k).map(String::as_str);
        let qname = e.name();
        let name: &str = qname.as_ref();
        match name {
            "osm" => saw_osm = true,
            "node" | "way" | "relation" => {
                let what = name.to_owned();
                let id = get("id").ok_or_else(|| {
                    invalid(
                        format!("{what} at line {}", line_at(pos)),
                        "has no `id`".into(),
                    )
                })?;
                let id: i64 = id.trim().parse().map_err(|_| {
                    invalid(
                        format!("{what} at line {}", line_at(pos)),
                        format!("`id` {id:?} is not an integer"),
                    )
                })?;
                let o = if get("action") == Some("delete") {
                    Open::Deleted
                } else {
                    match name {
                        "node" => Open::Node {
                            id,
                            tags: BTreeMap::new(),
                        },
                        "way" => Open::Way {
                            id,
                            way: RawWay::default(),
                        },
                        _ => Open::Relation {
                            id,
                            rel: RawRelation::default(),
                        },
                    }
                };
                if empty {
                    close(&mut raw, o, path)?;
                } else {
                    open = Some(o);
                }
            }
            "tag" => {
                let (Some(k), Some(v)) = (get("k"), get("v")) else {
                    continue;
                };
                match &mut open {
                    Some(Open::Node { tags, .. }) => {
                        tags.insert(k.to_owned(), v.to_owned());
                    }
                    Some(Open::Way { way, .. }) if k == "type" => {
                        way.way_type = v.to_owned();
                    }
                    Some(Open::Relation { rel, .. }) => {
                        rel.tags.insert(k.to_owned(), v.to_owned());
                    }
                    _ => {}
                }
            }
            "nd" => {
                if let Some(Open::Way { id, way }) = &mut open {
                    let r = get("ref").unwrap_or_default();
                    let n = r.trim().parse().map_err(|_| {
                        invalid(
                            format!("way {id}"),
                            format!("`nd ref` {r:?} is not an integer"),
                        )
                    })?;
                    way.nodes.push(n);
                }
            }
            "member" => {
                if let Some(Open::Relation { id, rel }) = &mut open {
                    let r = get("ref").unwrap_or_default();
                    let n = r.trim().parse().map_err(|_| {
                        invalid(
                            format!("relation {id}"),
                            format!("`member ref` {r:?} is not an integer"),
                        )
                    })?;
                    rel.members.push((
                        get("type").unwrap_or_default().to_owned(),
                        get("role").unwrap_or_default().to_owned(),
                        n,
                    ));
                }
            }
            _ => {}
        }
    }
    if !saw_osm {
        return Err(invalid(
            "the file".into(),
            "has no `osm` element: not an OSM XML (Lanelet2) map".into(),
        ));
    }
    Ok(raw)
}

/// The attributes of an element, unescaped.
fn attributes(e: &BytesStart<'_>) -> std::result::Result<BTreeMap<String, String>, String> {
    let mut out = BTreeMap::new();
    for a in e.attributes() {
        let a = a.map_err(|e| e.to_string())?;
        let v = a
            .normalized_value(XmlVersion::Implicit1_0)
            .map_err(|e| e.to_string())?;
        out.insert(AsRef::<str>::as_ref(&a.key).to_owned(), v.into_owned());
    }
    Ok(out)
}

/// Stores a finished element.
fn close(raw: &mut Raw, o: Open, path: &Path) -> Result<()> {
    match o {
        Open::Node { id, tags } => {
            let num = |k: &str| -> Result<Option<f64>> {
                let Some(v) = tags.get(k) else {
                    return Ok(None);
                };
                match v.trim().parse::<f64>() {
                    Ok(x) if x.is_finite() => Ok(Some(x)),
                    _ => Err(Lanelet2Error::Invalid {
                        path: path.to_path_buf(),
                        element: format!("node {id}"),
                        reason: format!("tag `{k}` {v:?} is not a finite number"),
                    }),
                }
            };
            let (x, y, z) = (num("local_x")?, num("local_y")?, num("ele")?);
            let p = match (x, y) {
                (Some(x), Some(y)) => Some([x, y, z.unwrap_or(0.0)]),
                _ => None,
            };
            raw.nodes.insert(id, p);
        }
        Open::Way { id, way } => {
            raw.ways.insert(id, way);
        }
        Open::Relation { id, rel } => {
            raw.relations.insert(id, rel);
        }
        Open::Deleted => {}
    }
    Ok(())
}

impl Lanelet2Map {
    /// The vector map message: the simulator's lane types and order (driving
    /// centrelines, shoulders, boundaries, sidewalks, other centrelines, crosswalks),
    /// ids 0..n, points at most [`MAP_POINT_SPACING_M`] apart; stamp 0, frame `map`.
    pub fn to_vector_map(&self, map_id: &str) -> VectorMap {
        let mut lines: Vec<(LaneType, Vec<P3>)> = Vec::new();
        let of = |k: LaneletKind| self.lanelets.iter().filter(move |l| l.kind() == k);
        let centre = |l: &Lanelet| resample(&l.centerline_points(), MAP_POINT_SPACING_M);
        lines.extend(of(LaneletKind::Driving).map(|l| (LaneType::Driving, centre(l))));
        lines.extend(of(LaneletKind::Shoulder).map(|l| (LaneType::Shoulder, centre(l))));
        let mut drawn = HashSet::new();
        for l in self.lanelets.iter().filter(|l| l.kind().draws_bounds()) {
            for b in [&l.left, &l.right] {
                if b.way_type != "virtual" && drawn.insert(b.way) {
                    let mut pts = b.points.clone();
                    if b.inverted {
                        pts.reverse();
                    }
                    lines.push((LaneType::Boundary, resample(&pts, MAP_POINT_SPACING_M)));
                }
            }
        }
        lines.extend(of(LaneletKind::Sidewalk).map(|l| (LaneType::Sidewalk, centre(l))));
        lines.extend(of(LaneletKind::Other).map(|l| (LaneType::Unknown, centre(l))));
        lines.extend(of(LaneletKind::Crosswalk).map(|l| (LaneType::Crosswalk, l.outline_points())));
        VectorMap {
            header: Header::new(Time { sec: 0, nanosec: 0 }, MAP_FRAME),
            map_id: map_id.to_owned(),
            polylines: lines
                .into_iter()
                .enumerate()
                .map(|(i, (t, pts))| Polyline {
                    id: i as u32,
                    lane_type: t.code(),
                    points: pts.into_iter().map(|[x, y, z]| Point { x, y, z }).collect(),
                })
                .collect(),
        }
    }
}

/// Planar length of a line.
fn length(p: &[P3]) -> f64 {
    p.windows(2)
        .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
        .sum()
}

/// Points every `step` metres along the line (planar arc length), ends included,
/// evenly spaced: as the simulator's map.
pub fn resample(p: &[P3], step: f64) -> Vec<P3> {
    let n = ((length(p) / step).ceil() as usize).max(1);
    resample_n(p, n)
}

/// `n + 1` points evenly spaced along the line (planar arc length), ends included;
/// z interpolated. A line of zero length gives its first point `n + 1` times.
pub fn resample_n(p: &[P3], n: usize) -> Vec<P3> {
    let Some(&first) = p.first() else {
        return Vec::new();
    };
    let total = length(p);
    if total <= 0.0 || p.len() < 2 {
        return vec![first; n + 1];
    }
    let mut out = Vec::with_capacity(n + 1);
    let (mut seg, mut seg_start) = (0usize, 0.0f64);
    for k in 0..=n {
        let s = total * k as f64 / n as f64;
        loop {
            let (a, b) = (p[seg], p[seg + 1]);
            let len = (b[0] - a[0]).hypot(b[1] - a[1]);
            if s <= seg_start + len || seg + 2 >= p.len() {
                let t = if len > 0.0 {
                    ((s - seg_start) / len).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                out.push([
                    a[0] + t * (b[0] - a[0]),
                    a[1] + t * (b[1] - a[1]),
                    a[2] + t * (b[2] - a[2]),
                ]);
                break;
            }
            seg_start += len;
            seg += 1;
        }
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn osm(nodes: &str, ways: &str, relations: &str) -> String {
        format!(
            "<?xml version=\"1.0\"?>\n<osm version=\"0.6\" generator=\"test\">\n{nodes}{ways}{relations}</osm>\n"
        )
    }

    fn node(id: i64, x: f64, y: f64) -> String {
        format!(
            "  <node id=\"{id}\" lat=\"0\" lon=\"0\">\n    <tag k=\"ele\" v=\"1.5\"/>\n    \
             <tag k=\"local_x\" v=\"{x}\"/>\n    <tag k=\"local_y\" v=\"{y}\"/>\n  </node>\n"
        )
    }

    fn way(id: i64, nodes: &[i64], ty: &str) -> String {
        let nds: String = nodes
            .iter()
            .map(|n| format!("    <nd ref=\"{n}\"/>\n"))
            .collect();
        format!("  <way id=\"{id}\">\n{nds}    <tag k=\"type\" v=\"{ty}\"/>\n  </way>\n")
    }

    fn lanelet(id: i64, left: i64, right: i64, subtype: &str) -> String {
        format!(
            "  <relation id=\"{id}\">\n    <member type=\"way\" role=\"left\" ref=\"{left}\"/>\n    \
             <member type=\"way\" role=\"right\" ref=\"{right}\"/>\n    \
             <tag k=\"type\" v=\"lanelet\"/>\n    <tag k=\"subtype\" v=\"{subtype}\"/>\n  </relation>\n"
        )
    }

    /// A 10 m two-way road along +x: eastbound y in [-3, 0], westbound y in [0, 3],
    /// every way stored west to east; a crosswalk; a regulatory element.
    fn road() -> String {
        let nodes: String = [
            (1, 0.0, -3.0),
            (2, 10.0, -3.0),
            (3, 0.0, 0.0),
            (4, 10.0, 0.0),
            (5, 0.0, 3.0),
            (6, 10.0, 3.0),
        ]
        .iter()
        .map(|&(i, x, y)| node(i, x, y))
        .collect();
        let ways = way(10, &[1, 2], "road_border")
            + &way(11, &[3, 4], "line_thin")
            + &way(12, &[5, 6], "road_border");
        let rels = lanelet(100, 11, 10, "road")
            + &lanelet(101, 11, 12, "road")
            + &lanelet(102, 10, 12, "crosswalk")
            + "  <relation id=\"200\">\n    <tag k=\"type\" v=\"regulatory_element\"/>\n  </relation>\n";
        osm(&nodes, &ways, &rels)
    }

    fn err(text: &str) -> String {
        parse(text, Path::new("bad.osm")).unwrap_err().to_string()
    }

    #[test]
    fn reads_a_two_way_road() {
        let map = parse(&road(), Path::new("road.osm")).unwrap();
        assert_eq!(map.lanelets.len(), 3);
        assert_eq!(map.skipped_relations, 1);
        let east = &map.lanelets[0];
        assert_eq!((east.left.points[0][0], east.left.inverted), (0.0, false));
        // The westbound lanelet runs against the ways' order: both bounds inverted.
        let west = &map.lanelets[1];
        assert!(west.left.inverted && west.right.inverted);
        assert_eq!(west.left.points[0], [10.0, 0.0, 1.5]);
        let c = west.centerline_points();
        assert_eq!(c.first(), Some(&[10.0, 1.5, 1.5]));
        assert_eq!(c.last(), Some(&[0.0, 1.5, 1.5]));
        assert_eq!(c.len(), 11);

        let vm = map.to_vector_map("road");
        assert_eq!(vm.map_id, "road");
        assert_eq!(vm.header.frame_id, "map");
        let types: Vec<u8> = vm.polylines.iter().map(|p| p.lane_type).collect();
        assert_eq!(
            types,
            [
                Polyline::LANE_DRIVING,
                Polyline::LANE_DRIVING,
                Polyline::LANE_BOUNDARY,
                Polyline::LANE_BOUNDARY,
                Polyline::LANE_BOUNDARY,
                Polyline::LANE_CROSSWALK
            ]
        );
        assert!(vm
            .polylines
            .iter()
            .enumerate()
            .all(|(i, p)| p.id == i as u32));
        // East centreline at y = -1.5 from x 0 to 10, 1 m apart.
        let e = &vm.polylines[0].points;
        assert_eq!(e.len(), 11);
        assert!(e
            .iter()
            .enumerate()
            .all(|(k, p)| (p.x - k as f64).abs() < 1e-9
                && (p.y + 1.5).abs() < 1e-9
                && (p.z - 1.5).abs() < 1e-9));
        // Boundaries keep the way's own order; the shared centre line comes once.
        assert_eq!(vm.polylines[2].points[0].y, 0.0);
        assert_eq!(vm.polylines[2].points[0].x, 0.0);
        // The crosswalk outline is closed.
        let cw = &vm.polylines[5].points;
        assert_eq!(cw.first(), cw.last());
        assert!(cw
            .windows(2)
            .all(|w| (w[1].x - w[0].x).hypot(w[1].y - w[0].y) <= 1.0 + 1e-9));
    }

    #[test]
    fn an_explicit_centerline_is_used_in_the_direction_of_travel() {
        let text = road()
            .replace(
                "<member type=\"way\" role=\"right\" ref=\"12\"/>",
                "<member type=\"way\" role=\"right\" ref=\"12\"/><member type=\"way\" \
             role=\"centerline\" ref=\"13\"/>",
            )
            .replace(
                "</osm>",
                &(node(7, 0.0, 1.0)
                    + &node(8, 10.0, 1.0)
                    + &way(13, &[7, 8], "centerline")
                    + "</osm>"),
            );
        let map = parse(&text, Path::new("c.osm")).unwrap();
        let c = map.lanelets[1].centerline_points();
        assert_eq!(c, [[10.0, 1.0, 1.5], [0.0, 1.0, 1.5]]);
    }

    #[test]
    fn missing_references_name_the_file_and_element() {
        let e = err(&road().replace("ref=\"12\"/>", "ref=\"99\"/>"));
        assert!(
            e.contains("bad.osm: relation 101 (lanelet)") && e.contains("way 99"),
            "{e}"
        );
        let e = err(&road().replace("<nd ref=\"6\"/>", "<nd ref=\"66\"/>"));
        assert!(e.contains("bad.osm: way 12: references node 66"), "{e}");
        let e = err(&road().replace("<member type=\"way\" role=\"left\" ref=\"10\"/>", ""));
        assert!(
            e.contains("relation 102 (lanelet): has no `left` member way"),
            "{e}"
        );
    }

    #[test]
    fn bad_numbers_and_missing_local_coordinates_are_errors() {
        let e = err(&road().replace("v=\"10\"/>", "v=\"ten\"/>"));
        assert!(
            e.contains("bad.osm: node 2: tag `local_x` \"ten\" is not a finite number"),
            "{e}"
        );
        let e = err(&road().replace("<tag k=\"local_y\" v=\"3\"/>", ""));
        assert!(
            e.contains("bad.osm: node 5: (in way 12) has no `local_x`/`local_y`"),
            "{e}"
        );
        let e = err(&road().replace("<node id=\"4\"", "<node id=\"four\""));
        assert!(e.contains("`id` \"four\" is not an integer"), "{e}");
    }

    #[test]
    fn malformed_xml_and_other_files_are_errors() {
        let e = err(&road().replace("</way>", "</wya>"));
        assert!(
            e.starts_with("bad.osm: line ") && e.contains("malformed XML"),
            "{e}"
        );
        let e = err("<html></html>");
        assert!(e.contains("no `osm` element"), "{e}");
        let e = read(Path::new("/nonexistent/x.osm"))
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("/nonexistent/x.osm: cannot read"), "{e}");
    }

    #[test]
    fn resampling_keeps_the_ends_and_spacing() {
        let p = [[0.0, 0.0, 0.0], [2.5, 0.0, 1.0], [2.5, 2.5, 2.0]];
        let r = resample(&p, 1.0);
        assert_eq!(r.len(), 6);
        assert_eq!(r[0], p[0]);
        assert_eq!(r[5], p[2]);
        assert!((r[1][0] - 1.0).abs() < 1e-12 && (r[1][2] - 0.4).abs() < 1e-12);
        assert_eq!(resample_n(&[[1.0, 1.0, 0.0]], 2).len(), 3);
    }
}
