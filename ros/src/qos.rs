//! QoS profiles as rosbag2 stores them (`offered_qos_profiles`).
//!
//! A profile is written twice: as a YAML string in the MCAP channel's metadata and as a
//! YAML list in `metadata.yaml`. Both use the rosbag2 version 9 spelling (enum names in
//! lower case, durations as `{sec, nsec}`). rosbags compares the two after parsing and
//! yields nothing for a topic whose profiles differ, so both come from one [`Qos`].
//! On read, the older integer spelling (rosbag2 version 8 and before) is accepted too.

use serde::{Deserialize, Deserializer, Serialize, Serializer};

macro_rules! qos_enum {
    ($(#[$meta:meta])* $name:ident { $($variant:ident = $value:literal, $text:literal;)+ }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name {
            $(
                #[doc = concat!("`", $text, "` (", stringify!($value), ").")]
                $variant,
            )+
        }

        impl $name {
            /// The rosbag2 version 9 name.
            pub fn as_str(self) -> &'static str {
                match self {
                    $(Self::$variant => $text,)+
                }
            }
            /// The rmw enum value (rosbag2 version 8 and before).
            pub fn as_int(self) -> u8 {
                match self {
                    $(Self::$variant => $value,)+
                }
            }
            /// From a name (any case) or an rmw enum value.
            fn parse(value: &NameOrInt) -> Option<Self> {
                match value {
                    NameOrInt::Name(s) => match s.to_ascii_lowercase().as_str() {
                        $($text => Some(Self::$variant),)+
                        _ => None,
                    },
                    NameOrInt::Int(i) => match i {
                        $($value => Some(Self::$variant),)+
                        _ => None,
                    },
                }
            }
        }

        impl Serialize for $name {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.as_str())
            }
        }

        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let value = NameOrInt::deserialize(d)?;
                Self::parse(&value).ok_or_else(|| {
                    serde::de::Error::custom(format!(
                        concat!("unknown ", stringify!($name), " {:?}"),
                        value
                    ))
                })
            }
        }
    };
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum NameOrInt {
    Int(i64),
    Name(String),
}

qos_enum!(
    /// History policy.
    History {
        SystemDefault = 0, "system_default";
        KeepLast = 1, "keep_last";
        KeepAll = 2, "keep_all";
        Unknown = 3, "unknown";
    }
);

qos_enum!(
    /// Reliability policy.
    Reliability {
        SystemDefault = 0, "system_default";
        Reliable = 1, "reliable";
        BestEffort = 2, "best_effort";
        Unknown = 3, "unknown";
        BestAvailable = 4, "best_available";
    }
);

qos_enum!(
    /// Durability policy.
    Durability {
        SystemDefault = 0, "system_default";
        TransientLocal = 1, "transient_local";
        Volatile = 2, "volatile";
        Unknown = 3, "unknown";
        BestAvailable = 4, "best_available";
    }
);

qos_enum!(
    /// Liveliness policy.
    Liveliness {
        SystemDefault = 0, "system_default";
        Automatic = 1, "automatic";
        ManualByNode = 2, "manual_by_node";
        ManualByTopic = 3, "manual_by_topic";
        Unknown = 4, "unknown";
        BestAvailable = 5, "best_available";
    }
);

/// A QoS duration as rosbag2 writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct QosDuration {
    /// Whole seconds.
    pub sec: u64,
    /// Nanoseconds.
    pub nsec: u64,
}

impl QosDuration {
    /// `RMW_DURATION_INFINITE` (i64::MAX ns), what rosbag2 writes for "no limit".
    pub const INFINITE: Self = Self {
        sec: 9_223_372_036,
        nsec: 854_775_807,
    };
}

