//! Sign and verify cost per message (issue 14 item 3, BENCHMARKS.md):
//!
//! ```text
//! cargo bench -p v2xpnp-msgs --bench sign
//! ```
//!
//! Messages: a `BevFeature` of the lite link's shape (8 x 50 x 88, one step, F16) with
//! an LZ4 payload of smooth values, the same with the raw 70,400-byte payload (about
//! the 66.5 KB median a real lite feature has on the wire, BENCHMARKS.md's node
//! latency section), a multi-step feature of 5 raw frames (352 KB), and an
//! `AgentState`. For each: `auth::sign` (hash + Ed25519 sign), `auth::verify` of a
//! good signature, of a forged one (same cost: it is only found at the end), and of
//! an unsigned message (refused on its length, before hashing). Each figure is the
//! median of 15 runs of `reps` calls, per call.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

use std::hint::black_box;
use std::time::Instant;

use v2xpnp_msgs::auth::{self, SecretKey, Signed};
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::feature::{encode, Codec, Dtype, Shape};
use v2xpnp_msgs::geometry_msgs::Pose;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::v2xpnp_msgs::{AgentState, BevFeature};

fn feature(frames: u32, codec: Codec) -> BevFeature {
    let period = 500_000_000i64;
    let t = 1_700_000_000_000_000_000i64;
    let stamps: Vec<Time> = (0..frames)
        .map(|i| Time::from_nanos(t - i64::from(frames - 1 - i) * period))
        .collect();
    let mut msg = BevFeature {
        header: Header::new(Time::from_nanos(t), "cav1/base_link"),
        agent_id: "cav1".into(),
        agent_index: 1,
        sequence: 42,
        model_id: "lite-0123456789abcdef".into(),
        x_min_m: -70.4,
        x_max_m: 70.4,
        y_min_m: -40.0,
        y_max_m: 40.0,
        resolution_m: 1.6,
        channels_full: 64,
        communication: if frames == 1 { 0 } else { 1 },
        history_frames: frames.max(1),
        frame_poses: vec![Pose::default(); stamps.len()],
        frame_stamps: stamps,
        ..Default::default()
    };
    let shape = Shape {
        frames,
        channels: 8,
        height: 50,
        width: 88,
    };
    // Smooth values with zeros, like a compressed BEV map (feature_codec_speed's).
    let values: Vec<f32> = (0..shape.len())
        .map(|i| {
            if i % 5 == 0 {
                0.0
            } else {
                ((i as f32) * 0.013).sin() * 3.0
            }
        })
        .collect();
    encode(&mut msg, shape, &values, Dtype::F16, codec).unwrap();
    msg
}

/// Median over 15 runs of the time per call of `f`, in microseconds.
fn per_call_us(reps: u32, mut f: impl FnMut()) -> f64 {
    let mut runs: Vec<f64> = (0..15)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..reps {
                f();
            }
            t.elapsed().as_secs_f64() * 1e6 / f64::from(reps)
        })
        .collect();
    runs.sort_by(f64::total_cmp);
    runs[runs.len() / 2]
}

fn measure<T: Signed>(name: &str, mut msg: T, reps: u32) {
    let key = SecretKey::from_seed([7; 32]);
    let public = key.public_key();
    let wire = v2xpnp_msgs::cdr::encode(&msg).unwrap().len() + auth::SIGNATURE_LEN;
    let sign = per_call_us(reps, || auth::sign(black_box(&mut msg), &key).unwrap());
    let verify = per_call_us(reps, || {
        auth::verify(black_box(&mut msg), &public).unwrap();
    });
    let mut forged = msg.clone();
    forged.signature_mut()[5] ^= 0x40;
    let forged_us = per_call_us(reps, || {
        assert!(auth::verify(black_box(&mut forged), &public).is_err());
    });
    let mut unsigned = msg.clone();
    unsigned.signature_mut().clear();
    let unsigned_us = per_call_us(reps * 100, || {
        assert!(auth::verify(black_box(&mut unsigned), &public).is_err());
    });
    println!(
        "{name:<44} {wire:>8} B  sign {sign:>8.1} us  verify {verify:>8.1} us  \
         forged {forged_us:>8.1} us  unsigned {unsigned_us:>6.3} us"
    );
}

fn main() {
    // `cargo bench` passes `--bench`; nothing to filter.
    println!("per message, median of 15 runs:");
    measure(
        "BevFeature 1 x 8 x 50 x 88 F16 LZ4",
        feature(1, Codec::Lz4),
        200,
    );
    measure(
        "BevFeature 1 x 8 x 50 x 88 F16 raw",
        feature(1, Codec::None),
        200,
    );
    measure(
        "BevFeature 5 x 8 x 50 x 88 F16 raw (multi)",
        feature(5, Codec::None),
        50,
    );
    let state = AgentState {
        header: Header::new(Time::from_nanos(1_700_000_000_000_000_000), "map"),
        agent_id: "cav1".into(),
        agent_index: 1,
        sequence: 42,
        ..Default::default()
    };
    measure("AgentState", state, 500);
}
