//! The payload of `v2xpnp_msgs/BevFeature`: a row-major `f32` feature map
//! `[frames, channels, height, width]` quantized and compressed for the link, and
//! decoded back with every declared size checked.
//!
//! - **communication** ([`Communication`]): `ONE_STEP` carries one map (the sender's
//!   history fused by its temporal attention); `MULTI_STEP` carries one map per
//!   frame the sender has of its last `history_frames` steps, oldest first, each with
//!   its own stamp (`frame_stamps`) and pose (`frame_poses`); the newest is the
//!   header's stamp and `pose`.
//! - **dtype** ([`Dtype`]): `F16` (the default: IEEE half, round to nearest even),
//!   `F32`, or `I8` with one symmetric scale per message (`value = scale * int8`,
//!   `scale = max |value| / 127`, `1.0` for an all-zero map; `BevFeature.scale`).
//!   Elements are little-endian.
//! - **codec** ([`Codec`]): `LZ4` (the default) is one LZ4 *block* (lz4_flex
//!   `block` format, not the LZ4 frame format) preceded by the uncompressed size as a
//!   little-endian `u32` (lz4_flex `compress_prepend_size`, the layout of
//!   `lz4.block.compress(store_size=True)` in Python); `NONE` is the raw elements.
//! - `raw_size` is the size after decompression:
//!   `frames * channels * height * width * element size`.
//!
//! [`encode`] fills the payload fields of a message whose identity, stamps, poses and
//! grid the caller set; [`decode`] runs [`validate`] (everything but the payload
//! bytes) and then decompresses and converts, refusing a payload that does not
//! decompress to exactly `raw_size` bytes or that holds a non-finite value. Every
//! failure is a [`FeatureError`] naming the field and the values.
//!
//! A receiver that knows its link (the fusion node) calls [`decode_expecting`]
//! instead: the declared shape must be the link's ([`Expected`]) and the payload no
//! longer than its raw size compresses to at worst, checked on the header before
//! anything is allocated or decompressed ([`check_expected`]). [`decode`] alone
//! accepts any shape up to [`MAX_RAW_SIZE`] (bag tools).
//!
//! ```
//! use v2xpnp_msgs::builtin_interfaces::Time;
//! use v2xpnp_msgs::feature::{decode, encode, Codec, Dtype, Shape};
//! use v2xpnp_msgs::geometry_msgs::Pose;
//! use v2xpnp_msgs::std_msgs::Header;
//! use v2xpnp_msgs::v2xpnp_msgs::BevFeature;
//!
//! let mut msg = BevFeature {
//!     header: Header::new(Time::from_nanos(5), "cav1/base_link"),
//!     x_min_m: -4.0, x_max_m: 4.0, y_min_m: -2.0, y_max_m: 2.0, resolution_m: 1.0,
//!     channels_full: 4, history_frames: 1,
//!     frame_stamps: vec![Time::from_nanos(5)],
//!     frame_poses: vec![Pose::default()],
//!     ..Default::default()
//! };
//! let shape = Shape { frames: 1, channels: 2, height: 4, width: 8 };
//! let values: Vec<f32> = (0..shape.len()).map(|i| i as f32 * 0.25).collect();
//! encode(&mut msg, shape, &values, Dtype::F16, Codec::Lz4)?;
//! assert_eq!(msg.raw_size, 2 * 64);
//! let back = decode(&msg)?;
//! assert_eq!(back.shape, shape);
//! assert_eq!(back.values, values); // quarters are exact in f16
//! # Ok::<(), v2xpnp_msgs::feature::FeatureError>(())
//! ```

use serde::{Deserialize, Serialize};

use crate::geometry_msgs::Pose;
use crate::v2xpnp_msgs::BevFeature;

/// The largest `raw_size` accepted (256 MiB): a corrupt header cannot make a
/// receiver allocate more.
pub const MAX_RAW_SIZE: u64 = 256 << 20;

/// What a message's maps are: one fused map per step, or one map per frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Communication {
    /// One map per step: the sender fuses its history (the default, the product).
    #[default]
    OneStep,
    /// Every frame's own map: the receiver fuses time (for comparison).
    MultiStep,
}

impl Communication {
    /// The `BevFeature.COMMUNICATION_*` code.
    pub fn code(self) -> u8 {
        match self {
            Communication::OneStep => BevFeature::COMMUNICATION_ONE_STEP,
            Communication::MultiStep => BevFeature::COMMUNICATION_MULTI_STEP,
        }
    }
    /// The communication of a `BevFeature.COMMUNICATION_*` code.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            BevFeature::COMMUNICATION_ONE_STEP => Some(Communication::OneStep),
            BevFeature::COMMUNICATION_MULTI_STEP => Some(Communication::MultiStep),
            _ => None,
        }
    }
    /// Its parameter spelling: `one_step` or `multi_step`.
    pub fn name(self) -> &'static str {
        match self {
            Communication::OneStep => "one_step",
            Communication::MultiStep => "multi_step",
        }
    }
}

impl std::fmt::Display for Communication {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Element type of the payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Dtype {
    /// IEEE single precision.
    F32,
    /// IEEE half precision (the default).
    #[default]
    F16,
    /// Signed bytes times `scale`.
    I8,
}

impl Dtype {
    /// The `BevFeature.DTYPE_*` code.
    pub fn code(self) -> u8 {
        match self {
            Dtype::F32 => BevFeature::DTYPE_F32,
            Dtype::F16 => BevFeature::DTYPE_F16,
            Dtype::I8 => BevFeature::DTYPE_I8,
        }
    }
    /// The dtype of a `BevFeature.DTYPE_*` code.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            BevFeature::DTYPE_F32 => Some(Dtype::F32),
            BevFeature::DTYPE_F16 => Some(Dtype::F16),
            BevFeature::DTYPE_I8 => Some(Dtype::I8),
            _ => None,
        }
    }
    /// Bytes per element.
    pub fn size(self) -> usize {
        match self {
            Dtype::F32 => 4,
            Dtype::F16 => 2,
            Dtype::I8 => 1,
        }
    }
}

