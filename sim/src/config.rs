//! Scenario configuration (serde, `deny_unknown_fields`) and the named presets.
//!
//! Conventions: lengths in metres, times in seconds, angles in degrees where the name
//! says `_deg`; positions in the `map` frame (x east, y north, z up).
//!
//! Arm and corner indices depend on the layout (see [`Layout`]): arms are numbered
//! counter-clockwise from east, and corner `i` lies between arm `i` and arm `i + 1`.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use v2xpnp_vocab::AgentType;

use crate::terrain::TerrainConfig;
use crate::SimError;

/// Frame (and LiDAR rotation) rate of every scenario.
pub const FRAME_RATE_HZ: f64 = 10.0;
/// Time between frames in nanoseconds.
pub const FRAME_PERIOD_NS: u64 = 100_000_000;
/// Default stamp of frame 0: 1_700_000_000 s after the Unix epoch (2023-11-14 22:13:20 UTC),
/// so bags carry realistic absolute times.
pub const DEFAULT_START_STAMP_NS: u64 = 1_700_000_000_000_000_000;

/// Everything that determines a scenario. The same config gives bit-identical output.
///
/// Fields missing from a YAML/JSON document take the `vc` preset's values; unknown
/// fields are errors that name the key.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioConfig {
    /// Seed of every random choice (traffic, parking, buildings, noise).
    pub seed: u64,
    /// Length of the recorded scenario in seconds; frames come at 10 Hz.
    pub duration_secs: f64,
    /// Stamp of frame 0, nanoseconds since the Unix epoch.
    pub start_stamp_ns: u64,
    /// Name of the ego agent (one of `agents`).
    pub ego: String,
    /// Roads, terrain and buildings.
    pub world: WorldConfig,
    /// Moving and parked traffic.
    pub traffic: TrafficConfig,
    /// CAVs and RSUs carrying a LiDAR.
    pub agents: Vec<AgentConfig>,
    /// LiDAR on every CAV.
    pub cav_lidar: LidarConfig,
    /// LiDAR on every RSU.
    pub rsu_lidar: LidarConfig,
    /// Noise of the estimated poses.
    pub localization: LocalizationConfig,
    /// An agent sees an object when at least this many of its points hit the object.
    pub min_points_seen: u32,
    /// Futures are simulated this far past the last frame (s), so every frame has a
    /// full prediction horizon (3 s at 2 Hz in the paper).
    pub future_horizon_secs: f64,
}

/// Road layout kinds of the dataset.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// Four-arm signalized crossroads; arms 0 east, 1 north, 2 west, 3 south; two
    /// lanes per direction, parking lanes on both sides.
    Crossroads,
    /// Arms 0 east, 1 north, 2 west: an arterial (two lanes per direction, parking)
    /// with a side street to the north (one lane per direction, parking).
    TJunction,
    /// Single-lane roundabout (ring radius 18 m) with four single-lane arms (0 east,
    /// 1 north, 2 west, 3 south) with shoulders.
    Roundabout,
    /// Straight arterial corridor, arms 0 east and 1 west, two lanes per direction,
    /// shoulders, and a mid-block crosswalk at x = 0.
    Corridor,
}

impl Layout {
    /// Number of arms (and of corners).
    pub fn arm_count(self) -> usize {
        match self {
            Layout::Crossroads | Layout::Roundabout => 4,
            Layout::TJunction => 3,
            Layout::Corridor => 2,
        }
    }
}

/// World geometry.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldConfig {
    /// Road layout around the origin of `map`.
    pub layout: Layout,
    /// Length of each arm from the centre (m).
    pub arm_length_m: f64,
    /// Terrain height field (roads follow it).
    pub terrain: TerrainConfig,
    /// Buildings along the arms (occluders).
    pub buildings: BuildingConfig,
}

