//! One node's configuration: its parameter files and `--ros-args` merged in
//! command-line order, its name, namespace and topic resolution.

use std::collections::BTreeMap;

use serde::de::DeserializeOwned;

use super::de::{DeError, Tree, TreeDe};
use super::*;

/// The configuration of one node: its final name and namespace, its merged parameters,
/// the remaps that apply to it, its log level and its non-ROS arguments.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeConfig {
    name: String,
    namespace: String,
    params: BTreeMap<String, Param>,
    remaps: Vec<RemapRule>,
    log_level: Option<LogLevel>,
    args: Vec<String>,
}

impl NodeConfig {
    /// Parses `args` (without the program name) and resolves them for a node whose
    /// default name and namespace are `default_name` and `default_namespace`.
    ///
    /// # Errors
    ///
    /// As [`RosArgs::parse`] and [`NodeConfig::resolve`].
    pub fn from_args<I, S>(default_name: &str, default_namespace: &str, args: I) -> Result<Self>
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        Self::resolve(default_name, default_namespace, &RosArgs::parse(args)?)
    }

    /// [`NodeConfig::from_args`] on this process's command line.
    ///
    /// # Errors
    ///
    /// As [`NodeConfig::from_args`].
    pub fn from_env(default_name: &str, default_namespace: &str) -> Result<Self> {
        Self::from_args(default_name, default_namespace, std::env::args().skip(1))
    }

    /// Applies `ros_args` to a node: the first `__node` and `__ns` rules that apply
    /// rename it, then parameter files (entries whose node key matches the final fully
    /// qualified name) and `-p` rules are merged in command-line order, later values
    /// overriding earlier ones.
    ///
    /// # Errors
    ///
    /// [`ParamsError::InvalidName`] for the final name or namespace, the errors of
    /// [`ParamFile::load`] for a parameter file.
    pub fn resolve(
        default_name: &str,
        default_namespace: &str,
        ros_args: &RosArgs,
    ) -> Result<Self> {
        let mut namespace = if default_namespace.is_empty() {
            "/".to_owned()
        } else if default_namespace.starts_with('/') {
            default_namespace.to_owned()
        } else {
            format!("/{default_namespace}")
        };
        let mut name = default_name.to_owned();
        let applying = || {
            ros_args
                .remaps
                .iter()
                .filter(|r| r.applies_to(default_name))
        };
        if let Some(n) = applying().find_map(|r| match &r.kind {
            RemapKind::NodeName(n) => Some(n.clone()),
            _ => None,
        }) {
            name = n;
        }
        if let Some(ns) = applying().find_map(|r| match &r.kind {
            RemapKind::Namespace(ns) => Some(ns.clone()),
            _ => None,
        }) {
            namespace = ns;
        }
        validate_node_name(&name)?;
        validate_namespace(&namespace)?;
        let fqn = fqn_of(&name, &namespace);

        let mut params = BTreeMap::new();
        for spec in &ros_args.params {
            match spec {
                ParamSpec::File(path) => {
                    let file = ParamFile::load(path)?;
                    apply_file(&mut params, &file, &fqn);
                }
                ParamSpec::Rule {
                    node,
                    name: pname,
                    value,
                    text,
                } => {
                    let applies = node
                        .as_deref()
                        .is_none_or(|n| n == name || node_pattern_matches(n, &fqn));
                    if applies {
                        params.insert(
                            pname.clone(),
                            Param {
                                value: value.clone(),
                                origin: ParamOrigin::Rule { rule: text.clone() },
                            },
                        );
                    }
                }
            }
        }
        let remaps = ros_args
            .remaps
            .iter()
            .filter(|r| matches!(r.kind, RemapKind::Name { .. }) && r.applies_to(&name))
            .cloned()
            .collect();
        let dotted = fqn.trim_start_matches('/').replace('/', ".");
        let log_level = ros_args
            .log_levels
            .iter()
            .rev()
            .find(|r| {
                r.logger
                    .as_deref()
                    .is_some_and(|l| l == name || l == dotted)
            })
            .or_else(|| {
                ros_args
                    .log_levels
                    .iter()
                    .rev()
                    .find(|r| r.logger.is_none())
            })
            .map(|r| r.level);
        Ok(NodeConfig {
            name,
            namespace,
            params,
            remaps,
            log_level,
            args: ros_args.non_ros.clone(),
        })
    }

    /// Merges a parsed parameter file into this node's parameters (its entries for
    /// this node override what is there), as a `--params-file` at the end would.
    pub fn apply_file(&mut self, file: &ParamFile) {
        let fqn = self.fqn();
        apply_file(&mut self.params, file, &fqn);
    }

    /// The node's final name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The node's final namespace (`/` for the root).
    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    /// The fully qualified name, `/ns/name`.
    pub fn fqn(&self) -> String {
        fqn_of(&self.name, &self.namespace)
    }

    /// Every parameter set for this node, by name.
    pub fn params(&self) -> &BTreeMap<String, Param> {
        &self.params
    }

    /// One parameter.
    pub fn param(&self, name: &str) -> Option<&Param> {
        self.params.get(name)
    }

    /// Sets one parameter as a later source would (a parameter service at run
    /// time); [`NodeConfig::typed`] then checks it like any other.
    pub fn set_param(&mut self, name: &str, param: Param) {
        self.params.insert(name.to_owned(), param);
    }

    /// The arguments outside `--ros-args`.
    pub fn args(&self) -> &[String] {
        &self.args
    }

    /// The log level for this node: the last `--log-level` naming its logger (its name
    /// or `ns.name`), else the last one without a logger.
    pub fn log_level(&self) -> Option<LogLevel> {
        self.log_level
    }

    /// The remap rules that apply to this node's topic names, in order.
    pub fn remaps(&self) -> &[RemapRule] {
        &self.remaps
    }

    /// Resolves a topic name the node uses (a parameter such as `points_topic`, or a
    /// literal): expanded against the node's name and namespace, then remapped by the
    /// first rule whose expanded `from` equals it (its `to`, expanded).
    ///
    /// # Errors
    ///
    /// [`ParamsError::InvalidName`] as [`expand_topic_name`].
    pub fn resolve_topic(&self, name: &str) -> Result<String> {
        let expanded = expand_topic_name(name, &self.name, &self.namespace)?;
        for rule in &self.remaps {
            if let RemapKind::Name { from, to } = &rule.kind {
                if expand_topic_name(from, &self.name, &self.namespace)? == expanded {
                    return expand_topic_name(to, &self.name, &self.namespace);
                }
            }
        }
        Ok(expanded)
    }

    /// Fills the node's parameter struct `T` from the merged parameters (nested
    /// structs take dotted names: `model.config`), after taking out the standard ones
    /// ([`STANDARD_PARAMS`]). Declare `T` with `#[serde(default)]` (and a `Default`)
    /// for parameters with defaults; a parameter `T` does not declare is an error,
    /// with or without `deny_unknown_fields`.
    ///
    /// # Errors
    ///
    /// [`ParamsError::Type`] or [`ParamsError::Unknown`] naming the parameter and where
    /// it was set, [`ParamsError::Invalid`] for a missing required parameter.
    pub fn typed<T: DeserializeOwned>(&self) -> Result<Params<T>> {
        let mut use_sim_time = false;
        let mut own = Vec::new();
        for (name, param) in &self.params {
            match name.as_str() {
                "use_sim_time" => match param.value {
                    ParamValue::Bool(b) => use_sim_time = b,
                    ref other => {
                        return Err(ParamsError::Type {
                            param: name.clone(),
                            origin: param.origin.clone(),
                            reason: format!("expected a bool, got {} `{other}`", other.type_name()),
                        })
                    }
                },
                _ => own.push((name.as_str(), param)),
            }
        }
        let root = Tree::build(&own).map_err(|reason| ParamsError::Invalid {
            node: self.fqn(),
            reason,
        })?;
        let node = T::deserialize(TreeDe {
            tree: &root,
            path: "",
        })
        .map_err(|e| match e {
            DeError::Done(e) => *e,
            DeError::Msg(reason) => ParamsError::Invalid {
                node: self.fqn(),
                reason,
            },
        })?;
        Ok(Params { use_sim_time, node })
    }
}

fn fqn_of(name: &str, namespace: &str) -> String {
    if namespace == "/" {
        format!("/{name}")
    } else {
        format!("{namespace}/{name}")
    }
}

fn apply_file(params: &mut BTreeMap<String, Param>, file: &ParamFile, fqn: &str) {
    for e in file.for_node(fqn) {
        params.insert(
            e.name.clone(),
            Param {
                value: e.value.clone(),
                origin: ParamOrigin::File {
                    path: file.path.clone(),
                    section: e.node.clone(),
                },
            },
        );
    }
}

/// A node's typed parameters: the standard ones and its own `T`.
#[derive(Debug, Clone, PartialEq)]
pub struct Params<T> {
    /// `use_sim_time`: take time from `/clock` (bag replay) instead of the system clock.
    pub use_sim_time: bool,
    /// The node's own parameters.
    pub node: T,
}
