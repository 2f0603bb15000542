//! ROS 2 parameter files (`/**: ros__parameters: {...}`) and rcl's node-key
//! matching.

use std::path::{Path, PathBuf};

use super::*;

/// One parameter of a parameter file, for the nodes its key matches.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamFileEntry {
    /// The node key, absolute (`/**`, `/cav1/agent_node`, `/talker`).
    pub node: String,
    /// The parameter's flattened name (`model.config`).
    pub name: String,
    /// Its value.
    pub value: ParamValue,
}

/// A ROS 2 parameter YAML file, flattened in file order.
///
/// ```yaml
/// /**:                      # every node
///   ros__parameters:
///     use_sim_time: true
/// /**/agent_node:           # every node named agent_node, in any namespace
///   ros__parameters:
///     step_hz: 2.0
///     model: {config: lite.yaml}   # the parameter `model.config`
/// /cav1:                    # namespaces may also be nested keys
///   agent_node:
///     ros__parameters: {agent_id: cav1}
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct ParamFile {
    /// The file (for error messages and [`ParamOrigin`]).
    pub path: PathBuf,
    /// Its parameters, in file order.
    pub entries: Vec<ParamFileEntry>,
}

impl ParamFile {
    /// Reads and parses the file `path`.
    ///
    /// # Errors
    ///
    /// [`ParamsError::Io`], [`ParamsError::Yaml`] or [`ParamsError::FileFormat`], each
    /// naming the file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| ParamsError::Io {
            path: path.to_owned(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses `text` as the file `path`.
    ///
    /// # Errors
    ///
    /// [`ParamsError::Yaml`] or [`ParamsError::FileFormat`] naming `path` and the key.
    pub fn parse(text: &str, path: &Path) -> Result<Self> {
        let value: serde_norway::Value =
            serde_norway::from_str(text).map_err(|source| ParamsError::Yaml {
                path: path.to_owned(),
                source,
            })?;
        let mut file = ParamFile {
            path: path.to_owned(),
            entries: Vec::new(),
        };
        match &value {
            serde_norway::Value::Null => {}
            serde_norway::Value::Mapping(m) => file.walk(m, &mut Vec::new())?,
            _ => {
                return Err(file.format_error(
                    "(top level)",
                    "expected a mapping from node names to `ros__parameters:`",
                ))
            }
        }
        Ok(file)
    }

    /// The entries whose node key matches the fully qualified node name `fqn`.
    pub fn for_node<'a>(&'a self, fqn: &'a str) -> impl Iterator<Item = &'a ParamFileEntry> + 'a {
        self.entries
            .iter()
            .filter(move |e| node_pattern_matches(&e.node, fqn))
    }

    fn format_error(&self, key: &str, reason: &str) -> ParamsError {
        ParamsError::FileFormat {
            path: self.path.clone(),
            key: key.to_owned(),
            reason: reason.to_owned(),
        }
    }

    fn walk(&mut self, map: &serde_norway::Mapping, segments: &mut Vec<String>) -> Result<()> {
        for (k, v) in map {
            let key = key_text(k).ok_or_else(|| {
                self.format_error(&join_node(segments), "keys must be strings or scalars")
            })?;
            if key == "ros__parameters" {
                if segments.is_empty() {
                    return Err(self.format_error(
                        "ros__parameters",
                        "`ros__parameters` needs a node name above it (`/**:` for every node)",
                    ));
                }
                let node = join_node(segments);
                match v {
                    serde_norway::Value::Mapping(params) => self.flatten(&node, "", params)?,
                    serde_norway::Value::Null => {}
                    _ => {
                        return Err(self.format_error(
                            &format!("{node}.ros__parameters"),
                            "expected a mapping of parameters",
                        ))
                    }
                }
            } else {
                match v {
                    serde_norway::Value::Mapping(inner) => {
                        segments.push(key);
                        let r = self.walk(inner, segments);
                        segments.pop();
                        r?;
                    }
                    _ => {
                        segments.push(key);
                        let at = join_node(segments);
                        segments.pop();
                        return Err(self.format_error(
                            &at,
                            "expected a node name or `ros__parameters:` here; parameters go under \
                             `<node>: ros__parameters:`",
                        ));
                    }
                }
            }
        }
        Ok(())
    }

    fn flatten(&mut self, node: &str, prefix: &str, map: &serde_norway::Mapping) -> Result<()> {
        for (k, v) in map {
            let key = key_text(k)
                .ok_or_else(|| self.format_error(node, "parameter names must be strings"))?;
            let name = if prefix.is_empty() {
                key
            } else {
                format!("{prefix}.{key}")
            };
            if let serde_norway::Value::Mapping(inner) = v {
                self.flatten(node, &name, inner)?;
                continue;
            }
            let value = ParamValue::from_yaml(v)
                .map_err(|reason| self.format_error(&format!("{node}: {name}"), &reason))?;
            self.entries.push(ParamFileEntry {
                node: node.to_owned(),
                name,
                value,
            });
        }
        Ok(())
    }
}

fn key_text(k: &serde_norway::Value) -> Option<String> {
    match k {
        serde_norway::Value::String(s) => Some(s.clone()),
        serde_norway::Value::Bool(b) => Some(b.to_string()),
        serde_norway::Value::Number(n) => Some(n.to_string()),
        _ => None,
    }
}

fn join_node(segments: &[String]) -> String {
    let parts: Vec<&str> = segments
        .iter()
        .map(|s| s.trim_matches('/'))
        .filter(|s| !s.is_empty())
        .collect();
    format!("/{}", parts.join("/"))
}

/// Whether the node key `pattern` of a parameter file (or of a `-p node:name:=v` rule)
/// applies to the node with the fully qualified name `fqn`, by rclcpp's rule: a leading
/// `/` is implied, `/**` stands for any number (zero included) of namespace tokens and
/// `/*` for exactly one token; everything else must be equal.
///
/// ```
/// use v2xpnp_ros::params::node_pattern_matches as m;
/// assert!(m("/**", "/talker") && m("/**", "/a/b/talker"));
/// assert!(m("/**/talker", "/talker") && m("/**/talker", "/a/b/talker"));
/// assert!(m("/*/talker", "/a/talker") && !m("/*/talker", "/talker"));
/// assert!(m("talker", "/talker") && !m("talker", "/ns/talker"));
/// assert!(m("/ns/*", "/ns/talker") && !m("/ns/*", "/ns/sub/talker"));
/// ```
pub fn node_pattern_matches(pattern: &str, fqn: &str) -> bool {
    fn m(p: &[&str], f: &[&str]) -> bool {
        match p.split_first() {
            None => f.is_empty(),
            Some((&"**", rest)) => (0..=f.len()).any(|k| m(rest, &f[k..])),
            Some((&"*", rest)) => !f.is_empty() && m(rest, &f[1..]),
            Some((lit, rest)) => f.first() == Some(lit) && m(rest, &f[1..]),
        }
    }
    let pattern = pattern.strip_prefix('/').unwrap_or(pattern);
    let Some(fqn) = fqn.strip_prefix('/') else {
        return false;
    };
    let p: Vec<&str> = pattern.split('/').collect();
    let f: Vec<&str> = if fqn.is_empty() {
        Vec::new()
    } else {
        fqn.split('/').collect()
    };
    m(&p, &f)
}