/// Buildings: boxes in rows along each side of each arm, set back from the sidewalk.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BuildingConfig {
    /// Whether to place buildings at all.
    pub enabled: bool,
    /// Height range above the highest ground under the footprint (m).
    pub height_m: [f64; 2],
    /// Frontage (along the arm) range (m).
    pub frontage_m: [f64; 2],
    /// Depth (away from the road) range (m).
    pub depth_m: [f64; 2],
    /// Setback range from the outer edge of the sidewalk (m).
    pub setback_m: [f64; 2],
    /// Gap range between neighbouring buildings (m).
    pub gap_m: [f64; 2],
    /// Probability that a lot stays empty.
    pub vacancy_probability: f64,
    /// Buildings are placed up to this distance from the centre along each arm (m).
    pub max_distance_m: f64,
}

/// Traffic density and behaviour.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrafficConfig {
    /// Traffic runs this long before frame 0 so queues and flows are established (s).
    pub warmup_secs: f64,
    /// Mean spacing of the vehicles placed on every driving lane at the start (m).
    pub vehicle_spacing_m: f64,
    /// Mean time between vehicles entering at the far end of each inbound lane (s).
    pub vehicle_headway_secs: f64,
    /// Mean spacing of pedestrians placed on every sidewalk path at the start (m).
    pub pedestrian_spacing_m: f64,
    /// Mean time between pedestrians entering at the far end of each sidewalk (s).
    pub pedestrian_headway_secs: f64,
    /// Fraction of parking-lane length that is occupied by parked vehicles.
    pub parking_occupancy: f64,
    /// Fraction of shoulder length with a stopped vehicle.
    pub shoulder_occupancy: f64,
    /// Number of work zones (rows of road barriers on a parking lane or shoulder).
    pub work_zones: u32,
    /// Number of parked bicycles and scooters on sidewalks.
    pub parked_two_wheelers: u32,
    /// Traffic signals.
    pub signal: SignalConfig,
}

/// Fixed-time traffic signals. Crossroads and T-junctions run two vehicle phases (the
/// east-west arms, then the others) with the crosswalks parallel to the moving traffic
/// open; the corridor's mid-block crosswalk alternates a vehicle phase and a walk
/// phase. Roundabouts are never signalized (entries yield to the ring, pedestrians to
/// vehicles). Turning vehicles still yield to conflicting movements and pedestrians.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SignalConfig {
    /// Whether signals run at all (without them every junction is first come, first served).
    pub enabled: bool,
    /// Green time of each vehicle phase (s).
    pub green_secs: f64,
    /// Green time of the corridor's walk phase (s).
    pub walk_secs: f64,
    /// Amber after each green: no new entries (s).
    pub amber_secs: f64,
    /// All-red after each amber (s).
    pub all_red_secs: f64,
    /// Pedestrians start crossing only until this long before their green ends (s).
    pub pedestrian_clearance_secs: f64,
    /// Time into the cycle at frame 0 (s); the cycle starts with the east-west (for the
    /// corridor: the vehicle) green, and each phase lasts green + amber + all-red.
    pub offset_secs: f64,
}

impl Default for SignalConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            green_secs: 18.0,
            walk_secs: 12.0,
            amber_secs: 3.0,
            all_red_secs: 2.0,
            pedestrian_clearance_secs: 11.0,
            offset_secs: 10.0,
        }
    }
}

/// An agent: a CAV driving a route or an RSU on a pole.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// Name, also the TF prefix: `<name>/lidar`.
    pub name: String,
    /// V2X-Real id: >= 0 for CAVs, < 0 for RSUs.
    pub id: i32,
    /// Where and how it moves.
    pub placement: AgentPlacement,
}

impl AgentConfig {
    /// CAV or RSU, from the placement.
    pub fn kind(&self) -> AgentType {
        match self.placement {
            AgentPlacement::Cav { .. } => AgentType::Cav,
            AgentPlacement::Rsu { .. } => AgentType::Rsu,
        }
    }
}

/// Manoeuvre at the junction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Turn {
    /// Leave by the opposite arm.
    Straight,
    /// Leave by the arm to the left of the direction of travel.
    Left,
    /// Leave by the arm to the right.
    Right,
}

