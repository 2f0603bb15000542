//! Conveniences on the generated types: time arithmetic, yaw quaternions, headers.

use crate::builtin_interfaces::{Duration, Time};
use crate::geometry_msgs::{Point, Pose, Quaternion};
use crate::std_msgs::Header;

const NANOS_PER_SEC: i64 = 1_000_000_000;

/// `{sec: i32, nanosec: u32}` arithmetic, the same for `Time` and `Duration`.
macro_rules! sec_nanosec {
    ($ty:ident, $since:literal) => {
        impl $ty {
            /// Builds one from nanoseconds (floor division, so the nanosecond part is
            /// always in `0..1e9`).
            pub fn from_nanos(nanos: i64) -> Self {
                Self {
                    sec: nanos.div_euclid(NANOS_PER_SEC) as i32,
                    nanosec: nanos.rem_euclid(NANOS_PER_SEC) as u32,
                }
            }
            #[doc = concat!("Nanoseconds", $since, ".")]
            pub fn as_nanos(&self) -> i64 {
                i64::from(self.sec) * NANOS_PER_SEC + i64::from(self.nanosec)
            }
            /// Builds one from seconds.
            pub fn from_secs_f64(secs: f64) -> Self {
                Self::from_nanos((secs * 1e9).round() as i64)
            }
            #[doc = concat!("Seconds", $since, ".")]
            pub fn as_secs_f64(&self) -> f64 {
                self.as_nanos() as f64 * 1e-9
            }
        }
    };
}

sec_nanosec!(Time, " since the epoch");
sec_nanosec!(Duration, "");

impl Quaternion {
    /// Rotation by `yaw_rad` about z.
    pub fn from_yaw(yaw_rad: f64) -> Self {
        let (s, c) = (yaw_rad * 0.5).sin_cos();
        Self {
            x: 0.0,
            y: 0.0,
            z: s,
            w: c,
        }
    }
    /// Rotation from roll, pitch, yaw (radians, applied as yaw * pitch * roll).
    pub fn from_rpy(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> Self {
        let (sr, cr) = (roll_rad * 0.5).sin_cos();
        let (sp, cp) = (pitch_rad * 0.5).sin_cos();
        let (sy, cy) = (yaw_rad * 0.5).sin_cos();
        Self {
            x: sr * cp * cy - cr * sp * sy,
            y: cr * sp * cy + sr * cp * sy,
            z: cr * cp * sy - sr * sp * cy,
            w: cr * cp * cy + sr * sp * sy,
        }
    }
    /// Heading about z (radians, in `(-pi, pi]`).
    pub fn yaw(&self) -> f64 {
        let siny_cosp = 2.0 * (self.w * self.z + self.x * self.y);
        let cosy_cosp = 1.0 - 2.0 * (self.y * self.y + self.z * self.z);
        siny_cosp.atan2(cosy_cosp)
    }
}

impl Pose {
    /// A pose at `(x, y, z)` with heading `yaw_rad`.
    pub fn from_xyz_yaw(x: f64, y: f64, z: f64, yaw_rad: f64) -> Self {
        Self {
            position: Point { x, y, z },
            orientation: Quaternion::from_yaw(yaw_rad),
        }
    }
}

impl Header {
    /// A header with the given stamp and frame.
    pub fn new(stamp: Time, frame_id: impl Into<String>) -> Self {
        Self {
            stamp,
            frame_id: frame_id.into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_round_trips_negative_and_positive_nanos() {
        for n in [
            -1_500_000_000_i64,
            -1,
            0,
            1,
            1_699_999_999_999_999_999 / 1000,
        ] {
            let t = Time::from_nanos(n);
            assert!(t.nanosec < 1_000_000_000);
            assert_eq!(t.as_nanos(), n);
        }
        assert_eq!(
            Time::from_secs_f64(2.5),
            Time {
                sec: 2,
                nanosec: 500_000_000
            }
        );
    }

    #[test]
    fn quaternion_default_is_identity_and_yaw_round_trips() {
        let q = Quaternion::default();
        assert_eq!((q.x, q.y, q.z, q.w), (0.0, 0.0, 0.0, 1.0));
        for yaw in [-3.0, -1.0, 0.0, 0.5, 3.1] {
            assert!((Quaternion::from_yaw(yaw).yaw() - yaw).abs() < 1e-12);
            assert!((Quaternion::from_rpy(0.0, 0.0, yaw).yaw() - yaw).abs() < 1e-12);
        }
    }
}
