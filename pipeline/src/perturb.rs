//! Communication faults for `v2xpnp eval`'s robustness curves (issue 14 item 7):
//! what a delayed, lossy, noisy or more compressed V2X link does to the peers'
//! messages. Every fault touches the peers' messages only, never the ego's own
//! inputs, and the same message gets the same fault whichever method carries it
//! (one-step features, multi-step frames or late fusion's boxes): draws are keyed by
//! the seed, the sending agent and the message's stamp, not by the order they are
//! asked for.
//!
//! - **Delay** ([`Perturbation::delay_ns`]): a peer's message at the ego's step `t`
//!   is the newest it sent at least the delay before `t`. Peers send one message per
//!   `send_period_ns` on the ego's sweep stamps (default 100 ms: one per sweep, the
//!   setting of V2X-ViT's delay test that the paper follows; the nodes step at 2 Hz,
//!   where 500 ms would model them and a delay is then rounded up to a multiple of
//!   500 ms). The message is the one computed then: the peer's feature (or boxes)
//!   of that sweep with its history, and the pose it had then. A peer without a
//!   sweep at that stamp sends nothing for the step.
//! - **Pose noise** ([`PoseNoise`]): the pose of each message as the ego believes
//!   it is the true one plus Gaussian noise, std `xy_m` on x and on y, `yaw_deg` on
//!   yaw (the peer computes its own feature and boxes with its true pose).
//! - **Message loss** ([`Perturbation::loss`]): each peer message is dropped with
//!   that probability.
//! - **Compression** ([`Compression`]): the ratio of the feature a peer sends to the
//!   raw backbone map in `f32` (`backbone.out_channels` x H x W x 32 bits). The link
//!   already divides the channels by `compression.ratio` (the 1x1 compression, 8 in
//!   the lite config); the rest is the payload's bits per value: 32 (`F32`), 16
//!   (`F16`, what the agent node sends), 8 (the codec's `I8`) or 4 and 2 (the `I8`
//!   scheme with fewer levels, not a codec dtype). Late fusion sends boxes: nothing
//!   to compress.

use anyhow::{bail, Context as _, Result};
use tch::{Device, Kind, Tensor};
use v2xpnp_models::ModelConfig;
use v2xpnp_msgs::feature::{self, Codec, Dtype, Shape};
use v2xpnp_vocab::Pose2;

/// Gaussian pose noise on each peer message's pose as the ego believes it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PoseNoise {
    /// Standard deviation on x and on y (m).
    pub xy_m: f64,
    /// Standard deviation on yaw (degrees).
    pub yaw_deg: f64,
}

impl PoseNoise {
    /// Parses `M,DEG` (`--pose-noise 0.2,0.2`).
    pub fn parse(s: &str) -> Result<Self> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        let [m, deg] = parts.as_slice() else {
            bail!("--pose-noise {s}: expected M,DEG (metres on x and y, degrees on yaw)");
        };
        let xy_m: f64 = m
            .parse()
            .with_context(|| format!("--pose-noise {s}: metres {m:?}"))?;
        let yaw_deg: f64 = deg
            .parse()
            .with_context(|| format!("--pose-noise {s}: degrees {deg:?}"))?;
        if !(xy_m.is_finite() && xy_m >= 0.0 && yaw_deg.is_finite() && yaw_deg >= 0.0) {
            bail!("--pose-noise {s}: standard deviations must be finite and >= 0");
        }
        Ok(Self { xy_m, yaw_deg })
    }
}

/// Payload precision of the transmitted feature ([`Compression::from_ratio`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Compression {
    /// The `F32` dtype: 32 bits per value.
    F32,
    /// The `F16` dtype (the agent node's): 16 bits.
    F16,
    /// The codec's `I8`: `value = scale * q`, `q` in -127..=127, one scale per map.
    I8,
    /// The `I8` scheme at 4 bits: `q` in -7..=7 (not a codec dtype).
    I4,
    /// The `I8` scheme at 2 bits: `q` in -1..=1 (not a codec dtype).
    I2,
}