/// Compression of the payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Codec {
    /// The elements as they are.
    None,
    /// One LZ4 block after its uncompressed size (`u32`, little-endian); the default.
    #[default]
    Lz4,
}

impl Codec {
    /// The `BevFeature.CODEC_*` code.
    pub fn code(self) -> u8 {
        match self {
            Codec::None => BevFeature::CODEC_NONE,
            Codec::Lz4 => BevFeature::CODEC_LZ4,
        }
    }
    /// The codec of a `BevFeature.CODEC_*` code.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            BevFeature::CODEC_NONE => Some(Codec::None),
            BevFeature::CODEC_LZ4 => Some(Codec::Lz4),
            _ => None,
        }
    }
}

/// `[frames, channels, height, width]` of a feature map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shape {
    /// Maps (1 for one-step communication).
    pub frames: u32,
    /// Channels per map (after compression).
    pub channels: u32,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
}

impl Shape {
    /// Number of values.
    pub fn len(&self) -> usize {
        self.frames as usize * self.channels as usize * self.height as usize * self.width as usize
    }
    /// Whether it holds no value.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn len_u64(&self) -> u64 {
        u64::from(self.frames)
            * u64::from(self.channels)
            * u64::from(self.height)
            * u64::from(self.width)
    }
    /// The shape a message declares.
    pub fn of(msg: &BevFeature) -> Self {
        Self {
            frames: msg.frames,
            channels: msg.channels,
            height: msg.height,
            width: msg.width,
        }
    }
}

/// A decoded feature map.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureMap {
    /// Its shape.
    pub shape: Shape,
    /// Row-major `[frames, channels, height, width]` values, all finite.
    pub values: Vec<f32>,
}

/// Why a feature cannot be encoded or decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeatureError {
    /// `dtype` is none of the `DTYPE_*` codes.
    #[error("unknown dtype {0} (expected 0 F32, 1 F16 or 2 I8)")]
    UnknownDtype(u8),
    /// `codec` is none of the `CODEC_*` codes.
    #[error("unknown codec {0} (expected 0 NONE or 1 LZ4)")]
    UnknownCodec(u8),
    /// `communication` is none of the `COMMUNICATION_*` codes.
    #[error("unknown communication {0} (expected 0 ONE_STEP or 1 MULTI_STEP)")]
    UnknownCommunication(u8),
    /// A one-step message with other than one map.
    #[error("frames {0}: one-step communication carries one map")]
    OneStepFrames(u32),
    /// A size field is zero.
    #[error("`{field}` is 0: a feature map needs at least one {field}")]
    ZeroSize {
        /// The field.
        field: &'static str,
    },
    /// The declared sizes do not multiply to `raw_size`.
    #[error(
        "raw_size {raw_size} does not match frames {frames} x channels {channels} x height \
         {height} x width {width} x {elem} bytes = {expected}"
    )]
    RawSizeMismatch {
        /// Declared `raw_size`.
        raw_size: u32,
        /// What the shape and dtype give.
        expected: u64,
        /// `frames`.
        frames: u32,
        /// `channels`.
        channels: u32,
        /// `height`.
        height: u32,
        /// `width`.
        width: u32,
        /// Element size.
        elem: usize,
    },
    /// The map is larger than [`MAX_RAW_SIZE`] (or than a `u32` can declare).
    #[error("a feature of {bytes} bytes exceeds the limit of {limit} bytes")]
    TooLarge {
        /// Its size.
        bytes: u64,
        /// The limit.
        limit: u64,
    },
    /// The declared map shape is not the one the receiver's link carries
    /// ([`decode_expecting`]).
    #[error(
        "maps of {channels} x {height} x {width} (frames {frames}), the receiver expects \
         {} x {} x {} (frames 1 to {})",
        expected.channels, expected.height, expected.width, expected.max_frames
    )]
    UnexpectedShape {
        /// Declared `frames`.
        frames: u32,
        /// Declared `channels`.
        channels: u32,
        /// Declared `height`.
        height: u32,
        /// Declared `width`.
        width: u32,
        /// What the receiver takes.
        expected: Expected,
    },
    /// The payload is longer than its declared size can compress to
    /// ([`decode_expecting`]).
    #[error("payload of {len} bytes exceeds the {limit} bytes a raw_size of {raw_size} can take")]
    PayloadTooLarge {
        /// Bytes present.
        len: usize,
        /// The most a payload of this raw size may hold.
        limit: usize,
        /// `raw_size`.
        raw_size: u32,
    },
    /// `frame_stamps` has not one stamp per frame.
    #[error("frame_stamps has {stamps} entries for {frames} frames")]
    FrameStamps {
        /// Entries.
        stamps: usize,
        /// `frames`.
        frames: u32,
    },
    /// `frame_poses` has not one pose per frame.
    #[error("frame_poses has {poses} entries for {frames} frames")]
    FramePoses {
        /// Entries.
        poses: usize,
        /// `frames`.
        frames: u32,
    },
    /// `frame_stamps` is not strictly increasing.
    #[error("frame_stamps[{index}] = {stamp_ns} ns is not after frame_stamps[{}] = {previous_ns} ns (oldest first)", index - 1)]
    FrameOrder {
        /// The first entry out of order (>= 1).
        index: usize,
        /// Its stamp.
        stamp_ns: i64,
        /// The entry before it.
        previous_ns: i64,
    },
    /// The newest frame is not the header's stamp.
    #[error("the last of frame_stamps ({newest_ns} ns) is not header.stamp ({header_ns} ns)")]
    NewestFrame {
        /// The last entry of `frame_stamps`.
        newest_ns: i64,
        /// `header.stamp`.
        header_ns: i64,
    },
    /// More frames than history.
    #[error("frames {frames} exceeds history_frames {history_frames}")]
    Frames {
        /// `frames`.
        frames: u32,
        /// `history_frames`.
        history_frames: u32,
    },
    /// The grid geometry is not finite and positive, or disagrees with the size.
    #[error("invalid grid: {0}")]
    Grid(String),
    /// The pose is not finite or its quaternion is not a unit one.
    #[error("invalid pose: {0}")]
    Pose(String),
    /// `scale` is not finite and positive (I8).
    #[error("scale {0} of an I8 payload is not finite and positive")]
    Scale(f32),
    /// The uncompressed payload has the wrong length.
    #[error("payload of {len} bytes, expected raw_size {raw_size} (codec NONE)")]
    PayloadLength {
        /// Bytes present.
        len: usize,
        /// `raw_size`.
        raw_size: u32,
    },
    /// An LZ4 payload too short for its size prefix.
    #[error("LZ4 payload of {len} bytes is shorter than its 4-byte size prefix")]
    Truncated {
        /// Bytes present.
        len: usize,
    },
    /// The LZ4 size prefix disagrees with `raw_size`.
    #[error("LZ4 size prefix {prefix} does not match raw_size {raw_size}")]
    PrefixMismatch {
        /// The prefix.
        prefix: u32,
        /// `raw_size`.
        raw_size: u32,
    },
    /// The LZ4 block is corrupt or truncated.
    #[error("LZ4 block does not decompress: {0}")]
    Decompress(String),
    /// The LZ4 block decompressed to fewer bytes than declared.
    #[error("LZ4 block decompressed to {got} bytes, raw_size is {raw_size}")]
    DecompressedLength {
        /// Bytes produced.
        got: usize,
        /// `raw_size`.
        raw_size: u32,
    },
    /// A value is NaN or infinite.
    #[error("value {index} is {value} (every value must be finite)")]
    NonFinite {
        /// Row-major index.
        index: usize,
        /// The value.
        value: f32,
    },
    /// `values` does not fit the shape (encoding).
    #[error("{values} values for a shape of {expected}")]
    ValueCount {
        /// Values given.
        values: usize,
        /// What the shape holds.
        expected: usize,
    },
    /// A value does not fit in f16 (encoding).
    #[error("value {index} = {value} overflows f16 (|x| > 65504)")]
    F16Overflow {
        /// Row-major index.
        index: usize,
        /// The value.
        value: f32,
    },
}

