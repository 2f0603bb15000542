//! From scenario bags to a trained, evaluated model.
//!
//! - [`scene`]: clouds in each agent's model frame, ground truth in a grid, maps,
//!   collaboration modes, a seeded generator.
//! - [`scoring`]: detections in `map` against a bag's ground truth (eval, demo, node
//!   tests).
//! - [`train`]: the staged schedule behind `v2xpnp train`.
//! - [`evaluate`]: the methods behind `v2xpnp eval`.
//! - [`protocol`]: the disjoint train / validation / test seeds.
//! - [`perturb`]: delay, pose noise, message loss and compression of the peers'
//!   messages (`v2xpnp eval`'s robustness options).
//! - [`stream`]: training sweeps straight from the simulator (no bags).
//! - [`tracking`]: identity switches of the fusion node's tracker against ground
//!   truth.
//!
//! Owns what turns scenario bags into model inputs, scores and trained weights.
//! Must not depend on: a transport or the nodes (it runs offline).

pub mod evaluate;
pub mod perturb;
pub mod protocol;
pub mod scene;
pub mod scoring;
pub mod stream;
pub mod tracking;
pub mod train;
