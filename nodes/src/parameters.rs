//! A running node's ROS 2 parameters: every parameter it declares with its current
//! value, the few that may change at run time, and the rules for changing them (what
//! the parameter services of [`crate::param_services`] answer with).
//!
//! - **Listed**: every field of the node's parameter struct, dotted for nested
//!   structs (`static_pose.x`), plus `use_sim_time`, with the values the node started
//!   with (its defaults, parameter files and `-p` rules merged by
//!   [`NodeConfig`]), topic names as configured (not resolved), as rclcpp lists a
//!   node's declared parameters.
//! - **Settable at run time**: only the names in [`NodeParams::SETTABLE`] (thresholds
//!   and budgets the node reads on every step); every other parameter is read-only
//!   (its descriptor says so) and a set is refused with the reason.
//! - **A set** goes through the start-up rules: the new value is merged into the
//!   node's configuration as a later source and the struct is typed again
//!   ([`NodeConfig::typed`]: the same type errors, integers accepted for doubles) and
//!   validated ([`NodeParams::check`]: the same range errors); only then is it
//!   committed. The node picks the new struct up at its next step
//!   ([`LiveParams::changed`]) and applies the settable fields.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard};

use serde::de::DeserializeOwned;
use serde::Serialize;
use v2xpnp_ros::params::{NodeConfig, Param, ParamOrigin, ParamValue, Params, ParamsError};

/// A parameter that takes effect while the node runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Settable {
    /// Its name.
    pub name: &'static str,
    /// What it does (the descriptor's `description`).
    pub description: &'static str,
    /// Its valid range in words (the descriptor's `additional_constraints`).
    pub constraints: &'static str,
}

/// A node's parameter struct as the parameter services see it.
pub trait NodeParams: Serialize + DeserializeOwned + Clone + Send + Sync + 'static {
    /// The parameters that may change at run time (the node applies them at its
    /// next step); every other one is read-only.
    const SETTABLE: &'static [Settable];
    /// The node's own validation ([`crate::agent::AgentNodeParams::validate`]).
    ///
    /// # Errors
    ///
    /// [`ParamsError::Invalid`] naming the parameter.
    fn check(&self, fqn: &str) -> Result<(), ParamsError>;
}

/// `rcl_interfaces/msg/ParameterType` codes.
pub mod parameter_type {
    /// `PARAMETER_NOT_SET`: an unknown name.
    pub const NOT_SET: u8 = 0;
    /// `PARAMETER_BOOL`.
    pub const BOOL: u8 = 1;
    /// `PARAMETER_INTEGER`.
    pub const INTEGER: u8 = 2;
    /// `PARAMETER_DOUBLE`.
    pub const DOUBLE: u8 = 3;
    /// `PARAMETER_STRING`.
    pub const STRING: u8 = 4;
    /// `PARAMETER_BYTE_ARRAY` (no parameter of ours has it).
    pub const BYTE_ARRAY: u8 = 5;
    /// `PARAMETER_BOOL_ARRAY`.
    pub const BOOL_ARRAY: u8 = 6;
    /// `PARAMETER_INTEGER_ARRAY`.
    pub const INTEGER_ARRAY: u8 = 7;
    /// `PARAMETER_DOUBLE_ARRAY`.
    pub const DOUBLE_ARRAY: u8 = 8;
    /// `PARAMETER_STRING_ARRAY`.
    pub const STRING_ARRAY: u8 = 9;

    use v2xpnp_ros::params::ParamValue;

    /// The code of a value.
    pub fn of(v: &ParamValue) -> u8 {
        match v {
            ParamValue::Bool(_) => BOOL,
            ParamValue::Integer(_) => INTEGER,
            ParamValue::Double(_) => DOUBLE,
            ParamValue::String(_) => STRING,
            ParamValue::BoolArray(_) => BOOL_ARRAY,
            ParamValue::IntegerArray(_) => INTEGER_ARRAY,
            ParamValue::DoubleArray(_) => DOUBLE_ARRAY,
            ParamValue::StringArray(_) => STRING_ARRAY,
        }
    }
}