impl Compression {
    /// Bits per transmitted value.
    pub fn bits(self) -> u32 {
        match self {
            Self::F32 => 32,
            Self::F16 => 16,
            Self::I8 => 8,
            Self::I4 => 4,
            Self::I2 => 2,
        }
    }

    /// All, from the least compressed.
    pub const ALL: [Compression; 5] = [Self::F32, Self::F16, Self::I8, Self::I4, Self::I2];

    /// The channel ratio of `cfg`'s link: `backbone.out_channels` over the channels
    /// sent.
    pub fn channel_ratio(cfg: &ModelConfig) -> u32 {
        let sent = v2xpnp_models::compress::compressed_channels(cfg).max(1);
        (cfg.backbone.out_channels / sent) as u32
    }

    /// The total ratio to the raw `f32` backbone map: channel ratio x 32 / bits.
    pub fn ratio(self, cfg: &ModelConfig) -> u32 {
        Self::channel_ratio(cfg) * 32 / self.bits()
    }

    /// The precision that gives `ratio` with `cfg`'s link (lite: 8, 16, 32, 64, 128).
    pub fn from_ratio(ratio: u32, cfg: &ModelConfig) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|c| c.ratio(cfg) == ratio)
            .with_context(|| {
                let ok: Vec<String> = Self::ALL
                    .iter()
                    .map(|c| format!("{} ({} bits)", c.ratio(cfg), c.bits()))
                    .collect();
                format!(
                    "--compression {ratio}: this config's link ({} of {} channels) gives {}",
                    v2xpnp_models::compress::compressed_channels(cfg),
                    cfg.backbone.out_channels,
                    ok.join(", ")
                )
            })
    }

    /// The largest `|q|` of the integer schemes.
    fn levels(self) -> Option<f32> {
        match self {
            Self::F32 | Self::F16 => None,
            Self::I8 => Some(127.0),
            Self::I4 => Some(7.0),
            Self::I2 => Some(1.0),
        }
    }
}

/// The communication faults of one evaluation; `Perturbation::default()` is none.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Perturbation {
    /// Link delay (ns).
    pub delay_ns: u64,
    /// How often peers send (ns); 0 means 100 ms (one message per sweep).
    pub send_period_ns: u64,
    /// Pose noise, if any.
    pub pose_noise: Option<PoseNoise>,
    /// Probability that a peer message is lost, in [0, 1].
    pub loss: f64,
    /// The transmitted payload's precision; `None` leaves the features as computed
    /// (`f32`, counted as `F16` + LZ4 messages, the agent node's).
    pub compression: Option<Compression>,
    /// Seed of the noise and loss draws.
    pub seed: u64,
}

/// Sweep stamps within this of a target count as at it (the bag reader's rule).
const STAMP_TOLERANCE_NS: u64 = 5_000_000;

