//! The trust store (issue 14 item 3): which agents a fusion node fuses and the
//! public key each one signs with (`v2xpnp_msgs::auth`).
//!
//! A YAML file, one entry per agent id: its Ed25519 public key as 64 hex digits and,
//! optionally, its role (`cav` or `rsu`), which its messages' `agent_type` must then
//! match. `v2xpnp keygen --agent cav1 --out keys/ --trust-store trust.yaml` writes
//! a key and appends its entry.
//!
//! ```yaml
//! agents:
//!   cav1: {public_key: 8a88e3dd7409f195fd52db2d3cba5d72ca6709bf1d94121bf3748801b40f6f5c, role: cav}
//!   rsu1: {public_key: 0a0a...}
//! ```
//!
//! Errors name the file and, where the YAML reader knows it, the line and column
//! (`trust.yaml:3:17: agents.rsu1.public_key: 62 characters, expected 64 hex
//! digits`); unknown keys, duplicate ids, invalid or weak keys are errors.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Deserializer};
use v2xpnp_msgs::auth::PublicKey;
use v2xpnp_vocab::AgentType;

/// Why a trust store cannot be loaded.
#[derive(Debug, thiserror::Error)]
pub enum TrustError {
    /// The file cannot be read.
    #[error("cannot read trust store {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not a valid trust store.
    #[error("trust store {path}{at}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// `:LINE:COLUMN`, or empty where the reader does not know it.
        at: String,
        /// What is wrong.
        message: String,
    },
}

/// One agent's entry.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrustedAgent {
    /// The key its messages are signed with.
    pub public_key: PublicKey,
    /// The type its messages must declare, when the store says.
    pub role: Option<AgentType>,
}

/// The agents a node trusts, by id.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TrustStore {
    agents: BTreeMap<String, TrustedAgent>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileEntry {
    public_key: Key,
    #[serde(default)]
    role: Option<AgentType>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    #[serde(deserialize_with = "unique_ids")]
    agents: BTreeMap<String, FileEntry>,
}

/// A public key, checked while the YAML is read (so its error has a line).
struct Key(PublicKey);

impl<'de> Deserialize<'de> for Key {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let hex = String::deserialize(d)?;
        PublicKey::from_hex(&hex, "public_key")
            .map(Key)
            .map_err(serde::de::Error::custom)
    }
}

/// The agents' map, refusing a duplicate or empty id.
fn unique_ids<'de, D: Deserializer<'de>>(d: D) -> Result<BTreeMap<String, FileEntry>, D::Error> {
    struct Visitor;
    impl<'de> serde::de::Visitor<'de> for Visitor {
        type Value = BTreeMap<String, FileEntry>;
        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("a map of agent ids to {public_key, role}")
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(
            self,
            mut m: A,
        ) -> Result<Self::Value, A::Error> {
            let mut out = BTreeMap::new();
            while let Some(id) = m.next_key::<String>()? {
                if id.is_empty() {
                    return Err(serde::de::Error::custom("an empty agent id"));
                }
                if out.contains_key(&id) {
                    return Err(serde::de::Error::custom(format!(
                        "agent {id:?} is listed twice"
                    )));
                }
                let entry = m.next_value::<FileEntry>()?;
                out.insert(id, entry);
            }
            Ok(out)
        }
    }
    d.deserialize_map(Visitor)
}