/// A parameter struct as ROS 2 parameters: one value per field, nested structs
/// flattened with `.` (`static_pose.x`), enums by the name they parse from.
///
/// # Errors
///
/// The field whose value is not a ROS 2 parameter value (a null, a nested
/// sequence).
pub fn flatten<T: Serialize>(value: &T) -> Result<BTreeMap<String, ParamValue>, String> {
    fn walk(
        prefix: &str,
        v: &serde_norway::Value,
        out: &mut BTreeMap<String, ParamValue>,
    ) -> Result<(), String> {
        match v {
            serde_norway::Value::Mapping(m) => {
                for (k, v) in m {
                    let key = k
                        .as_str()
                        .ok_or_else(|| format!("{prefix}: a key that is not a string"))?;
                    let name = if prefix.is_empty() {
                        key.to_owned()
                    } else {
                        format!("{prefix}.{key}")
                    };
                    walk(&name, v, out)?;
                }
                Ok(())
            }
            leaf => {
                let value = ParamValue::from_yaml(leaf).map_err(|e| format!("`{prefix}` {e}"))?;
                out.insert(prefix.to_owned(), value);
                Ok(())
            }
        }
    }
    let tree = serde_norway::to_value(value).map_err(|e| e.to_string())?;
    let mut out = BTreeMap::new();
    walk("", &tree, &mut out)?;
    Ok(out)
}

/// What `~/describe_parameters` says of one parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct Descriptor {
    /// The name.
    pub name: String,
    /// Its [`parameter_type`] code ([`parameter_type::NOT_SET`]: not declared).
    pub type_code: u8,
    /// What it does (settable parameters; empty for the others).
    pub description: String,
    /// Its valid range, or why it is read-only.
    pub additional_constraints: String,
    /// Whether a set is refused.
    pub read_only: bool,
}

/// `use_sim_time`: the clock is chosen at start-up.
const USE_SIM_TIME: &str = "use_sim_time";

#[derive(Debug)]
struct State<T> {
    cfg: NodeConfig,
    use_sim_time: bool,
    node: T,
    values: BTreeMap<String, ParamValue>,
}

/// The parameters of one running node, shared by the node and its parameter
/// services (see the module docs).
#[derive(Debug)]
pub struct LiveParams<T> {
    fqn: String,
    state: Mutex<State<T>>,
    generation: AtomicU64,
}

impl<T: NodeParams> LiveParams<T> {
    /// The parameters of the node configured by `cfg`, which started with
    /// `params` (`cfg.typed()`, validated, topics not yet resolved).
    ///
    /// # Errors
    ///
    /// [`ParamsError::Invalid`] when a field is not a parameter value.
    pub fn new(cfg: &NodeConfig, params: &Params<T>) -> Result<Self, ParamsError> {
        let fqn = cfg.fqn();
        let values = values_of(&fqn, params.use_sim_time, &params.node)?;
        Ok(Self {
            state: Mutex::new(State {
                cfg: cfg.clone(),
                use_sim_time: params.use_sim_time,
                node: params.node.clone(),
                values,
            }),
            fqn,
            generation: AtomicU64::new(0),
        })
    }

    /// The node's fully qualified name.
    pub fn fqn(&self) -> &str {
        &self.fqn
    }

    fn lock(&self) -> MutexGuard<'_, State<T>> {
        // A panic while holding the lock cannot leave the state half-written (it is
        // replaced whole): go on with it.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Every parameter name, sorted.
    pub fn names(&self) -> Vec<String> {
        self.lock().values.keys().cloned().collect()
    }

    /// `~/list_parameters` as rclcpp answers it: with no `prefixes`, the names with
    /// fewer than `depth` dots (`0`: all); else the names equal to a prefix or below
    /// `prefix.` within `depth` more levels. Returns the names and the distinct
    /// namespaces (up to the last dot) among them.
    pub fn list(&self, prefixes: &[String], depth: u64) -> (Vec<String>, Vec<String>) {
        let within = |s: &str| depth == 0 || (s.matches('.').count() as u64) < depth;
        let mut names = Vec::new();
        let mut namespaces: Vec<String> = Vec::new();
        for name in self.lock().values.keys() {
            let all = prefixes.is_empty() && within(name);
            let under = prefixes.iter().any(|p| {
                name == p
                    || name
                        .strip_prefix(p.as_str())
                        .filter(|rest| rest.starts_with('.'))
                        .is_some_and(within)
            });
            if all || under {
                names.push(name.clone());
                if let Some((ns, _)) = name.rsplit_once('.') {
                    if !namespaces.iter().any(|n| n == ns) {
                        namespaces.push(ns.to_owned());
                    }
                }
            }
        }
        (names, namespaces)
    }

