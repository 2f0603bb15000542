//! Times the BevFeature payload codec on the lite link shape (8 x 50 x 88, F16, no
//! compression and LZ4), to compare f16 conversions (BENCHMARKS.md):
//! `cargo run --release -p v2xpnp-msgs --example feature_codec_speed`.
use std::time::Instant;

use v2xpnp_msgs::feature::{decode, encode, Codec, Dtype, Shape};
use v2xpnp_msgs::v2xpnp_msgs::BevFeature;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let shape = Shape {
        frames: 1,
        channels: 8,
        height: 50,
        width: 88,
    };
    let n = 8 * 50 * 88;
    // Smooth values with zeros, like a compressed BEV map.
    let values: Vec<f32> = (0..n)
        .map(|i| {
            if i % 5 == 0 {
                0.0
            } else {
                ((i as f32) * 0.013).sin() * 3.0
            }
        })
        .collect();
    for codec in [Codec::None, Codec::Lz4] {
        let mut msg = BevFeature {
            x_min_m: -70.4,
            x_max_m: 70.4,
            y_min_m: -40.0,
            y_max_m: 40.0,
            resolution_m: 1.6,
            channels_full: 64,
            history_frames: 1,
            header: v2xpnp_msgs::std_msgs::Header::new(
                v2xpnp_msgs::builtin_interfaces::Time::from_nanos(1),
                "cav1/base_link",
            ),
            frame_stamps: vec![v2xpnp_msgs::builtin_interfaces::Time::from_nanos(1)],
            frame_poses: vec![v2xpnp_msgs::geometry_msgs::Pose::default()],
            ..Default::default()
        };
        let reps = 400;
        let t = Instant::now();
        for _ in 0..reps {
            encode(&mut msg, shape, &values, Dtype::F16, codec)?;
        }
        let enc = t.elapsed().as_secs_f64() / f64::from(reps);
        let t = Instant::now();
        let mut sum = 0.0f32;
        for _ in 0..reps {
            sum += decode(&msg)?.values[1];
        }
        let dec = t.elapsed().as_secs_f64() / f64::from(reps);
        println!(
            "{codec:?}: encode {:.3} ms, decode {:.3} ms per message ({} values, check {sum:.1})",
            enc * 1e3,
            dec * 1e3,
            n
        );
    }
    Ok(())
}