/// Placement of an agent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum AgentPlacement {
    /// A CAV that starts on an inbound lane and drives through the junction.
    Cav {
        /// Arm it starts on (driving towards the centre).
        arm: usize,
        /// Lane of that arm, 0 = innermost (next to the centre line).
        lane: usize,
        /// Distance of its front bumper to the stop line at frame 0 (m).
        distance_to_stop_line_m: f64,
        /// Manoeuvre at the junction.
        turn: Turn,
        /// Desired speed (m/s); it follows traffic like any car.
        desired_speed_mps: f64,
    },
    /// An RSU on a pole at a corner, facing the centre.
    Rsu {
        /// Corner `i` lies between arm `i` and arm `i + 1`.
        corner: usize,
        /// Height of the LiDAR above the ground (m), 4-6 m typically.
        pole_height_m: f64,
    },
}

/// A rotating LiDAR. Beam elevations are uniform over the vertical field of view; the
/// sensor turns clockwise seen from above once per frame (10 Hz), starting behind.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LidarConfig {
    /// Number of beams (rings), e.g. 64 or 128.
    pub beams: u16,
    /// Vertical field of view [lowest, highest] elevation in the sensor frame (deg).
    pub vertical_fov_deg: [f64; 2],
    /// Horizontal angle between columns (deg).
    pub azimuth_resolution_deg: f64,
    /// Returns beyond this range are lost (m).
    pub max_range_m: f64,
    /// Returns closer than this are dropped (m).
    pub min_range_m: f64,
    /// Standard deviation of the range noise (m).
    pub range_noise_sigma_m: f64,
    /// Probability that a return is lost.
    pub dropout_probability: f64,
    /// For CAVs: height of the sensor above the ground under the vehicle (m). RSUs use
    /// their pole height instead.
    pub mount_height_m: f64,
    /// Downward tilt of the sensor about its y axis (deg, positive looks down).
    pub tilt_down_deg: f64,
}

/// Localization noise: the estimated pose is the true pose plus an error with a slow
/// first-order Gauss-Markov (bias) part and a white part; the two add up to the given
/// standard deviations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LocalizationConfig {
    /// Standard deviation of the horizontal position error per axis (m).
    pub position_sigma_m: f64,
    /// Standard deviation of the vertical position error (m).
    pub height_sigma_m: f64,
    /// Standard deviation of the yaw error (deg).
    pub yaw_sigma_deg: f64,
    /// Standard deviation of the roll and pitch errors (deg).
    pub tilt_sigma_deg: f64,
    /// Fraction of the error variance in the slow bias, 0..=1.
    pub bias_fraction: f64,
    /// Correlation time of the bias (s).
    pub bias_time_constant_secs: f64,
    /// Whether RSUs (surveyed, static) get noise too.
    pub noisy_rsus: bool,
}

impl Default for BuildingConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            height_m: [7.0, 24.0],
            frontage_m: [14.0, 34.0],
            depth_m: [12.0, 24.0],
            setback_m: [0.5, 2.0],
            gap_m: [3.0, 9.0],
            vacancy_probability: 0.12,
            max_distance_m: 170.0,
        }
    }
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            layout: Layout::Crossroads,
            arm_length_m: 200.0,
            terrain: TerrainConfig::default(),
            buildings: BuildingConfig::default(),
        }
    }
}

impl Default for TrafficConfig {
    fn default() -> Self {
        Self {
            warmup_secs: 15.0,
            vehicle_spacing_m: 38.0,
            vehicle_headway_secs: 7.0,
            pedestrian_spacing_m: 22.0,
            pedestrian_headway_secs: 14.0,
            parking_occupancy: 0.6,
            shoulder_occupancy: 0.06,
            work_zones: 1,
            parked_two_wheelers: 6,
            signal: SignalConfig::default(),
        }
    }
}

impl LidarConfig {
    /// Roof LiDAR of a CAV: 128 beams, -25..+15 deg, 0.2 deg, 120 m.
    pub fn cav_default() -> Self {
        Self {
            beams: 128,
            vertical_fov_deg: [-25.0, 15.0],
            azimuth_resolution_deg: 0.2,
            max_range_m: 120.0,
            min_range_m: 1.0,
            range_noise_sigma_m: 0.02,
            dropout_probability: 0.01,
            mount_height_m: 1.9,
            tilt_down_deg: 0.0,
        }
    }