/// Salts of the independent draws.
const SALT_LOSS: u64 = 0x4c4f_5353;
const SALT_X: u64 = 0x504f_5358;
const SALT_Y: u64 = 0x504f_5359;
const SALT_YAW: u64 = 0x5941_5700;

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Perturbation {
    /// Whether it changes nothing.
    pub fn is_none(&self) -> bool {
        self.delay_ns == 0
            && self
                .pose_noise
                .is_none_or(|n| n.xy_m == 0.0 && n.yaw_deg == 0.0)
            && self.loss <= 0.0
            && self.compression.is_none()
    }

    /// `0` means 100 ms.
    fn period_ns(&self) -> u64 {
        if self.send_period_ns == 0 {
            100_000_000
        } else {
            self.send_period_ns
        }
    }

    /// The stamp of the newest message a peer sent at least the delay before the
    /// ego's step `t`, among the sweep stamps `sweeps` (sorted; the ego's, which the
    /// agents share), peers sending at `t - k * send_period` only. `None` when no
    /// sweep is that old.
    pub fn message_stamp(&self, sweeps: &[u64], t: u64) -> Option<u64> {
        if self.delay_ns == 0 {
            return Some(t);
        }
        let period = self.period_ns();
        // The first send stamp at least the delay before t.
        let k = self.delay_ns.div_ceil(period);
        let target = t.checked_sub(k * period)?;
        sweeps
            .iter()
            .copied()
            .filter(|s| s.abs_diff(target) <= STAMP_TOLERANCE_NS)
            .min_by_key(|s| s.abs_diff(target))
    }

    /// A uniform draw in [0, 1) for (`salt`, `agent`, `stamp`).
    fn uniform(&self, salt: u64, agent: usize, stamp: u64) -> f64 {
        let mut h = splitmix64(self.seed ^ salt.wrapping_mul(0x9e37_79b9_7f4a_7c15));
        h = splitmix64(h ^ agent as u64);
        h = splitmix64(h ^ stamp);
        (h >> 11) as f64 / (1u64 << 53) as f64
    }

    /// A standard normal draw for (`salt`, `agent`, `stamp`) (Box-Muller).
    fn normal(&self, salt: u64, agent: usize, stamp: u64) -> f64 {
        let u1 = 1.0 - self.uniform(salt, agent, stamp); // (0, 1]
        let u2 = self.uniform(salt ^ 0xffff_0000, agent, stamp);
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Whether `agent`'s message stamped `stamp` is lost.
    pub fn dropped(&self, agent: usize, stamp: u64) -> bool {
        self.loss > 0.0 && self.uniform(SALT_LOSS, agent, stamp) < self.loss
    }

    /// The pose the ego believes `agent`'s message stamped `stamp` was computed at,
    /// given the true `pose`.
    pub fn believed_pose(&self, agent: usize, stamp: u64, pose: Pose2) -> Pose2 {
        let Some(n) = self.pose_noise else {
            return pose;
        };
        if n.xy_m == 0.0 && n.yaw_deg == 0.0 {
            return pose;
        }
        Pose2 {
            x: pose.x + n.xy_m * self.normal(SALT_X, agent, stamp),
            y: pose.y + n.xy_m * self.normal(SALT_Y, agent, stamp),
            z: pose.z,
            yaw: pose.yaw + n.yaw_deg.to_radians() * self.normal(SALT_YAW, agent, stamp),
        }
    }
}

/// A map point planar-moved by the rigid motion taking `from` onto `to` (what a
/// pose error does to everything placed with the pose).
pub fn moved(p: [f64; 2], from: &Pose2, to: &Pose2) -> [f64; 2] {
    to.to_map(from.to_local(p))
}

/// The values of `values` after the symmetric integer scheme with `|q| <= levels`
/// and one scale per map (`scale = max |v| / levels`; the codec's `I8` at 127).
pub fn quantize(values: &mut [f32], levels: f32) {
    let max = values.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let scale = if max > 0.0 { max / levels } else { 1.0 };
    if !(scale.is_finite() && scale > 0.0) {
        values.iter_mut().for_each(|v| *v = 0.0);
        return;
    }
    for v in values.iter_mut() {
        *v = (*v / scale).round().clamp(-levels, levels) * scale;
    }
}

/// What the receiver decodes of a feature map `feature` (`[C / r, H, W]` or
/// `[1, C / r, H, W]`) sent at `compression`, and the bytes of its one `BevFeature`
/// message (CDR; LZ4 payload). `F32`, `F16` and `I8` go through the link's codec
/// ([`v2xpnp_msgs::feature::encode`], then `decode`); 4 and 2 bits are quantized
/// here and their codes packed (`bits` each, little-endian in bytes) into an LZ4
/// payload of the same message.
pub fn transmit(feature: &Tensor, compression: Compression) -> Result<(Tensor, usize)> {
    let device = feature.device();
    let size = feature.size();
    let mut values: Vec<f32> = Vec::<f32>::try_from(
        feature
            .to_device(Device::Cpu)
            .to_kind(Kind::Float)
            .reshape([-1]),
    )?;
    let (h, w) = (size[size.len() - 2] as u32, size[size.len() - 1] as u32);
    let shape = Shape {
        frames: 1,
        channels: (values.len() / (h as usize * w as usize)) as u32,
        height: h,
        width: w,
    };
    // A 1 m grid of the map's size: the header only has to be valid.
    let mut msg = v2xpnp_msgs::v2xpnp_msgs::BevFeature {
        frame_stamps: vec![Default::default()],
        frame_poses: vec![Default::default()],
        x_min_m: 0.0,
        x_max_m: w as f32,
        y_min_m: 0.0,
        y_max_m: h as f32,
        resolution_m: 1.0,
        history_frames: 1,
        ..Default::default()
    };
    let dtype = match compression {
        Compression::F32 => Dtype::F32,
        Compression::F16 => Dtype::F16,
        Compression::I8 | Compression::I4 | Compression::I2 => Dtype::I8,
    };
    feature::encode(&mut msg, shape, &values, dtype, Codec::Lz4)?;
    match compression {
        Compression::F32 | Compression::F16 | Compression::I8 => {
            values = feature::decode(&msg)?.values;
        }
        Compression::I4 | Compression::I2 => {
            let levels = compression.levels().unwrap_or(1.0);
            quantize(&mut values, levels);
            let bits = compression.bits() as usize;
            let max = values.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            let scale = if max > 0.0 { max / levels } else { 1.0 };
            let mut packed = vec![0u8; (values.len() * bits).div_ceil(8)];
            let mask = (1u32 << bits) - 1;
            for (i, v) in values.iter().enumerate() {
                let q = (v / scale).round() as i32 as u32 & mask;
                let bit = i * bits;
                packed[bit / 8] |= (q << (bit % 8)) as u8;
            }
            msg.raw_size = packed.len() as u32;
            msg.scale = scale;
            msg.payload = lz4_flex::block::compress_prepend_size(&packed);
        }
    }
    let bytes = v2xpnp_msgs::cdr::encode(&msg)?.len();
    let out = Tensor::f_from_slice(&values)?
        .f_view(size.as_slice())?
        .f_to_device(device)?;
    Ok((out, bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn pose(x: f64, y: f64, yaw: f64) -> Pose2 {
        Pose2 { x, y, z: 1.0, yaw }
    }

    #[test]
    fn delay_picks_the_newest_message_at_least_that_old() {
        let sweeps: Vec<u64> = (0..=20).map(|k| 10_000 * MS + k * 100 * MS).collect();
        let t = 12_000 * MS;
        let at = |delay_ms: u64, period_ms: u64| {
            Perturbation {
                delay_ns: delay_ms * MS,
                send_period_ns: period_ms * MS,
                ..Default::default()
            }
            .message_stamp(&sweeps, t)
            .map(|s| (t - s) / MS)
        };
        assert_eq!(at(0, 0), Some(0));
        assert_eq!(at(100, 0), Some(100));
        assert_eq!(at(150, 0), Some(200));
        assert_eq!(at(300, 0), Some(300));
        assert_eq!(at(500, 0), Some(500));
        // Peers on the nodes' 2 Hz grid: any delay up to 500 ms is a step old.
        assert_eq!(at(100, 500), Some(500));
        assert_eq!(at(501, 500), Some(1000));
        // Before the first sweep: no message.
        assert_eq!(at(2_100, 0), None);
        // A missing sweep at the send stamp: nothing sent then.
        let gap: Vec<u64> = sweeps
            .iter()
            .copied()
            .filter(|&s| s != 11_900 * MS)
            .collect();
        let p = Perturbation {
            delay_ns: 100 * MS,
            ..Default::default()
        };
        assert_eq!(p.message_stamp(&gap, t), None);
        // Stamps a few ms off the grid still match (the reader's 5 ms).
        let jitter: Vec<u64> = sweeps.iter().map(|s| s + 3 * MS).collect();
        assert_eq!(
            p.message_stamp(&jitter, t + 3 * MS),
            Some(11_903 * MS),
            "{jitter:?}"
        );
    }

    #[test]
    fn no_perturbation_changes_nothing() {
        let p = Perturbation::default();
        assert!(p.is_none());
        let q = pose(3.0, -2.0, 0.4);
        assert_eq!(p.believed_pose(2, 77, q), q);
        assert!(!p.dropped(2, 77));
        assert_eq!(p.message_stamp(&[5, 77], 77), Some(77));
        let zero = Perturbation {
            pose_noise: Some(PoseNoise::parse("0,0").unwrap()),
            seed: 9,
            ..Default::default()
        };
        assert!(zero.is_none());
        assert_eq!(zero.believed_pose(2, 77, q), q);
    }

    #[test]
    fn pose_noise_is_deterministic_per_seed_and_has_its_std() {
        let noise = PoseNoise::parse("0.5, 1.0").unwrap();
        assert_eq!(
            noise,
            PoseNoise {
                xy_m: 0.5,
                yaw_deg: 1.0
            }
        );
        let p = |seed| Perturbation {
            pose_noise: Some(noise),
            seed,
            ..Default::default()
        };
        let q = pose(10.0, 20.0, 0.3);
        let a = p(1).believed_pose(3, 1_000, q);
        assert_eq!(a, p(1).believed_pose(3, 1_000, q), "same seed, same draw");
        assert_ne!(a, p(2).believed_pose(3, 1_000, q), "another seed");
        assert_ne!(a, p(1).believed_pose(4, 1_000, q), "another agent");
        assert_ne!(a, p(1).believed_pose(3, 1_100, q), "another message");
        assert_eq!(a.z, q.z);
        // The draws' spread over many messages.
        let n = 4_000;
        let (mut sx, mut sy, mut syaw, mut mx) = (0.0, 0.0, 0.0, 0.0);
        for k in 0..n {
            let b = p(7).believed_pose(1, k * 100 * MS, q);
            mx += b.x - q.x;
            sx += (b.x - q.x).powi(2);
            sy += (b.y - q.y).powi(2);
            syaw += (b.yaw - q.yaw).to_degrees().powi(2);
        }
        let n = n as f64;
        assert!((mx / n).abs() < 0.05, "mean {}", mx / n);
        for (what, var, want) in [("x", sx, 0.5), ("y", sy, 0.5), ("yaw", syaw, 1.0)] {
            let std = (var / n).sqrt();
            assert!((std - want).abs() < 0.05 * want, "{what}: std {std}");
        }
        assert!(PoseNoise::parse("0.2").is_err());
        assert!(PoseNoise::parse("-1,0").is_err());
    }

    #[test]
    fn loss_drops_that_share_of_messages_the_same_for_every_method() {
        let p = |loss, seed| Perturbation {
            loss,
            seed,
            ..Default::default()
        };
        let count = |loss, seed| {
            (0..10_000u64)
                .filter(|k| p(loss, seed).dropped((k % 4) as usize, k * 100 * MS))
                .count()
        };
        assert_eq!(count(0.0, 1), 0);
        assert_eq!(count(1.0, 1), 10_000);
        let c = count(0.3, 1);
        assert!((2_800..3_200).contains(&c), "{c}");
        assert_eq!(c, count(0.3, 1));
        assert_ne!(c, count(0.3, 2));
        // A higher loss drops a superset (the same draw, another threshold).
        for k in 0..1_000u64 {
            if p(0.1, 5).dropped(1, k) {
                assert!(p(0.4, 5).dropped(1, k));
            }
        }
    }

    #[test]
    fn moved_points_follow_the_pose_error() {
        let from = pose(10.0, 0.0, 0.0);
        let to = pose(11.0, 0.0, std::f64::consts::FRAC_PI_2);
        // A point 2 m ahead of `from` is 2 m ahead of `to`, i.e. to its +y.
        let p = moved([12.0, 0.0], &from, &to);
        assert!(
            (p[0] - 11.0).abs() < 1e-9 && (p[1] - 2.0).abs() < 1e-9,
            "{p:?}"
        );
        assert_eq!(moved([3.0, 4.0], &from, &from), [3.0, 4.0]);
    }

    #[test]
    fn compression_ratios_are_channels_times_bits() {
        let cfg = ModelConfig::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/configs/lite.yaml"),
        )
        .unwrap();
        assert_eq!(Compression::channel_ratio(&cfg), 8);
        let ratios: Vec<u32> = Compression::ALL.iter().map(|c| c.ratio(&cfg)).collect();
        assert_eq!(ratios, vec![8, 16, 32, 64, 128]);
        assert_eq!(Compression::from_ratio(32, &cfg).unwrap(), Compression::I8);
        let err = Compression::from_ratio(24, &cfg).unwrap_err().to_string();
        assert!(
            err.contains("8 (32 bits)") && err.contains("128 (2 bits)"),
            "{err}"
        );
    }

    #[test]
    fn transmit_keeps_f32_rounds_f16_and_quantizes_fewer_bits() {
        let values: Vec<f32> = (0..2 * 4 * 8)
            .map(|i| ((i as f32) * 0.37).sin() * 3.0)
            .collect();
        let t = Tensor::from_slice(&values).view([1, 2, 4, 8]);
        let back = |c| {
            let (x, bytes) = transmit(&t, c).unwrap();
            assert_eq!(x.size(), vec![1, 2, 4, 8]);
            (Vec::<f32>::try_from(x.reshape([-1])).unwrap(), bytes)
        };
        let (f32s, b32) = back(Compression::F32);
        assert_eq!(f32s, values);
        let (f16s, b16) = back(Compression::F16);
        for (a, b) in f16s.iter().zip(&values) {
            assert!((a - b).abs() <= 3.0 / 1024.0, "{a} {b}");
        }
        assert_ne!(f16s, values);
        let mut last_err = 0.0f32;
        let mut last_bytes = b16;
        for (c, levels) in [
            (Compression::I8, 127.0),
            (Compression::I4, 7.0),
            (Compression::I2, 1.0),
        ] {
            let (q, bytes) = back(c);
            let step = values.iter().fold(0.0f32, |m, v| m.max(v.abs())) / levels;
            let mut distinct: Vec<i32> = Vec::new();
            let mut err = 0.0f32;
            for (a, b) in q.iter().zip(&values) {
                assert!((a - b).abs() <= step / 2.0 + 1e-5, "{c:?}: {a} {b}");
                let k = (a / step).round() as i32;
                assert!(k.abs() <= levels as i32);
                if !distinct.contains(&k) {
                    distinct.push(k);
                }
                err = err.max((a - b).abs());
            }
            assert!(distinct.len() <= 2 * levels as usize + 1);
            assert!(err >= last_err, "{c:?}: coarser, larger error");
            last_err = err;
            assert!(bytes <= last_bytes + 16, "{c:?}: {bytes} > {last_bytes}");
            last_bytes = bytes;
        }
        assert!(b32 > b16);
        // An all-zero map stays zero.
        let z = Tensor::zeros([2, 4, 8], (Kind::Float, Device::Cpu));
        for c in Compression::ALL {
            let (x, _) = transmit(&z, c).unwrap();
            assert_eq!(f64::try_from(x.abs().sum(Kind::Double)).unwrap(), 0.0);
        }
    }
}