    /// The value of `name`, `None` when the node has no such parameter.
    pub fn get(&self, name: &str) -> Option<ParamValue> {
        self.lock().values.get(name).cloned()
    }

    /// The descriptor of `name` (type [`parameter_type::NOT_SET`] when unknown).
    pub fn describe(&self, name: &str) -> Descriptor {
        let type_code = self
            .get(name)
            .map_or(parameter_type::NOT_SET, |v| parameter_type::of(&v));
        let settable = T::SETTABLE.iter().find(|s| s.name == name);
        Descriptor {
            name: name.to_owned(),
            type_code,
            description: settable.map_or(String::new(), |s| s.description.to_owned()),
            additional_constraints: match settable {
                Some(s) => s.constraints.to_owned(),
                None if type_code == parameter_type::NOT_SET => String::new(),
                None => "read-only: read at start-up (restart the node to change it)".into(),
            },
            read_only: settable.is_none(),
        }
    }

    /// The names [`LiveParams::set`] accepts.
    pub fn settable(&self) -> Vec<&'static str> {
        T::SETTABLE.iter().map(|s| s.name).collect()
    }

    /// `~/set_parameters` for one parameter: `None` asks to unset it (refused: every
    /// parameter of ours always has a value).
    ///
    /// # Errors
    ///
    /// The reason, for the `reason` of `SetParametersResult`: an unknown or
    /// read-only parameter, a value of the wrong type, a value out of range.
    pub fn set(&self, name: &str, value: Option<ParamValue>) -> Result<(), String> {
        self.set_atomically(&[(name.to_owned(), value)])
    }

    /// `~/set_parameters_atomically`: all of them or none.
    ///
    /// # Errors
    ///
    /// As [`LiveParams::set`], for the first one refused.
    pub fn set_atomically(&self, changes: &[(String, Option<ParamValue>)]) -> Result<(), String> {
        let mut state = self.lock();
        let mut cfg = state.cfg.clone();
        for (name, value) in changes {
            let Some(old) = state.values.get(name) else {
                return Err(format!(
                    "parameter '{name}' cannot be set: {} does not declare it",
                    self.fqn
                ));
            };
            if !T::SETTABLE.iter().any(|s| s.name == name) {
                return Err(format!(
                    "parameter '{name}' is read-only: {} reads it at start-up only (restart \
                     the node to change it); settable at run time: {}",
                    self.fqn,
                    self.settable().join(", ")
                ));
            }
            let Some(value) = value else {
                return Err(format!(
                    "parameter '{name}' cannot be unset (every parameter of {} has a value)",
                    self.fqn
                ));
            };
            // An integer fits a double, as in a parameter file.
            let fits = parameter_type::of(old) == parameter_type::of(value)
                || matches!(
                    (old, value),
                    (ParamValue::Double(_), ParamValue::Integer(_))
                );
            if !fits {
                return Err(format!(
                    "parameter '{name}' has type {}, not {} (`{value}`)",
                    old.type_name(),
                    value.type_name()
                ));
            }
            cfg.set_param(
                name,
                Param {
                    value: value.clone(),
                    origin: ParamOrigin::Service {
                        service: format!("{}/set_parameters", self.fqn),
                    },
                },
            );
        }
        let typed = cfg.typed::<T>().map_err(|e| e.to_string())?;
        typed.node.check(&self.fqn).map_err(|e| e.to_string())?;
        let values =
            values_of(&self.fqn, state.use_sim_time, &typed.node).map_err(|e| e.to_string())?;
        for (name, _) in changes {
            tracing::info!(
                "{}: parameter {name} set to {} (was {})",
                self.fqn,
                values
                    .get(name)
                    .map_or_else(String::new, ToString::to_string),
                state
                    .values
                    .get(name)
                    .map_or_else(String::new, ToString::to_string)
            );
        }
        *state = State {
            cfg,
            use_sim_time: state.use_sim_time,
            node: typed.node,
            values,
        };
        self.generation.fetch_add(1, Ordering::SeqCst);
        Ok(())
    }

    /// The parameters now.
    pub fn current(&self) -> T {
        self.lock().node.clone()
    }

    /// The parameters if they changed since `seen` (start it at 0), which it
    /// updates: what a node calls at each step.
    pub fn changed(&self, seen: &mut u64) -> Option<T> {
        let g = self.generation.load(Ordering::SeqCst);
        if g == *seen {
            return None;
        }
        let state = self.lock();
        *seen = self.generation.load(Ordering::SeqCst);
        Some(state.node.clone())
    }
}