/// What a receiver takes: the link's map shape and the most frames per message. A
/// message is checked against it ([`check_expected`]) before anything is allocated
/// or decompressed, so a header that claims a huge map costs nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Expected {
    /// Channels per map (the link's, after compression).
    pub channels: u32,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Most maps per message (1 for one-step communication, the history length for
    /// multi-step).
    pub max_frames: u32,
}

impl Expected {
    /// The largest `raw_size` a message may declare (F32, `max_frames` maps).
    pub fn max_raw_size(&self) -> u64 {
        Shape {
            frames: self.max_frames,
            channels: self.channels,
            height: self.height,
            width: self.width,
        }
        .len_u64()
            * Dtype::F32.size() as u64
    }
    /// The largest payload a message may carry: its LZ4 worst case of
    /// [`Expected::max_raw_size`] plus the size prefix. With the rest of a message
    /// (frame stamps and poses, at most `max_frames` each, and strings) it bounds
    /// what a receiver should accept on the wire: [`Expected::max_message_bytes`].
    pub fn max_payload_bytes(&self) -> usize {
        max_payload_for(self.max_raw_size().min(MAX_RAW_SIZE) as usize)
    }
    /// A bound on a whole message's CDR size: the payload bound, 56 bytes of stamp
    /// and pose per frame, and 64 KiB for the header, ids and grid.
    pub fn max_message_bytes(&self) -> usize {
        self.max_payload_bytes() + self.max_frames as usize * (8 + 56) + (64 << 10)
    }
}

/// The most bytes a payload declaring `raw_size` may hold: `raw_size` itself for
/// CODEC_NONE, LZ4's worst case plus the 4-byte prefix for LZ4.
fn max_payload_for(raw_size: usize) -> usize {
    4 + lz4_flex::block::get_maximum_output_size(raw_size)
}

/// Checks `msg`'s declared sizes against what the receiver takes (`expected`) and
/// then [`validate`]s it, touching nothing but the header: the shape must be the
/// link's (`channels` x `height` x `width`, 1 to `max_frames` maps), and the payload
/// no longer than its `raw_size` compresses to at worst (exactly `raw_size` for
/// CODEC_NONE; a longer LZ4 block is refused by its length alone).
///
/// # Errors
///
/// [`FeatureError::UnexpectedShape`], [`FeatureError::PayloadTooLarge`], or what
/// [`validate`] finds.
pub fn check_expected(
    msg: &BevFeature,
    expected: &Expected,
) -> Result<(Dtype, Codec), FeatureError> {
    let shape = Shape::of(msg);
    if (shape.channels, shape.height, shape.width)
        != (expected.channels, expected.height, expected.width)
        || shape.frames == 0
        || shape.frames > expected.max_frames
    {
        return Err(FeatureError::UnexpectedShape {
            frames: shape.frames,
            channels: shape.channels,
            height: shape.height,
            width: shape.width,
            expected: *expected,
        });
    }
    let (dtype, codec) = validate(msg)?;
    let limit = match codec {
        Codec::None => msg.raw_size as usize,
        Codec::Lz4 => max_payload_for(msg.raw_size as usize),
    };
    if msg.payload.len() > limit {
        return Err(FeatureError::PayloadTooLarge {
            len: msg.payload.len(),
            limit,
            raw_size: msg.raw_size,
        });
    }
    Ok((dtype, codec))
}

/// [`decode`] for a receiver that knows what it takes: [`check_expected`] first, so
/// a message declaring another shape or carrying an oversized payload is refused
/// before any allocation or decompression. What the fusion node and the demo use.
///
/// # Errors
///
/// As [`check_expected`] and [`decode`].
pub fn decode_expecting(msg: &BevFeature, expected: &Expected) -> Result<FeatureMap, FeatureError> {
    check_expected(msg, expected)?;
    decode(msg)
}

