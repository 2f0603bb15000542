//! The shared vocabulary of v2xpnp-ros: one definition of each concept that the
//! simulator, the data and model crates, the evaluation, the nodes and the command
//! line all speak about.
//!
//! - [`AgentType`]: CAV or RSU, with the `v2xpnp_msgs/BevFeature.agent_type` codes and
//!   V2X-Real's index rule (>= 0 CAV, < 0 RSU).
//! - [`CollaborationMode`]: VC, IC, V2V, I2I, with the one rule of which peers a mode
//!   fuses ([`CollaborationMode::accepts`]) and the type its ego has.
//! - [`geometry`]: the model frame ([`Pose2`]: an agent's `base_link`, levelled,
//!   raised by [`MODEL_FRAME_HEIGHT_M`]), clouds into it, [`wrap_angle`], and the
//!   checked conversions between ROS poses / transforms and nalgebra isometries.
//! - [`tf`]: the transform tree of `/tf` and `/tf_static` ([`tf::TfBuffer`]), looked
//!   up at a stamp through the tree with moving edges interpolated by [`pose_at`].
//! - [`jump`]: one outlier stamp in a time series held out of it, a jump the next
//!   sample confirms restarting it ([`jump::JumpGate`]).
//! - [`fnv1a`]: the stable hash behind model ids and object UUIDs.
//!
//! Must not depend on: tch, a transport (iceoryx2, ros2-client), the bag or sim
//! crates (`scripts/check_forbidden_deps.sh` checks it).

mod agent;
pub mod geometry;
pub mod jump;
pub mod tf;

pub use agent::{AgentType, CollaborationMode, UnknownMode};
pub use geometry::{
    points_to_model, pose_at, wrap_angle, Pose2, PoseLookup, MODEL_FRAME_HEIGHT_M,
    POSE_TOLERANCE_NS,
};

/// The FNV-1a 64 offset basis (the usual seed of [`fnv1a`]).
pub const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;

/// FNV-1a 64 of `bytes`, starting from `seed` ([`FNV_OFFSET`] for the standard hash):
/// short, stable across runs and machines (model ids, object UUIDs).
pub fn fnv1a(seed: u64, bytes: &[u8]) -> u64 {
    bytes.iter().fold(seed, |h, b| {
        (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_the_reference_values() {
        // The FNV test suite: "" and "a" and "foobar" under FNV-1a 64.
        assert_eq!(fnv1a(FNV_OFFSET, b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(FNV_OFFSET, b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(FNV_OFFSET, b"foobar"), 0x8594_4171_f739_67e8);
    }
}
