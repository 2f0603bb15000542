//! What one message of issue 14's flood costs a receiver (BENCHMARKS.md): a feature of
//! about 1 MB (a real LZ4 block of 256 MiB of zeros) whose header claims
//! 8 x 4096 x 4096 f16 maps, through the unbounded `decode` (what the fusion node ran
//! before issue 14 item 1) and through `decode_expecting` with the lite link
//! (8 x 50 x 88, one frame), which refuses it on the header; and a well-formed lite
//! feature through both, to show the check costs nothing on the normal path:
//! `cargo run --release -p v2xpnp-msgs --example feature_flood_cost`.
use std::time::Instant;

use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::feature::{decode, decode_expecting, encode, Codec, Dtype, Expected, Shape};
use v2xpnp_msgs::geometry_msgs::Pose;
use v2xpnp_msgs::v2xpnp_msgs::BevFeature;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let link = Expected {
        channels: 8,
        height: 50,
        width: 88,
        max_frames: 1,
    };
    let mut good = BevFeature {
        x_min_m: -70.4,
        x_max_m: 70.4,
        y_min_m: -40.0,
        y_max_m: 40.0,
        resolution_m: 1.6,
        history_frames: 1,
        frame_stamps: vec![Time::default()],
        frame_poses: vec![Pose::default()],
        ..Default::default()
    };
    let shape = Shape {
        frames: 1,
        channels: 8,
        height: 50,
        width: 88,
    };
    let values: Vec<f32> = (0..shape.len())
        .map(|i| ((i as f32) * 0.013).sin() * 3.0)
        .collect();
    encode(&mut good, shape, &values, Dtype::F16, Codec::Lz4)?;

    let mut flood = good.clone();
    flood.channels = 8;
    flood.height = 4096;
    flood.width = 4096;
    flood.x_min_m = 0.0;
    flood.x_max_m = 4096.0;
    flood.y_min_m = 0.0;
    flood.y_max_m = 4096.0;
    flood.resolution_m = 1.0;
    flood.raw_size = 8 * 4096 * 4096 * 2;
    flood.payload = lz4_flex::block::compress_prepend_size(&vec![0u8; flood.raw_size as usize]);
    println!(
        "flood message: payload {} bytes claiming {} bytes raw",
        flood.payload.len(),
        flood.raw_size
    );

    let runs = 3;
    let t = Instant::now();
    for _ in 0..runs {
        let map = decode(&flood)?;
        assert_eq!(map.values.len(), 8 * 4096 * 4096);
    }
    println!(
        "decode (unbounded) of the flood message: {:.1} ms each ({runs} runs)",
        t.elapsed().as_secs_f64() * 1e3 / f64::from(runs)
    );
    let runs = 100_000;
    let t = Instant::now();
    for _ in 0..runs {
        assert!(decode_expecting(&flood, &link).is_err());
    }
    println!(
        "decode_expecting (lite link) of the flood message: {:.3} us each, refused ({runs} runs)",
        t.elapsed().as_secs_f64() * 1e6 / f64::from(runs)
    );
    let runs = 400;
    for (name, bounded) in [("decode", false), ("decode_expecting", true)] {
        let t = Instant::now();
        for _ in 0..runs {
            let map = if bounded {
                decode_expecting(&good, &link)?
            } else {
                decode(&good)?
            };
            assert_eq!(map.values.len(), shape.len());
        }
        println!(
            "{name} of a lite feature (8 x 50 x 88 F16 LZ4): {:.3} ms each ({runs} runs)",
            t.elapsed().as_secs_f64() * 1e3 / f64::from(runs)
        );
    }
    Ok(())
}