fn values_of<T: Serialize>(
    fqn: &str,
    use_sim_time: bool,
    node: &T,
) -> Result<BTreeMap<String, ParamValue>, ParamsError> {
    let mut values = flatten(node).map_err(|reason| ParamsError::Invalid {
        node: fqn.to_owned(),
        reason,
    })?;
    values.insert(USE_SIM_TIME.to_owned(), ParamValue::Bool(use_sim_time));
    Ok(values)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::agent::AgentNodeParams;
    use crate::fusion::FusionNodeParams;

    fn cfg(name: &str, args: &[&str]) -> NodeConfig {
        let mut all = vec!["--ros-args", "-r", "__ns:=/cav1"];
        all.extend_from_slice(args);
        NodeConfig::from_args(name, "/", all).unwrap()
    }

    fn live<T: NodeParams>(c: &NodeConfig) -> LiveParams<T> {
        LiveParams::new(c, &c.typed::<T>().unwrap()).unwrap()
    }

    fn fusion() -> LiveParams<FusionNodeParams> {
        let c = cfg(
            "fusion_node",
            &[
                "-p",
                "agent_id:=cav1",
                "-p",
                "agent_index:=1",
                "-p",
                "comm_range_m:=40.0",
            ],
        );
        live(&c)
    }

    /// Every listed value, given back as `-p` rules, types the same struct: the
    /// list is the whole parameter set, each value of the type the node declares.
    fn round_trips<T: NodeParams + PartialEq + std::fmt::Debug>(name: &str, args: &[&str]) {
        let c = cfg(name, args);
        let typed = c.typed::<T>().unwrap();
        let l = LiveParams::new(&c, &typed).unwrap();
        let mut rules = vec!["--ros-args".to_owned()];
        for n in l.names() {
            rules.push("-p".into());
            rules.push(format!("{n}:={}", l.get(&n).unwrap().to_yaml()));
        }
        let again = NodeConfig::from_args(name, "/", rules)
            .unwrap()
            .typed::<T>()
            .unwrap();
        assert_eq!(again.node, typed.node, "{name}");
        assert_eq!(again.use_sim_time, typed.use_sim_time);
    }

    #[test]
    fn the_list_is_every_parameter_with_its_value() {
        round_trips::<AgentNodeParams>(
            "agent_node",
            &[
                "-p",
                "agent_id:=cav1",
                "-p",
                "static_pose.yaw:=0.5",
                "-p",
                "use_sim_time:=true",
            ],
        );
        round_trips::<FusionNodeParams>("fusion_node", &["-p", "collaboration_mode:=v2v"]);
        let l = fusion();
        assert_eq!(l.get("comm_range_m"), Some(ParamValue::Double(40.0)));
        assert_eq!(l.get("track_max_missed"), Some(ParamValue::Integer(2)));
        assert_eq!(
            l.get("collaboration_mode"),
            Some(ParamValue::String("vc".into()))
        );
        assert_eq!(
            l.get("objects_topic"),
            Some(ParamValue::String("perception/objects".into()))
        );
        assert_eq!(l.get("use_sim_time"), Some(ParamValue::Bool(false)));
        assert_eq!(l.get("nope"), None);
        let a = live::<AgentNodeParams>(&cfg("agent_node", &["-p", "agent_id:=cav1"]));
        assert_eq!(a.get("static_pose.yaw"), Some(ParamValue::Double(0.0)));
        for s in FusionNodeParams::SETTABLE {
            assert!(l.get(s.name).is_some(), "{} is a parameter", s.name);
        }
        for s in AgentNodeParams::SETTABLE {
            assert!(a.get(s.name).is_some(), "{} is a parameter", s.name);
        }
    }

    #[test]
    fn list_follows_rclcpp() {
        let a = live::<AgentNodeParams>(&cfg("agent_node", &["-p", "agent_id:=cav1"]));
        let (all, ns) = a.list(&[], 0);
        assert_eq!(all, a.names());
        assert_eq!(ns, vec!["static_pose".to_owned()]);
        let (top, ns) = a.list(&[], 1);
        assert!(top.iter().all(|n| !n.contains('.')) && top.contains(&"use_sim_time".into()));
        assert!(ns.is_empty());
        let (pose, _) = a.list(&["static_pose".into()], 0);
        assert_eq!(pose.len(), 6);
        assert!(pose.iter().all(|n| n.starts_with("static_pose.")));
        // A prefix matches whole segments only ("static" is no prefix of them).
        assert!(a.list(&["static".into()], 0).0.is_empty());
        assert!(a.list(&["static_pose".into()], 1).0.is_empty());
    }

    #[test]
    fn sets_follow_the_start_up_rules() {
        let l = fusion();
        let mut seen = 0;
        assert!(l.changed(&mut seen).is_none());
        l.set("comm_range_m", Some(ParamValue::Double(12.5)))
            .unwrap();
        assert_eq!(l.changed(&mut seen).unwrap().comm_range_m, 12.5);
        assert!(l.changed(&mut seen).is_none(), "reported once");
        // An integer for a double, as at start-up.
        l.set("comm_range_m", Some(ParamValue::Integer(30)))
            .unwrap();
        assert_eq!(l.get("comm_range_m"), Some(ParamValue::Double(30.0)));

        let refused = |name: &str, value: Option<ParamValue>| {
            let e = l.set(name, value).unwrap_err();
            assert_eq!(l.get("comm_range_m"), Some(ParamValue::Double(30.0)));
            e
        };
        let e = refused("agent_id", Some(ParamValue::String("cav2".into())));
        assert!(e.contains("read-only") && e.contains("comm_range_m"), "{e}");
        let e = refused("use_sim_time", Some(ParamValue::Bool(true)));
        assert!(e.contains("read-only"), "{e}");
        let e = refused("comm_range_m", Some(ParamValue::Double(-1.0)));
        assert!(e.contains("`comm_range_m` must be > 0"), "{e}");
        let e = refused("comm_range_m", Some(ParamValue::String("far".into())));
        assert!(e.contains("has type double, not string"), "{e}");
        let e = refused("track_max_missed", Some(ParamValue::Double(1.5)));
        assert!(e.contains("has type integer, not double"), "{e}");
        let e = refused("comm_range_m", None);
        assert!(e.contains("cannot be unset"), "{e}");
        let e = refused("no_such", Some(ParamValue::Bool(true)));
        assert!(e.contains("does not declare"), "{e}");
        assert!(l.changed(&mut seen).is_some_and(|p| p.comm_range_m == 30.0));

        // All or nothing.
        let e = l
            .set_atomically(&[
                ("comm_range_m".into(), Some(ParamValue::Double(5.0))),
                ("device".into(), Some(ParamValue::String("cuda".into()))),
            ])
            .unwrap_err();
        assert!(e.contains("'device' is read-only"), "{e}");
        assert_eq!(l.get("comm_range_m"), Some(ParamValue::Double(30.0)));
        assert!(l.changed(&mut seen).is_none());
        l.set_atomically(&[
            ("comm_range_m".into(), Some(ParamValue::Double(5.0))),
            ("track_gate_m".into(), Some(ParamValue::Double(4.0))),
        ])
        .unwrap();
        let p = l.changed(&mut seen).unwrap();
        assert_eq!((p.comm_range_m, p.track_gate_m), (5.0, 4.0));
        assert_eq!(l.current(), p);
    }

    #[test]
    fn descriptors_say_what_is_read_only() {
        let l = fusion();
        let d = l.describe("comm_range_m");
        assert_eq!(d.type_code, parameter_type::DOUBLE);
        assert!(!d.read_only && !d.description.is_empty());
        let d = l.describe("agent_id");
        assert_eq!(d.type_code, parameter_type::STRING);
        assert!(d.read_only && d.additional_constraints.contains("read-only"));
        assert_eq!(l.describe("use_sim_time").type_code, parameter_type::BOOL);
        let d = l.describe("nope");
        assert_eq!(d.type_code, parameter_type::NOT_SET);
    }
}