impl TrustStore {
    /// Reads a trust store file.
    ///
    /// # Errors
    ///
    /// [`TrustError`] naming the file (and the line, where known).
    pub fn load(path: &Path) -> Result<Self, TrustError> {
        let text = std::fs::read_to_string(path).map_err(|source| TrustError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses a trust store's text; `path` names it in errors.
    ///
    /// # Errors
    ///
    /// [`TrustError::Parse`].
    pub fn parse(text: &str, path: &str) -> Result<Self, TrustError> {
        let file: File = serde_norway::from_str(text).map_err(|e| TrustError::Parse {
            path: path.into(),
            at: e
                .location()
                .map(|l| format!(":{}:{}", l.line(), l.column()))
                .unwrap_or_default(),
            message: e.to_string(),
        })?;
        Ok(Self {
            agents: file
                .agents
                .into_iter()
                .map(|(id, e)| {
                    (
                        id,
                        TrustedAgent {
                            public_key: e.public_key.0,
                            role: e.role,
                        },
                    )
                })
                .collect(),
        })
    }

    /// The entry of `agent_id`, if it is trusted.
    pub fn get(&self, agent_id: &str) -> Option<&TrustedAgent> {
        self.agents.get(agent_id)
    }

    /// Whether `agent_id` is listed.
    pub fn contains(&self, agent_id: &str) -> bool {
        self.agents.contains_key(agent_id)
    }

    /// The listed ids, sorted.
    pub fn ids(&self) -> impl Iterator<Item = &str> {
        self.agents.keys().map(String::as_str)
    }

    /// Number of agents.
    pub fn len(&self) -> usize {
        self.agents.len()
    }

    /// Whether no agent is listed.
    pub fn is_empty(&self) -> bool {
        self.agents.is_empty()
    }

    /// The YAML line of one entry, as `v2xpnp keygen` appends it under `agents:`.
    pub fn entry_line(agent_id: &str, key: &PublicKey, role: Option<AgentType>) -> String {
        match role {
            Some(r) => format!("  {agent_id}: {{public_key: {key}, role: {r}}}\n"),
            None => format!("  {agent_id}: {{public_key: {key}}}\n"),
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use v2xpnp_msgs::auth::SecretKey;

    fn key(n: u8) -> PublicKey {
        SecretKey::from_seed([n; 32]).public_key()
    }

    #[test]
    fn parses_entries_with_and_without_role() {
        let text = format!(
            "# the fleet\nagents:\n{}{}",
            TrustStore::entry_line("cav1", &key(1), Some(AgentType::Cav)),
            TrustStore::entry_line("rsu1", &key(2), None)
        );
        let store = TrustStore::parse(&text, "trust.yaml").unwrap();
        assert_eq!(store.ids().collect::<Vec<_>>(), ["cav1", "rsu1"]);
        assert_eq!(store.get("cav1").unwrap().public_key, key(1));
        assert_eq!(store.get("cav1").unwrap().role, Some(AgentType::Cav));
        assert_eq!(store.get("rsu1").unwrap().role, None);
        assert!(store.get("cav2").is_none());
    }

    #[test]
    fn errors_name_the_file_and_line() {
        let good = key(1).to_string();
        let cases = [
            (
                format!("agents:\n  cav1: {{public_key: {good}}}\n  rsu1: {{public_key: abc}}\n"),
                "trust.yaml:3:",
                "public_key: 3 characters, expected 64 hex digits",
            ),
            (
                format!("agents:\n  cav1: {{public_key: {good}, rank: 1}}\n"),
                "trust.yaml:2:",
                "unknown field `rank`",
            ),
            (
                format!("agents:\n  cav1: {{public_key: {good}, role: bus}}\n"),
                "trust.yaml:2:",
                "bus",
            ),
            (
                format!(
                    "agents:\n  cav1: {{public_key: {good}}}\n  cav1: {{public_key: {good}}}\n"
                ),
                // The reader marks the first of the two.
                "trust.yaml:2:",
                "twice",
            ),
            ("agents:\n  cav1: [1, 2\n".to_string(), "trust.yaml:", ""),
            (
                "agent:\n  cav1: {}\n".to_string(),
                "trust.yaml:1:",
                "unknown field `agent`",
            ),
        ];
        for (text, at, what) in cases {
            let err = TrustStore::parse(&text, "trust.yaml")
                .unwrap_err()
                .to_string();
            assert!(
                err.starts_with(&format!("trust store {at}")),
                "{err}\n{text}"
            );
            assert!(err.contains(what), "{err}\n{text}");
        }
        let err = TrustStore::load(Path::new("/nonexistent/trust.yaml")).unwrap_err();
        assert!(
            err.to_string()
                .starts_with("cannot read trust store /nonexistent/trust.yaml"),
            "{err}"
        );
    }
}