/// Checks everything of a message but its payload bytes: dtype, codec and
/// communication known, sizes non-zero and multiplying to `raw_size`, one map for
/// one-step communication and at most `history_frames`, one stamp and one pose per
/// frame, stamps strictly increasing up to `header.stamp`, a finite grid consistent
/// with `height` x `width`, finite poses with unit quaternions (the last of
/// `frame_poses` equal to `pose`), and a finite positive scale for `I8`.
///
/// # Errors
///
/// The first problem found, as a [`FeatureError`].
pub fn validate(msg: &BevFeature) -> Result<(Dtype, Codec), FeatureError> {
    let dtype = Dtype::from_code(msg.dtype).ok_or(FeatureError::UnknownDtype(msg.dtype))?;
    let codec = Codec::from_code(msg.codec).ok_or(FeatureError::UnknownCodec(msg.codec))?;
    let communication = Communication::from_code(msg.communication)
        .ok_or(FeatureError::UnknownCommunication(msg.communication))?;
    let shape = Shape::of(msg);
    for (field, v) in [
        ("frames", shape.frames),
        ("channels", shape.channels),
        ("height", shape.height),
        ("width", shape.width),
    ] {
        if v == 0 {
            return Err(FeatureError::ZeroSize { field });
        }
    }
    let expected = shape.len_u64() * dtype.size() as u64;
    if expected > MAX_RAW_SIZE {
        return Err(FeatureError::TooLarge {
            bytes: expected,
            limit: MAX_RAW_SIZE,
        });
    }
    if u64::from(msg.raw_size) != expected {
        return Err(FeatureError::RawSizeMismatch {
            raw_size: msg.raw_size,
            expected,
            frames: shape.frames,
            channels: shape.channels,
            height: shape.height,
            width: shape.width,
            elem: dtype.size(),
        });
    }
    if msg.frame_stamps.len() != shape.frames as usize {
        return Err(FeatureError::FrameStamps {
            stamps: msg.frame_stamps.len(),
            frames: shape.frames,
        });
    }
    if communication == Communication::OneStep && shape.frames != 1 {
        return Err(FeatureError::OneStepFrames(shape.frames));
    }
    if shape.frames > msg.history_frames.max(1) {
        return Err(FeatureError::Frames {
            frames: shape.frames,
            history_frames: msg.history_frames,
        });
    }
    if msg.frame_poses.len() != shape.frames as usize {
        return Err(FeatureError::FramePoses {
            poses: msg.frame_poses.len(),
            frames: shape.frames,
        });
    }
    validate_stamps(msg)?;
    validate_grid(msg)?;
    validate_pose(&msg.pose, "pose")?;
    for (i, p) in msg.frame_poses.iter().enumerate() {
        validate_pose(p, &format!("frame_poses[{i}]"))?;
    }
    if let Some(newest) = msg.frame_poses.last() {
        if !same_pose(newest, &msg.pose) {
            return Err(FeatureError::Pose(format!(
                "the last of frame_poses {:?} is not pose {:?}",
                newest, msg.pose
            )));
        }
    }
    if dtype == Dtype::I8 && !(msg.scale.is_finite() && msg.scale > 0.0) {
        return Err(FeatureError::Scale(msg.scale));
    }
    Ok((dtype, codec))
}

fn validate_grid(msg: &BevFeature) -> Result<(), FeatureError> {
    let g = [
        ("x_min_m", msg.x_min_m),
        ("x_max_m", msg.x_max_m),
        ("y_min_m", msg.y_min_m),
        ("y_max_m", msg.y_max_m),
        ("resolution_m", msg.resolution_m),
    ];
    if let Some((name, v)) = g.iter().find(|(_, v)| !v.is_finite()) {
        return Err(FeatureError::Grid(format!("{name} is {v}")));
    }
    if msg.resolution_m <= 0.0 {
        return Err(FeatureError::Grid(format!(
            "resolution_m {} is not positive",
            msg.resolution_m
        )));
    }
    for (axis, lo, hi, cells, name) in [
        ("x", msg.x_min_m, msg.x_max_m, msg.width, "width"),
        ("y", msg.y_min_m, msg.y_max_m, msg.height, "height"),
    ] {
        if hi <= lo {
            return Err(FeatureError::Grid(format!(
                "{axis} range [{lo}, {hi}] is empty"
            )));
        }
        let n = f64::from(hi - lo) / f64::from(msg.resolution_m);
        if (n - f64::from(cells)).abs() > 0.5 {
            return Err(FeatureError::Grid(format!(
                "{axis} range [{lo}, {hi}] at {} m is {n:.2} cells, {name} is {cells}",
                msg.resolution_m
            )));
        }
    }
    Ok(())
}

/// Oldest first, strictly increasing, the newest the header's stamp.
fn validate_stamps(msg: &BevFeature) -> Result<(), FeatureError> {
    let stamps: Vec<i64> = msg.frame_stamps.iter().map(|t| t.as_nanos()).collect();
    for (i, w) in stamps.windows(2).enumerate() {
        if w[1] <= w[0] {
            return Err(FeatureError::FrameOrder {
                index: i + 1,
                stamp_ns: w[1],
                previous_ns: w[0],
            });
        }
    }
    let header_ns = msg.header.stamp.as_nanos();
    match stamps.last() {
        Some(&newest_ns) if newest_ns != header_ns => Err(FeatureError::NewestFrame {
            newest_ns,
            header_ns,
        }),
        _ => Ok(()),
    }
}

fn validate_pose(pose: &Pose, name: &str) -> Result<(), FeatureError> {
    let p = &pose.position;
    let q = &pose.orientation;
    let all = [p.x, p.y, p.z, q.x, q.y, q.z, q.w];
    if all.iter().any(|v| !v.is_finite()) {
        return Err(FeatureError::Pose(format!(
            "{name}: non-finite position ({}, {}, {}) or orientation ({}, {}, {}, {})",
            p.x, p.y, p.z, q.x, q.y, q.z, q.w
        )));
    }
    let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(FeatureError::Pose(format!(
            "{name}: orientation quaternion has norm {norm}, not 1"
        )));
    }
    Ok(())
}