    /// Pole LiDAR of an RSU: 128 beams with a wider lower field of view, -40..+10 deg.
    pub fn rsu_default() -> Self {
        Self {
            vertical_fov_deg: [-40.0, 10.0],
            mount_height_m: 5.0,
            ..Self::cav_default()
        }
    }

    /// Number of columns per rotation.
    pub fn columns(&self) -> usize {
        (360.0 / self.azimuth_resolution_deg).round().max(1.0) as usize
    }
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self::cav_default()
    }
}

impl Default for LocalizationConfig {
    fn default() -> Self {
        Self {
            position_sigma_m: 0.1,
            height_sigma_m: 0.05,
            yaw_sigma_deg: 0.2,
            tilt_sigma_deg: 0.05,
            bias_fraction: 0.6,
            bias_time_constant_secs: 8.0,
            noisy_rsus: false,
        }
    }
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self::preset(Preset::Vc)
    }
}

/// The named presets: the four collaboration modes and the dataset's junction kinds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Preset {
    /// Crossroads, 2 CAVs + 2 RSUs, ego `cav1` (vehicle-centric).
    Vc,
    /// Same scene as `vc`, ego `rsu1` (infrastructure-centric).
    Ic,
    /// Arterial corridor, 2 CAVs, no RSUs, ego `cav1`.
    V2v,
    /// Crossroads, 2 RSUs only, ego `rsu1`.
    I2i,
    /// T-junction, 2 CAVs + 2 RSUs, ego `cav1`.
    TJunction,
    /// Roundabout, 2 CAVs + 2 RSUs, ego `cav1`.
    Roundabout,
}

impl Preset {
    /// All presets.
    pub const ALL: [Preset; 6] = [
        Preset::Vc,
        Preset::Ic,
        Preset::V2v,
        Preset::I2i,
        Preset::TJunction,
        Preset::Roundabout,
    ];

    /// The name used on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Vc => "vc",
            Preset::Ic => "ic",
            Preset::V2v => "v2v",
            Preset::I2i => "i2i",
            Preset::TJunction => "tjunction",
            Preset::Roundabout => "roundabout",
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Preset {
    type Err = SimError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| SimError::UnknownPreset {
                name: s.to_string(),
                known: Preset::ALL.map(Preset::name).join(", "),
            })
    }
}

fn cav(
    name: &str,
    id: i32,
    arm: usize,
    lane: usize,
    distance: f64,
    turn: Turn,
    speed: f64,
) -> AgentConfig {
    AgentConfig {
        name: name.to_string(),
        id,
        placement: AgentPlacement::Cav {
            arm,
            lane,
            distance_to_stop_line_m: distance,
            turn,
            desired_speed_mps: speed,
        },
    }
}

fn rsu(name: &str, id: i32, corner: usize, pole_height_m: f64) -> AgentConfig {
    AgentConfig {
        name: name.to_string(),
        id,
        placement: AgentPlacement::Rsu {
            corner,
            pole_height_m,
        },
    }
}

