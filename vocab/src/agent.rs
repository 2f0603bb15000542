//! Agent types and collaboration modes.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use v2xpnp_msgs::v2xpnp_msgs::BevFeature;

/// The kind of agent (V2X-Real: index >= 0 CAV, < 0 infrastructure).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AgentType {
    /// A connected automated vehicle.
    #[default]
    Cav,
    /// A road-side unit (infrastructure).
    Rsu,
}

impl AgentType {
    /// The `v2xpnp_msgs/BevFeature.agent_type` code (also the model's agent-type
    /// embedding index).
    pub fn code(self) -> u8 {
        match self {
            Self::Cav => BevFeature::AGENT_CAV,
            Self::Rsu => BevFeature::AGENT_RSU,
        }
    }

    /// The type of a message code; `None` for an unknown code.
    pub fn from_code(code: u8) -> Option<Self> {
        match code {
            BevFeature::AGENT_CAV => Some(Self::Cav),
            BevFeature::AGENT_RSU => Some(Self::Rsu),
            _ => None,
        }
    }

    /// The type V2X-Real's agent index says: >= 0 CAV, < 0 RSU.
    pub fn of_index(index: i64) -> Self {
        if index >= 0 {
            Self::Cav
        } else {
            Self::Rsu
        }
    }

    /// Whether `index` follows V2X-Real's rule for this type.
    pub fn fits_index(self, index: i64) -> bool {
        Self::of_index(index) == self
    }

    /// The type of an agent from what a file or message says about it (`cav`, `rsu`,
    /// V2X-Real's `infra`), or else from its name's prefix (`rsu1`, `infra_2`).
    pub fn guess(name: &str, kind: Option<&str>) -> Self {
        let k = kind.unwrap_or(name).to_ascii_lowercase();
        if k.starts_with("rsu") || k.starts_with("infra") {
            Self::Rsu
        } else {
            Self::Cav
        }
    }

    /// `cav` or `rsu`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Cav => "cav",
            Self::Rsu => "rsu",
        }
    }
}

impl fmt::Display for AgentType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The collaboration modes of the paper (section 4.1): who the ego is and which peers
/// it fuses.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum CollaborationMode {
    /// Vehicle-centric: a CAV ego fuses every peer.
    #[default]
    Vc,
    /// Infrastructure-centric: an RSU ego fuses every peer.
    Ic,
    /// Vehicle-to-vehicle: a CAV ego, CAV peers only.
    V2v,
    /// Infrastructure-to-infrastructure: an RSU ego, RSU peers only.
    I2i,
}

impl CollaborationMode {
    /// All modes in the paper's order.
    pub const ALL: [Self; 4] = [Self::Vc, Self::Ic, Self::V2v, Self::I2i];

    /// Whether features from an agent of type `peer` are fused in this mode (the one
    /// rule; the fusion node, `v2xpnp eval` and training all ask it).
    pub fn accepts(self, peer: AgentType) -> bool {
        match self {
            Self::Vc | Self::Ic => true,
            Self::V2v => peer == AgentType::Cav,
            Self::I2i => peer == AgentType::Rsu,
        }
    }

    /// The agent type the ego has in this mode.
    pub fn ego_type(self) -> AgentType {
        match self {
            Self::Vc | Self::V2v => AgentType::Cav,
            Self::Ic | Self::I2i => AgentType::Rsu,
        }
    }

    /// Parses `vc`, `ic`, `v2v`, `i2i` (any case).
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|m| m.name().eq_ignore_ascii_case(s))
    }

    /// The JSON key and command-line spelling: `vc`, `ic`, `v2v`, `i2i`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Vc => "vc",
            Self::Ic => "ic",
            Self::V2v => "v2v",
            Self::I2i => "i2i",
        }
    }

    /// The paper's abbreviation: `VC`, `IC`, `V2V`, `I2I`.
    pub fn label(self) -> &'static str {
        match self {
            Self::Vc => "VC",
            Self::Ic => "IC",
            Self::V2v => "V2V",
            Self::I2i => "I2I",
        }
    }

    /// A few words on the mode.
    pub fn description(self) -> &'static str {
        match self {
            Self::Vc => "vehicle-centric",
            Self::Ic => "infrastructure-centric",
            Self::V2v => "vehicle-to-vehicle",
            Self::I2i => "infrastructure-to-infrastructure",
        }
    }
}

/// A collaboration mode name other than vc, ic, v2v, i2i.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown collaboration mode {0:?} (expected vc, ic, v2v or i2i)")]
pub struct UnknownMode(pub String);

impl FromStr for CollaborationMode {
    type Err = UnknownMode;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::parse(s).ok_or_else(|| UnknownMode(s.to_owned()))
    }
}

impl fmt::Display for CollaborationMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.label())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_accept_the_papers_peers() {
        use AgentType::{Cav, Rsu};
        use CollaborationMode::*;
        let table = [
            (Vc, [true, true]),
            (Ic, [true, true]),
            (V2v, [true, false]),
            (I2i, [false, true]),
        ];
        for (mode, [cav, rsu]) in table {
            assert_eq!(mode.accepts(Cav), cav, "{mode}");
            assert_eq!(mode.accepts(Rsu), rsu, "{mode}");
            // Every mode accepts its own ego's type.
            assert!(mode.accepts(mode.ego_type()), "{mode}");
            assert_eq!(CollaborationMode::parse(mode.name()), Some(mode));
            assert_eq!(CollaborationMode::parse(mode.label()), Some(mode));
        }
        assert_eq!(CollaborationMode::parse("v2x"), None);
    }

    #[test]
    fn agent_types_round_trip_their_codes_and_indices() {
        for t in [AgentType::Cav, AgentType::Rsu] {
            assert_eq!(AgentType::from_code(t.code()), Some(t));
        }
        assert_eq!(AgentType::from_code(7), None);
        assert_eq!(AgentType::of_index(0), AgentType::Cav);
        assert_eq!(AgentType::of_index(-1), AgentType::Rsu);
        assert!(!AgentType::Cav.fits_index(-2));
        assert_eq!(AgentType::guess("infra_3", None), AgentType::Rsu);
        assert_eq!(AgentType::guess("x", Some("RSU")), AgentType::Rsu);
        assert_eq!(AgentType::guess("cav2", None), AgentType::Cav);
    }
}