/// The same pose up to rounding (1e-6 in metres and in quaternion components): the
/// newest frame's pose is the header's.
fn same_pose(a: &Pose, b: &Pose) -> bool {
    let (p, q) = (&a.position, &b.position);
    let (r, s) = (&a.orientation, &b.orientation);
    [p.x - q.x, p.y - q.y, p.z - q.z]
        .iter()
        .all(|d| d.abs() <= 1e-6)
        && [r.x - s.x, r.y - s.y, r.z - s.z, r.w - s.w]
            .iter()
            .all(|d| d.abs() <= 1e-6)
}

/// Quantizes and compresses `values` (row-major `shape`) into `msg`'s payload fields:
/// `frames`, `channels`, `height`, `width`, `dtype`, `scale`, `codec`, `raw_size` and
/// `payload`. Identity, communication, stamps, poses and grid are the caller's.
///
/// # Errors
///
/// [`FeatureError::ValueCount`] when `values` does not fill `shape`,
/// [`FeatureError::NonFinite`] for a NaN or infinite value,
/// [`FeatureError::F16Overflow`] for a value beyond f16, [`FeatureError::ZeroSize`]
/// and [`FeatureError::TooLarge`] for unusable shapes.
pub fn encode(
    msg: &mut BevFeature,
    shape: Shape,
    values: &[f32],
    dtype: Dtype,
    codec: Codec,
) -> Result<(), FeatureError> {
    if values.len() != shape.len() {
        return Err(FeatureError::ValueCount {
            values: values.len(),
            expected: shape.len(),
        });
    }
    for (field, v) in [
        ("frames", shape.frames),
        ("channels", shape.channels),
        ("height", shape.height),
        ("width", shape.width),
    ] {
        if v == 0 {
            return Err(FeatureError::ZeroSize { field });
        }
    }
    let bytes = shape.len_u64() * dtype.size() as u64;
    if bytes > MAX_RAW_SIZE {
        return Err(FeatureError::TooLarge {
            bytes,
            limit: MAX_RAW_SIZE,
        });
    }
    if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(FeatureError::NonFinite { index, value });
    }
    let mut scale = 1.0f32;
    let raw: Vec<u8> = match dtype {
        Dtype::F32 => values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        Dtype::F16 => {
            let mut out = Vec::with_capacity(values.len() * 2);
            for (index, &value) in values.iter().enumerate() {
                let h = f32_to_f16(value);
                if h & 0x7c00 == 0x7c00 {
                    return Err(FeatureError::F16Overflow { index, value });
                }
                out.extend_from_slice(&h.to_le_bytes());
            }
            out
        }
        Dtype::I8 => {
            let max = values.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            if max > 0.0 {
                scale = max / 127.0;
            }
            if !(scale.is_finite() && scale > 0.0) {
                // max / 127 underflowed (subnormal inputs): keep zeros.
                scale = 1.0;
            }
            values
                .iter()
                .map(|v| (v / scale).round().clamp(-127.0, 127.0) as i8 as u8)
                .collect()
        }
    };
    msg.frames = shape.frames;
    msg.channels = shape.channels;
    msg.height = shape.height;
    msg.width = shape.width;
    msg.dtype = dtype.code();
    msg.scale = scale;
    msg.codec = codec.code();
    msg.raw_size = raw.len() as u32;
    msg.payload = match codec {
        Codec::None => raw,
        Codec::Lz4 => lz4_flex::block::compress_prepend_size(&raw),
    };
    Ok(())
}

/// Validates `msg` ([`validate`]), decompresses its payload to exactly `raw_size`
/// bytes and converts it to `f32`, refusing non-finite values.
///
/// # Errors
///
/// Any [`FeatureError`]: the header problems of [`validate`], a payload that is
/// truncated, corrupt or of the wrong length, or a non-finite value.
pub fn decode(msg: &BevFeature) -> Result<FeatureMap, FeatureError> {
    let (dtype, codec) = validate(msg)?;
    let raw_size = msg.raw_size as usize;
    let decompressed;
    let raw: &[u8] = match codec {
        Codec::None => {
            if msg.payload.len() != raw_size {
                return Err(FeatureError::PayloadLength {
                    len: msg.payload.len(),
                    raw_size: msg.raw_size,
                });
            }
            &msg.payload
        }
        Codec::Lz4 => {
            let limit = max_payload_for(raw_size);
            if msg.payload.len() > limit {
                return Err(FeatureError::PayloadTooLarge {
                    len: msg.payload.len(),
                    limit,
                    raw_size: msg.raw_size,
                });
            }
            let Some((prefix, block)) = msg.payload.split_first_chunk::<4>() else {
                return Err(FeatureError::Truncated {
                    len: msg.payload.len(),
                });
            };
            let prefix = u32::from_le_bytes(*prefix);
            if prefix != msg.raw_size {
                return Err(FeatureError::PrefixMismatch {
                    prefix,
                    raw_size: msg.raw_size,
                });
            }
            let mut out = vec![0u8; raw_size];
            let got = lz4_flex::block::decompress_into(block, &mut out)
                .map_err(|e| FeatureError::Decompress(e.to_string()))?;
            if got != raw_size {
                return Err(FeatureError::DecompressedLength {
                    got,
                    raw_size: msg.raw_size,
                });
            }
            decompressed = out;
            &decompressed
        }
    };
    let values: Vec<f32> = match dtype {
        Dtype::F32 => raw
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
        Dtype::F16 => raw
            .chunks_exact(2)
            .map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]])))
            .collect(),
        Dtype::I8 => raw
            .iter()
            .map(|&b| f32::from(b as i8) * msg.scale)
            .collect(),
    };
    if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(FeatureError::NonFinite { index, value });
    }
    Ok(FeatureMap {
        shape: Shape::of(msg),
        values,
    })
}