impl ScenarioConfig {
    /// The configuration of a preset, seed 0, 20 s.
    ///
    /// Agent ids follow V2X-Real: `cav1` = 1, `cav2` = 2, `rsu1` = -1, `rsu2` = -2.
    pub fn preset(preset: Preset) -> Self {
        let crossroads_agents = vec![
            cav("cav1", 1, 2, 0, 45.0, Turn::Straight, 11.0),
            cav("cav2", 2, 3, 1, 30.0, Turn::Straight, 10.0),
            rsu("rsu1", -1, 0, 5.0),
            rsu("rsu2", -2, 2, 4.5),
        ];
        let (layout, agents, ego) = match preset {
            Preset::Vc => (Layout::Crossroads, crossroads_agents, "cav1"),
            Preset::Ic => (Layout::Crossroads, crossroads_agents, "rsu1"),
            Preset::I2i => (
                Layout::Crossroads,
                vec![rsu("rsu1", -1, 0, 5.0), rsu("rsu2", -2, 2, 4.5)],
                "rsu1",
            ),
            Preset::V2v => (
                Layout::Corridor,
                vec![
                    cav("cav1", 1, 1, 0, 70.0, Turn::Straight, 11.0),
                    cav("cav2", 2, 1, 1, 45.0, Turn::Straight, 11.0),
                ],
                "cav1",
            ),
            Preset::TJunction => (
                Layout::TJunction,
                vec![
                    cav("cav1", 1, 2, 1, 45.0, Turn::Straight, 11.0),
                    cav("cav2", 2, 0, 1, 35.0, Turn::Straight, 10.0),
                    rsu("rsu1", -1, 0, 5.0),
                    rsu("rsu2", -2, 1, 4.5),
                ],
                "cav1",
            ),
            Preset::Roundabout => (
                Layout::Roundabout,
                vec![
                    cav("cav1", 1, 2, 0, 40.0, Turn::Straight, 10.0),
                    cav("cav2", 2, 3, 0, 30.0, Turn::Left, 9.0),
                    rsu("rsu1", -1, 0, 5.0),
                    rsu("rsu2", -2, 2, 4.5),
                ],
                "cav1",
            ),
        };
        let mut traffic = TrafficConfig::default();
        if preset == Preset::TJunction {
            // the east-west green starts 2 s after frame 0, so both CAVs get through
            traffic.signal.offset_secs = 44.0;
        }
        Self {
            seed: 0,
            duration_secs: 20.0,
            start_stamp_ns: DEFAULT_START_STAMP_NS,
            ego: ego.to_string(),
            world: WorldConfig {
                layout,
                ..WorldConfig::default()
            },
            traffic,
            agents,
            cav_lidar: LidarConfig::cav_default(),
            rsu_lidar: LidarConfig::rsu_default(),
            localization: LocalizationConfig::default(),
            min_points_seen: 5,
            future_horizon_secs: 3.0,
        }
    }

    /// The configuration of a preset given by name (`vc`, `ic`, `v2v`, `i2i`,
    /// `tjunction`, `roundabout`).
    pub fn from_preset_name(name: &str) -> Result<Self, SimError> {
        Ok(Self::preset(name.parse()?))
    }

    /// Number of recorded frames (10 Hz).
    pub fn frame_count(&self) -> usize {
        (self.duration_secs * FRAME_RATE_HZ).round().max(0.0) as usize
    }

