//! # v2xpnp-sim: deterministic multi-agent V2X scenarios with ray-cast LiDAR
//!
//! The embedded data source of v2xpnp-ros (SPEC section 6): a junction of one of the
//! dataset's kinds (crossroads, T-junction, roundabout, corridor) on gently sloped
//! terrain, buildings at the block corners, traffic of the dataset's ten classes
//! (IDM car following, junction reservations for right of way, parked vehicles and
//! barriers), CAVs driving routes and RSUs on poles, each with a rotating LiDAR cast
//! against objects, buildings and terrain at 10 Hz, noisy localization, a vector map,
//! and ground truth with consistent ids, visibility per agent and full futures.
//!
//! This crate produces plain data; messages, bags and the CLI live elsewhere.
//!
//! ## Frames and units
//! - `map`: x east, y north, z up, metres; the junction centre is at the origin (z on
//!   the terrain). Poses are `map_from_<frame>` as [`nalgebra::Isometry3<f64>`].
//! - `<agent>/base_link`: on the ground under a CAV's box centre (x forward), or at the
//!   foot of an RSU pole (x towards the junction centre); `<agent>/lidar` is
//!   [`AgentSpec::base_from_lidar`] above it (x forward, y left, z up).
//! - Stamps in nanoseconds since the Unix epoch; frame 0 is at
//!   [`ScenarioConfig::start_stamp_ns`] (default [`DEFAULT_START_STAMP_NS`]), then every
//!   100 ms.
//! - Determinism: the same [`ScenarioConfig`] gives bit-identical frames, whatever the
//!   thread count or the order in which frames are asked for.
//!
//! ## Example
//! ```
//! use v2xpnp_sim::{frame_visibility, Preset, Scenario, ScenarioConfig};
//!
//! let mut cfg = ScenarioConfig::preset(Preset::Vc);
//! cfg.seed = 7;
//! cfg.duration_secs = 0.2; // two frames
//! cfg.cav_lidar.beams = 16; // small, for the doctest
//! cfg.rsu_lidar.beams = 16;
//! let scenario = Scenario::new(cfg)?;
//! for frame in scenario.frames() {
//!     let ego = &frame.agents[scenario.ego()];
//!     let vis = frame_visibility(&frame, scenario.ego());
//!     println!(
//!         "frame {} at {} ns: {} objects, ego {} points, {} objects only others see",
//!         frame.index,
//!         frame.stamp_ns,
//!         frame.objects.len(),
//!         ego.cloud.len(),
//!         vis.only_by_others
//!     );
//! }
//! // 2 Hz futures over 3 s of the first moving object
//! let first = &scenario.objects(0).unwrap().iter().find(|o| !o.is_static).unwrap();
//! let future = scenario.future(first.id, 0, 3.0, 2.0)?;
//! assert!(future.len() <= 6);
//! # Ok::<(), v2xpnp_sim::SimError>(())
//! ```
//!
//! Owns the simulated world (plain data, no messages: `v2xpnp_data::simbag` writes
//! bags). Must not depend on: tch, any transport (`scripts/check_forbidden_deps.sh`).

mod config;
mod geom;
mod lidar;
mod map;
mod objects;
mod occlusion;
pub mod rng;
mod scenario;
mod terrain;
mod traffic;
mod world;

pub use config::{
    AgentConfig, AgentPlacement, BuildingConfig, Layout, LidarConfig, LocalizationConfig, Preset,
    ScenarioConfig, SignalConfig, TrafficConfig, Turn, WorldConfig, DEFAULT_START_STAMP_NS,
    FRAME_PERIOD_NS, FRAME_RATE_HZ,
};
pub use lidar::LidarCloud;
pub use map::{LaneType, MapPolyline, VectorMap, MAP_POINT_SPACING_M};
pub use objects::{ObjectClass, ObjectState};
pub use occlusion::{
    frame_visibility, FrameVisibility, OcclusionStats, EVAL_RANGE_X_M, EVAL_RANGE_Y_M,
};
pub use scenario::{AgentFrame, AgentPose, AgentSpec, Frame, Frames, Scenario, Twist};
pub use terrain::{HillConfig, Terrain, TerrainConfig};
pub use world::Building;

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A preset name that does not exist.
    #[error("unknown preset `{name}` (known: {known})")]
    UnknownPreset {
        /// The name asked for.
        name: String,
        /// The known names.
        known: String,
    },
    /// A config value out of range or inconsistent.
    #[error("invalid config at `{field}`: {reason}")]
    InvalidConfig {
        /// The offending field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A CAV's route does not exist in the layout.
    #[error("no route for agent `{agent}`: {reason}")]
    NoRoute {
        /// The agent.
        agent: String,
        /// Why.
        reason: String,
    },
    /// A frame index past the end.
    #[error("frame {index} out of range ({count} frames)")]
    FrameOutOfRange {
        /// Asked for.
        index: usize,
        /// Frames in the scenario.
        count: usize,
    },
    /// A future sampling rate that does not divide the 10 Hz frame rate.
    #[error("rate {rate_hz} Hz does not divide the 10 Hz frame rate")]
    BadRate {
        /// Asked for.
        rate_hz: f64,
    },
}

#[cfg(test)]
mod tests;