/// The largest error [`encode`] then [`decode`] can make on `value` with `dtype`
/// (`scale` for I8): 0 for F32, half a unit in the last place of f16 (relative
/// 2^-11, or 2^-25 absolute near zero), half a step (`scale / 2`) for I8.
pub fn quantization_bound(dtype: Dtype, value: f32, scale: f32) -> f32 {
    match dtype {
        Dtype::F32 => 0.0,
        Dtype::F16 => (value.abs() * (1.0 / 2048.0)).max(1.0 / (1u32 << 25) as f32),
        Dtype::I8 => scale * 0.5,
    }
}

/// f32 to IEEE half bits, round to nearest even; overflow gives infinity (the `half`
/// crate's conversion, with F16C where the CPU has it).
pub fn f32_to_f16(value: f32) -> u16 {
    half::f16::from_f32(value).to_bits()
}

/// IEEE half bits to f32 (exact).
pub fn f16_to_f32(h: u16) -> f32 {
    half::f16::from_bits(h).to_f32()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use crate::builtin_interfaces::Time;
    use crate::geometry_msgs::{Point, Quaternion};
    use crate::std_msgs::Header;

    fn shape() -> Shape {
        Shape {
            frames: 1,
            channels: 3,
            height: 5,
            width: 8,
        }
    }

    fn header() -> BevFeature {
        BevFeature {
            header: Header::new(Time::from_nanos(1_000), "cav1/base_link"),
            agent_id: "cav1".into(),
            x_min_m: -8.0,
            x_max_m: 8.0,
            y_min_m: -5.0,
            y_max_m: 5.0,
            resolution_m: 2.0,
            channels_full: 24,
            history_frames: 5,
            frame_stamps: vec![Time::from_nanos(1_000)],
            frame_poses: vec![Pose::default()],
            ..Default::default()
        }
    }

    /// A pose at (x, 2, 0) turned by `yaw` about z.
    fn pose(x: f64, yaw: f64) -> Pose {
        Pose {
            position: Point { x, y: 2.0, z: 0.0 },
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: (yaw / 2.0).sin(),
                w: (yaw / 2.0).cos(),
            },
        }
    }

    /// A multi-step message of `n` frames 0.5 s apart, the newest at 1000 ns.
    fn multi_step(n: u32) -> (BevFeature, Vec<f32>) {
        let mut msg = header();
        msg.communication = Communication::MultiStep.code();
        msg.frame_stamps = (0..n)
            .map(|k| Time::from_nanos(1_000 - i64::from(n - 1 - k) * 500_000_000))
            .collect();
        msg.frame_poses = (0..n)
            .map(|k| pose(f64::from(k), 0.1 * f64::from(k)))
            .collect();
        msg.pose = pose(f64::from(n - 1), 0.1 * f64::from(n - 1));
        let shape = Shape {
            frames: n,
            ..shape()
        };
        let v = values(shape.len());
        encode(&mut msg, shape, &v, Dtype::F16, Codec::Lz4).unwrap();
        (msg, v)
    }

    fn values(n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| ((i as f32 * 0.37).sin() * 3.0) + if i % 7 == 0 { 0.0 } else { 0.01 })
            .collect()
    }

    fn encoded(dtype: Dtype, codec: Codec) -> (BevFeature, Vec<f32>) {
        let mut msg = header();
        let v = values(shape().len());
        encode(&mut msg, shape(), &v, dtype, codec).unwrap();
        (msg, v)
    }

    #[test]
    fn round_trips_within_the_quantization_bound() {
        for dtype in [Dtype::F32, Dtype::F16, Dtype::I8] {
            for codec in [Codec::None, Codec::Lz4] {
                let (msg, v) = encoded(dtype, codec);
                assert_eq!(msg.raw_size as usize, v.len() * dtype.size());
                let back = decode(&msg).unwrap();
                assert_eq!(back.shape, shape());
                for (a, b) in v.iter().zip(&back.values) {
                    let bound = quantization_bound(dtype, *a, msg.scale);
                    assert!(
                        (a - b).abs() <= bound * 1.0001,
                        "{dtype:?}/{codec:?}: {a} -> {b}, bound {bound}"
                    );
                }
                if dtype == Dtype::F32 {
                    assert_eq!(back.values, v);
                }
            }
        }
    }

    #[test]
    fn multi_step_messages_carry_a_stamp_and_a_pose_per_frame() {
        let (msg, v) = multi_step(3);
        assert_eq!(msg.frames, 3);
        assert_eq!(validate(&msg), Ok((Dtype::F16, Codec::Lz4)));
        let back = decode(&msg).unwrap();
        assert_eq!(back.shape.frames, 3);
        assert_eq!(back.values.len(), v.len());
        assert_eq!(
            Communication::from_code(msg.communication),
            Some(Communication::MultiStep)
        );
        let check = |f: &dyn Fn(&mut BevFeature), want: &str| {
            let mut m = msg.clone();
            f(&mut m);
            let e = decode(&m).unwrap_err().to_string();
            assert!(e.contains(want), "{e:?} lacks {want:?}");
        };
        check(
            &|m| {
                m.frame_poses.pop();
            },
            "frame_poses has 2 entries for 3 frames",
        );
        check(&|m| m.frame_stamps.swap(0, 1), "frame_stamps[1] = ");
        check(
            &|m| m.frame_stamps[1] = m.frame_stamps[0].clone(),
            "is not after frame_stamps[0]",
        );
        check(
            &|m| m.header.stamp = Time::from_nanos(2_000),
            "the last of frame_stamps (1000 ns) is not header.stamp (2000 ns)",
        );
        check(&|m| m.pose = pose(9.0, 0.0), "the last of frame_poses");
        check(
            &|m| m.frame_poses[0].position.y = f64::NAN,
            "frame_poses[0]: non-finite",
        );
        check(
            &|m| m.frame_poses[1].orientation.w = 3.0,
            "frame_poses[1]: orientation",
        );
        check(&|m| m.communication = 7, "unknown communication 7");
        check(
            &|m| m.communication = Communication::OneStep.code(),
            "frames 3: one-step communication carries one map",
        );
        check(
            &|m| m.history_frames = 2,
            "frames 3 exceeds history_frames 2",
        );
        assert_eq!(Communication::default(), Communication::OneStep);
        assert_eq!(Communication::MultiStep.to_string(), "multi_step");
    }

    #[test]
    fn i8_scale_covers_the_largest_value_and_zeros_survive() {
        let (msg, v) = encoded(Dtype::I8, Codec::Lz4);
        let max = v.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        assert!((msg.scale - max / 127.0).abs() < 1e-7);
        let mut zero = header();
        encode(
            &mut zero,
            shape(),
            &vec![0.0; shape().len()],
            Dtype::I8,
            Codec::None,
        )
        .unwrap();
        assert_eq!(zero.scale, 1.0);
        assert!(decode(&zero).unwrap().values.iter().all(|&x| x == 0.0));
    }

    #[test]
    fn f16_conversion_matches_known_values() {
        for (f, h) in [
            (0.0f32, 0x0000u16),
            (-0.0, 0x8000),
            (1.0, 0x3c00),
            (-2.0, 0xc000),
            (65504.0, 0x7bff),
            (0.5, 0x3800),
            (6.103_515_6e-5, 0x0400), // smallest normal
            (5.960_464_5e-8, 0x0001), // smallest subnormal
            (1.000_488_3, 0x3c00),    // ties to even: down
            (1.001_464_8, 0x3c02),    // ties to even: up
            (65520.0, 0x7c00),        // rounds up to infinity
        ] {
            assert_eq!(f32_to_f16(f), h, "{f}");
        }
        for h in (0u16..0x7c00).step_by(7).chain([0x03ff, 0x0001, 0x7bff]) {
            assert_eq!(f32_to_f16(f16_to_f32(h)), h, "{h:#06x}");
            assert_eq!(f32_to_f16(-f16_to_f32(h)), h | 0x8000, "-{h:#06x}");
        }
        assert!(f16_to_f32(0x7e00).is_nan());
        assert_eq!(f16_to_f32(0xfc00), f32::NEG_INFINITY);
    }

    #[test]
    fn lz4_layout_is_the_size_prefixed_block() {
        let (msg, _) = encoded(Dtype::F16, Codec::Lz4);
        assert_eq!(msg.payload[..4], msg.raw_size.to_le_bytes());
        let raw = lz4_flex::block::decompress_size_prepended(&msg.payload).unwrap();
        assert_eq!(raw.len(), msg.raw_size as usize);
    }

    #[test]
    fn truncated_and_corrupt_payloads_are_refused() {
        let (msg, _) = encoded(Dtype::F16, Codec::Lz4);
        for cut in [0, 2, 4, 5, msg.payload.len() / 2, msg.payload.len() - 1] {
            let mut m = msg.clone();
            m.payload.truncate(cut);
            let e = decode(&m).unwrap_err();
            assert!(
                matches!(
                    e,
                    FeatureError::Truncated { .. }
                        | FeatureError::Decompress(_)
                        | FeatureError::DecompressedLength { .. }
                ),
                "cut {cut}: {e}"
            );
        }
        let mut m = msg.clone();
        m.payload[..4].copy_from_slice(&(msg.raw_size + 2).to_le_bytes());
        assert!(matches!(
            decode(&m),
            Err(FeatureError::PrefixMismatch { .. })
        ));
        // Garbage after the prefix: either not a valid block or the wrong length,
        // never a panic and never a silently short map.
        let mut rng = 0x1234_5678u32;
        for _ in 0..200 {
            let mut m = msg.clone();
            for b in m.payload.iter_mut().skip(4) {
                rng ^= rng << 13;
                rng ^= rng >> 17;
                rng ^= rng << 5;
                if rng.is_multiple_of(5) {
                    *b = rng as u8;
                }
            }
            if let Ok(map) = decode(&m) {
                assert_eq!(map.values.len(), shape().len());
            }
        }
        let (mut raw, _) = encoded(Dtype::F32, Codec::None);
        raw.payload.pop();
        assert!(matches!(
            decode(&raw),
            Err(FeatureError::PayloadLength { .. })
        ));
        raw.payload.extend_from_slice(&[0, 0]);
        assert!(matches!(
            decode(&raw),
            Err(FeatureError::PayloadLength { .. })
        ));
    }

    #[test]
    fn non_finite_values_are_refused_both_ways() {
        let mut msg = header();
        let mut v = values(shape().len());
        v[7] = f32::NAN;
        assert!(matches!(
            encode(&mut msg, shape(), &v, Dtype::F16, Codec::Lz4),
            Err(FeatureError::NonFinite { index: 7, .. })
        ));
        v[7] = 1e6;
        assert!(matches!(
            encode(&mut msg, shape(), &v, Dtype::F16, Codec::Lz4),
            Err(FeatureError::F16Overflow { index: 7, .. })
        ));
        // A payload carrying a NaN (f32) or an infinity (f16 bits).
        let (mut m, _) = encoded(Dtype::F32, Codec::None);
        m.payload[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(matches!(
            decode(&m),
            Err(FeatureError::NonFinite { index: 2, .. })
        ));
        let (mut m, _) = encoded(Dtype::F16, Codec::None);
        m.payload[0..2].copy_from_slice(&0x7c00u16.to_le_bytes());
        assert!(matches!(
            decode(&m),
            Err(FeatureError::NonFinite { index: 0, .. })
        ));
    }

    fn expected() -> Expected {
        Expected {
            channels: 3,
            height: 5,
            width: 8,
            max_frames: 1,
        }
    }

    #[test]
    fn a_receiver_refuses_other_shapes_and_oversized_payloads_before_decoding() {
        let (msg, v) = encoded(Dtype::F16, Codec::Lz4);
        assert_eq!(
            decode_expecting(&msg, &expected()).unwrap().values.len(),
            v.len()
        );
        // The flood of issue 14: a payload of about 1 MB (zeros compress 255:1) whose
        // header claims 8 x 4096 x 4096 f16 maps, consistent in itself.
        let mut flood = header();
        flood.frames = 1;
        flood.channels = 8;
        flood.height = 4096;
        flood.width = 4096;
        flood.x_min_m = 0.0;
        flood.x_max_m = 4096.0;
        flood.y_min_m = 0.0;
        flood.y_max_m = 4096.0;
        flood.resolution_m = 1.0;
        flood.dtype = Dtype::F16.code();
        flood.codec = Codec::Lz4.code();
        flood.raw_size = 8 * 4096 * 4096 * 2;
        flood.payload = flood.raw_size.to_le_bytes().to_vec();
        flood.payload.resize(1 << 20, 0);
        assert_eq!(
            validate(&flood),
            Ok((Dtype::F16, Codec::Lz4)),
            "the header alone is consistent"
        );
        let e = check_expected(&flood, &expected()).unwrap_err();
        assert!(
            matches!(
                e,
                FeatureError::UnexpectedShape {
                    channels: 8,
                    height: 4096,
                    width: 4096,
                    ..
                }
            ),
            "{e}"
        );
        assert!(
            e.to_string().contains("the receiver expects 3 x 5 x 8"),
            "{e}"
        );
        let check = |f: &dyn Fn(&mut BevFeature), want: &str| {
            let mut m = msg.clone();
            f(&mut m);
            let e = decode_expecting(&m, &expected()).unwrap_err().to_string();
            assert!(e.contains(want), "{e:?} lacks {want:?}");
        };
        check(&|m| m.channels = 4, "maps of 4 x 5 x 8 (frames 1)");
        check(&|m| m.width = 9, "maps of 3 x 5 x 9");
        check(
            &|m| m.frames = 2,
            "(frames 2), the receiver expects 3 x 5 x 8 (frames 1 to 1)",
        );
        check(&|m| m.frames = 0, "(frames 0)");
        // An LZ4 payload longer than its raw size can compress to, at worst.
        let limit = 4 + lz4_flex::block::get_maximum_output_size(msg.raw_size as usize);
        check(
            &|m| m.payload.resize(limit + 1, 0),
            &format!(
                "exceeds the {limit} bytes a raw_size of {} can take",
                msg.raw_size
            ),
        );
        let mut long = msg.clone();
        long.payload.resize(limit + 1, 0);
        assert!(matches!(
            decode(&long),
            Err(FeatureError::PayloadTooLarge { .. })
        ));
        // Multi-step: up to max_frames maps.
        let (ms, _) = multi_step(3);
        let mut e3 = expected();
        e3.max_frames = 3;
        assert!(decode_expecting(&ms, &e3).is_ok());
        e3.max_frames = 2;
        assert!(matches!(
            decode_expecting(&ms, &e3),
            Err(FeatureError::UnexpectedShape { frames: 3, .. })
        ));
        // The bounds a receiver sets on the wire.
        let e = expected();
        assert_eq!(e.max_raw_size(), 3 * 5 * 8 * 4);
        assert!(e.max_payload_bytes() >= 4 + 3 * 5 * 8 * 4);
        assert!(e.max_message_bytes() > e.max_payload_bytes());
    }

    #[test]
    fn header_problems_are_named() {
        let (msg, _) = encoded(Dtype::F16, Codec::Lz4);
        let check = |f: &dyn Fn(&mut BevFeature), want: &str| {
            let mut m = msg.clone();
            f(&mut m);
            let e = decode(&m).unwrap_err().to_string();
            assert!(e.contains(want), "{e:?} lacks {want:?}");
        };
        check(&|m| m.dtype = 9, "unknown dtype 9");
        check(&|m| m.codec = 3, "unknown codec 3");
        check(&|m| m.channels = 0, "`channels` is 0");
        check(&|m| m.raw_size += 2, "does not match frames");
        check(&|m| m.channels = 4, "does not match frames");
        check(&|m| m.frame_stamps.clear(), "frame_stamps has 0 entries");
        check(
            &|m| {
                m.frames = 6;
                m.raw_size *= 6;
                m.frame_stamps = vec![Time::default(); 6];
            },
            "one-step communication carries one map",
        );
        check(
            &|m| {
                m.communication = Communication::MultiStep.code();
                m.frames = 6;
                m.raw_size *= 6;
                m.frame_stamps = vec![Time::default(); 6];
            },
            "exceeds history_frames",
        );
        check(
            &|m| m.frame_poses.clear(),
            "frame_poses has 0 entries for 1 frames",
        );
        check(
            &|m| m.frame_stamps = vec![Time::from_nanos(999)],
            "is not header.stamp",
        );
        check(&|m| m.resolution_m = 0.0, "not positive");
        check(&|m| m.resolution_m = f32::NAN, "resolution_m is NaN");
        check(&|m| m.x_max_m = f32::INFINITY, "x_max_m is inf");
        check(&|m| m.x_max_m = -9.0, "is empty");
        check(&|m| m.resolution_m = 1.0, "cells, width is 8");
        check(&|m| m.pose.position.x = f64::NAN, "invalid pose");
        check(&|m| m.pose.orientation.w = 2.0, "norm");
        check(
            &|m| {
                m.height = 60_000;
                m.width = 60_000;
            },
            "exceeds the limit",
        );
        let (mut i8msg, _) = encoded(Dtype::I8, Codec::None);
        i8msg.scale = -1.0;
        assert!(matches!(decode(&i8msg), Err(FeatureError::Scale(_))));
        let mut msg = header();
        assert!(matches!(
            encode(&mut msg, shape(), &[1.0; 3], Dtype::F32, Codec::None),
            Err(FeatureError::ValueCount { .. })
        ));
    }
}