/// One offered QoS profile, field for field as in rosbag2's `offered_qos_profiles`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Qos {
    /// History policy.
    pub history: History,
    /// Queue depth (keep_last).
    pub depth: u32,
    /// Reliability policy.
    pub reliability: Reliability,
    /// Durability policy.
    pub durability: Durability,
    /// Deadline.
    pub deadline: QosDuration,
    /// Lifespan.
    pub lifespan: QosDuration,
    /// Liveliness policy.
    pub liveliness: Liveliness,
    /// Liveliness lease duration.
    pub liveliness_lease_duration: QosDuration,
    /// Whether topic names skip the `rt/` prefix.
    pub avoid_ros_namespace_conventions: bool,
}

impl Default for Qos {
    /// The rclcpp default: keep last 10, reliable, volatile.
    fn default() -> Self {
        Self::reliable(10)
    }
}

impl Qos {
    /// Keep last `depth`, reliable, volatile (the rclcpp default with depth 10).
    pub fn reliable(depth: u32) -> Self {
        Self {
            history: History::KeepLast,
            depth,
            reliability: Reliability::Reliable,
            durability: Durability::Volatile,
            deadline: QosDuration::INFINITE,
            lifespan: QosDuration::INFINITE,
            liveliness: Liveliness::Automatic,
            liveliness_lease_duration: QosDuration::INFINITE,
            avoid_ros_namespace_conventions: false,
        }
    }

    /// rclcpp's `SensorDataQoS`: keep last 5, best effort, volatile.
    pub fn sensor_data() -> Self {
        Self {
            depth: 5,
            reliability: Reliability::BestEffort,
            ..Self::reliable(5)
        }
    }

    /// Keep last 1, reliable, transient local: latched topics such as `/tf_static`
    /// and `/map/vector`.
    pub fn transient_local() -> Self {
        Self {
            durability: Durability::TransientLocal,
            ..Self::reliable(1)
        }
    }

    /// rcl's `/rosout` profile (`rcl_qos_profile_rosout_default`, Humble and later):
    /// keep last 1000, reliable, transient local, lifespan 10 s, so a late
    /// subscriber (`ros2 topic echo /rosout`, rqt_console) gets the recent lines.
    pub fn rosout() -> Self {
        Self {
            durability: Durability::TransientLocal,
            lifespan: QosDuration { sec: 10, nsec: 0 },
            ..Self::reliable(1000)
        }
    }

    /// The profiles as the YAML string rosbag2 stores in an MCAP channel's metadata
    /// under `offered_qos_profiles`.
    pub fn profiles_to_yaml(profiles: &[Qos]) -> String {
        if profiles.is_empty() {
            return String::new();
        }
        // Serializing plain structs of strings, numbers and bools cannot fail.
        serde_norway::to_string(profiles)
            .map(|s| s.trim_end().to_string())
            .unwrap_or_default()
    }

    /// Parses an `offered_qos_profiles` string (either spelling; empty means none).
    pub fn profiles_from_yaml(text: &str) -> Result<Vec<Qos>, serde_norway::Error> {
        if text.trim().is_empty() {
            return Ok(Vec::new());
        }
        serde_norway::from_str(text)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn yaml_round_trip_and_both_spellings() {
        let profiles = vec![Qos::sensor_data(), Qos::transient_local()];
        let text = Qos::profiles_to_yaml(&profiles);
        assert!(text.starts_with("- history: keep_last\n  depth: 5\n  reliability: best_effort"));
        assert_eq!(Qos::profiles_from_yaml(&text).unwrap(), profiles);

        // rosbag2 Humble (metadata version 5..8) spelled enums as integers.
        let humble = "- history: 1\n  depth: 1\n  reliability: 1\n  durability: 1\n  \
                      deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    \
                      sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  \
                      liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n  \
                      avoid_ros_namespace_conventions: false";
        assert_eq!(
            Qos::profiles_from_yaml(humble).unwrap(),
            vec![Qos::transient_local()]
        );
        assert!(Qos::profiles_from_yaml("").unwrap().is_empty());
        assert!(Qos::profiles_from_yaml("- history: sometimes").is_err());
    }
}