    /// Checks ranges and cross-references; [`crate::Scenario::new`] calls it.
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field: &str, reason: String| SimError::InvalidConfig {
            field: field.to_string(),
            reason,
        };
        if !(self.duration_secs > 0.0 && self.duration_secs <= 3600.0) {
            return Err(bad(
                "duration_secs",
                format!("{} not in (0, 3600]", self.duration_secs),
            ));
        }
        if !(0.0..=30.0).contains(&self.future_horizon_secs) {
            return Err(bad("future_horizon_secs", "not in [0, 30]".into()));
        }
        if self.min_points_seen == 0 {
            return Err(bad("min_points_seen", "must be >= 1".into()));
        }
        let w = &self.world;
        if !(60.0..=1000.0).contains(&w.arm_length_m) {
            return Err(bad("world.arm_length_m", "not in [60, 1000]".into()));
        }
        for (i, h) in w.terrain.hills.iter().enumerate() {
            if h.radius_m.is_nan() || h.radius_m <= 1.0 || !h.height_m.is_finite() {
                return Err(bad(
                    &format!("world.terrain.hills[{i}]"),
                    "radius must be > 1 m".into(),
                ));
            }
        }
        let slope = crate::terrain::Terrain::new(w.terrain.clone()).max_slope();
        if slope > 0.25 {
            return Err(bad(
                "world.terrain",
                format!("slope bound {slope:.3} > 0.25"),
            ));
        }
        let b = &w.buildings;
        for (name, r) in [
            ("height_m", b.height_m),
            ("frontage_m", b.frontage_m),
            ("depth_m", b.depth_m),
            ("setback_m", b.setback_m),
            ("gap_m", b.gap_m),
        ] {
            if !(r[0] >= 0.0 && r[1] >= r[0])
                || (name != "setback_m" && name != "gap_m" && r[0] < 1.0)
            {
                return Err(bad(
                    &format!("world.buildings.{name}"),
                    format!("bad range {r:?}"),
                ));
            }
        }
        let t = &self.traffic;
        for (name, v) in [
            ("vehicle_spacing_m", t.vehicle_spacing_m),
            ("vehicle_headway_secs", t.vehicle_headway_secs),
            ("pedestrian_spacing_m", t.pedestrian_spacing_m),
            ("pedestrian_headway_secs", t.pedestrian_headway_secs),
        ] {
            if v.is_nan() || v <= 0.5 {
                return Err(bad(&format!("traffic.{name}"), "must be > 0.5".into()));
            }
        }
        let sg = &t.signal;
        if !(sg.green_secs >= 3.0
            && sg.walk_secs >= 3.0
            && sg.amber_secs >= 0.0
            && sg.all_red_secs >= 0.0
            && sg.pedestrian_clearance_secs >= 0.0
            && sg.offset_secs.is_finite())
        {
            return Err(bad(
                "traffic.signal",
                "green and walk >= 3 s, other times >= 0".into(),
            ));
        }
        if !(0.0..=120.0).contains(&t.warmup_secs) {
            return Err(bad("traffic.warmup_secs", "not in [0, 120]".into()));
        }
        for (name, v) in [
            ("parking_occupancy", t.parking_occupancy),
            ("shoulder_occupancy", t.shoulder_occupancy),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(bad(&format!("traffic.{name}"), "not in [0, 1]".into()));
            }
        }
        for (name, l) in [
            ("cav_lidar", &self.cav_lidar),
            ("rsu_lidar", &self.rsu_lidar),
        ] {
            if l.beams == 0 || l.beams > 512 {
                return Err(bad(&format!("{name}.beams"), "not in 1..=512".into()));
            }
            let [lo, hi] = l.vertical_fov_deg;
            if !(lo >= -90.0 && hi <= 90.0 && lo < hi) {
                return Err(bad(
                    &format!("{name}.vertical_fov_deg"),
                    format!("bad {:?}", l.vertical_fov_deg),
                ));
            }
            if !(0.05..=10.0).contains(&l.azimuth_resolution_deg) {
                return Err(bad(
                    &format!("{name}.azimuth_resolution_deg"),
                    "not in [0.05, 10]".into(),
                ));
            }
            if !(l.max_range_m > l.min_range_m && l.min_range_m >= 0.0 && l.max_range_m <= 1000.0) {
                return Err(bad(
                    &format!("{name}.max_range_m"),
                    "need 0 <= min_range_m < max_range_m <= 1000".into(),
                ));
            }
            if !(0.0..=1.0).contains(&l.range_noise_sigma_m) {
                return Err(bad(
                    &format!("{name}.range_noise_sigma_m"),
                    "not in [0, 1]".into(),
                ));
            }
            if !(0.0..1.0).contains(&l.dropout_probability) {
                return Err(bad(
                    &format!("{name}.dropout_probability"),
                    "not in [0, 1)".into(),
                ));
            }
            if !(0.3..=20.0).contains(&l.mount_height_m) {
                return Err(bad(
                    &format!("{name}.mount_height_m"),
                    "not in [0.3, 20]".into(),
                ));
            }
            if !(-45.0..=45.0).contains(&l.tilt_down_deg) {
                return Err(bad(
                    &format!("{name}.tilt_down_deg"),
                    "not in [-45, 45]".into(),
                ));
            }
        }
        let loc = &self.localization;
        if !(loc.position_sigma_m >= 0.0
            && loc.height_sigma_m >= 0.0
            && loc.yaw_sigma_deg >= 0.0
            && loc.tilt_sigma_deg >= 0.0
            && (0.0..=1.0).contains(&loc.bias_fraction)
            && loc.bias_time_constant_secs > 0.0)
        {
            return Err(bad(
                "localization",
                "sigmas must be >= 0, bias_fraction in [0, 1], time constant > 0".into(),
            ));
        }
        if self.agents.is_empty() || self.agents.len() > 16 {
            return Err(bad("agents", "need 1..=16 agents".into()));
        }
        let arms = w.layout.arm_count();
        for (i, a) in self.agents.iter().enumerate() {
            let field = format!("agents[{i}]");
            if a.name.is_empty()
                || !a
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_')
            {
                return Err(bad(
                    &field,
                    format!("name `{}` must be non-empty [A-Za-z0-9_]", a.name),
                ));
            }
            if self.agents[..i].iter().any(|b| b.name == a.name) {
                return Err(bad(&field, format!("duplicate name `{}`", a.name)));
            }
            if self.agents[..i].iter().any(|b| b.id == a.id) {
                return Err(bad(&field, format!("duplicate id {}", a.id)));
            }
            match &a.placement {
                AgentPlacement::Cav {
                    arm,
                    distance_to_stop_line_m,
                    desired_speed_mps,
                    ..
                } => {
                    if a.id < 0 {
                        return Err(bad(&field, "a CAV needs an id >= 0".into()));
                    }
                    if *arm >= arms {
                        return Err(bad(&field, format!("arm {arm} >= {arms} arms")));
                    }
                    if !(*distance_to_stop_line_m >= 5.0
                        && *distance_to_stop_line_m <= w.arm_length_m - 40.0)
                    {
                        return Err(bad(&field, "distance_to_stop_line_m out of the arm".into()));
                    }
                    if !(0.5..=30.0).contains(desired_speed_mps) {
                        return Err(bad(&field, "desired_speed_mps not in [0.5, 30]".into()));
                    }
                }
                AgentPlacement::Rsu {
                    corner,
                    pole_height_m,
                } => {
                    if a.id >= 0 {
                        return Err(bad(&field, "an RSU needs an id < 0".into()));
                    }
                    if *corner >= arms {
                        return Err(bad(&field, format!("corner {corner} >= {arms} corners")));
                    }
                    if !(2.0..=15.0).contains(pole_height_m) {
                        return Err(bad(&field, "pole_height_m not in [2, 15]".into()));
                    }
                }
            }
        }
        if !self.agents.iter().any(|a| a.name == self.ego) {
            return Err(bad("ego", format!("`{}` is not an agent", self.ego)));
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_parse() {
        for p in Preset::ALL {
            let cfg = ScenarioConfig::preset(p);
            cfg.validate().unwrap_or_else(|e| panic!("{p}: {e}"));
            assert_eq!(p.name().parse::<Preset>().ok(), Some(p));
        }
        assert!("nope".parse::<Preset>().is_err());
        let ic = ScenarioConfig::preset(Preset::Ic);
        let vc = ScenarioConfig::preset(Preset::Vc);
        assert_eq!(ic.agents, vc.agents, "ic is the vc scene");
        assert_ne!(ic.ego, vc.ego);
    }

    #[test]
    fn json_round_trip_and_unknown_fields() {
        let cfg = ScenarioConfig::preset(Preset::Roundabout);
        let text = serde_json::to_string(&cfg).unwrap();
        let back: ScenarioConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back, cfg);
        let err = serde_json::from_str::<ScenarioConfig>(r#"{"seed": 3, "durration_secs": 2}"#)
            .unwrap_err();
        assert!(err.to_string().contains("durration_secs"), "{err}");
        let partial: ScenarioConfig =
            serde_json::from_str(r#"{"seed": 3, "cav_lidar": {"beams": 64}}"#).unwrap();
        assert_eq!(partial.seed, 3);
        assert_eq!(partial.cav_lidar.beams, 64);
        assert_eq!(partial.cav_lidar.max_range_m, 120.0);
    }

    #[test]
    fn validation_names_the_field() {
        let mut cfg = ScenarioConfig::preset(Preset::Vc);
        cfg.ego = "cav9".into();
        assert!(cfg.validate().unwrap_err().to_string().contains("ego"));
        let mut cfg = ScenarioConfig::preset(Preset::Vc);
        cfg.agents[2].id = 3;
        assert!(cfg
            .validate()
            .unwrap_err()
            .to_string()
            .contains("agents[2]"));
    }
}
