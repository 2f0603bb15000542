//! Walks the actions of a launch file in order, with ROS 2 launch's scoping, and
//! collects the processes.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use serde_norway::{Mapping, Value};

use super::subst::{self, Part};
use super::{
    eval, find_command, find_node_executable, find_pkg_prefix, find_pkg_share, ArgInfo,
    LaunchDescription, LaunchError, LaunchOptions, NodeInfo, Output, ParamArg, ProcessSpec,
};
use crate::params::{self, ParamValue};

/// Deeper includes than this are taken for a cycle.
const MAX_INCLUDE_DEPTH: usize = 32;

const ACTIONS: &str = "arg, let, node, executable, include, group, timer, \
                       push-ros-namespace, set_parameter, set_remap, set_env, unset_env";

const SUBSTITUTIONS: &str = "var, env, optenv, find-pkg-share, find-pkg-prefix, dirname, \
                             filename, anon, not, and, or, equals, not-equals, eval";

/// Attributes of `node` and `executable` both take.
const PROCESS_ATTRS: &[&str] = &[
    "cwd",
    "env",
    "output",
    "launch-prefix",
    "respawn",
    "respawn_delay",
    "respawn_max_retries",
    "on_exit",
    "required",
    "sigterm_timeout",
    "sigkill_timeout",
    "emulate_tty",
];

/// What an action sees and may change: launch configurations (arguments and
/// variables), the pushed namespace, environment changes, global parameters and
/// remaps. A scoped group works on a copy.
#[derive(Debug, Clone, Default)]
struct Scope {
    configs: BTreeMap<String, String>,
    ros_namespace: Option<String>,
    env: BTreeMap<String, Option<String>>,
    global_params: Vec<(String, ParamValue)>,
    remaps: Vec<(String, String)>,
    /// Seconds after launch the processes declared here start (`timer`).
    delay_secs: f64,
}

/// The file being read, for `$(dirname)`, relative paths and error locations.
struct File<'t> {
    path: PathBuf,
    dir: PathBuf,
    text: &'t str,
}

impl File<'_> {
    fn err(&self, key: &str, needle: Option<&str>, reason: impl Into<String>) -> LaunchError {
        let line = needle
            .and_then(|n| n.lines().next())
            .filter(|n| !n.trim().is_empty())
            .and_then(|n| self.text.lines().position(|l| l.contains(n)))
            .map(|i| i + 1);
        LaunchError::Entity {
            path: self.path.clone(),
            line,
            key: key.to_owned(),
            reason: reason.into(),
        }
    }

    fn relative(&self, p: &str) -> PathBuf {
        let p = Path::new(p);
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.dir.join(p)
        }
    }
}

struct State<'o> {
    opts: &'o LaunchOptions,
    processes: Vec<ProcessSpec>,
    args: Vec<ArgInfo>,
    labels: BTreeSet<String>,
    anon: BTreeMap<String, String>,
}

pub(super) fn load(path: &Path, opts: &LaunchOptions) -> Result<LaunchDescription, LaunchError> {
    let text = std::fs::read_to_string(path).map_err(|source| LaunchError::Io {
        path: path.to_owned(),
        source,
    })?;
    load_str(&text, path, opts)
}

pub(super) fn load_str(
    text: &str,
    path: &Path,
    opts: &LaunchOptions,
) -> Result<LaunchDescription, LaunchError> {
    let mut state = State {
        opts,
        processes: Vec::new(),
        args: Vec::new(),
        labels: BTreeSet::new(),
        anon: BTreeMap::new(),
    };
    let mut scope = Scope {
        configs: opts.args.iter().cloned().collect(),
        ..Scope::default()
    };
    state.run_file(text, path, &mut scope, 0)?;
    let declared: BTreeSet<&str> = state.args.iter().map(|a| a.name.as_str()).collect();
    for (name, _) in &opts.args {
        if !declared.contains(name.as_str()) {
            return Err(LaunchError::Arg {
                arg: name.clone(),
                reason: format!(
                    "not declared by {} or the files it includes (declared: {})",
                    path.display(),
                    if declared.is_empty() {
                        "none".to_owned()
                    } else {
                        declared.iter().copied().collect::<Vec<_>>().join(", ")
                    }
                ),
            });
        }
    }
    Ok(LaunchDescription {
        file: path.to_owned(),
        args: state.args,
        processes: state.processes,
    })
}

/// The attributes of one action.
struct Attrs<'a> {
    map: &'a Mapping,
    key: &'a str,
}

fn scalar_text(v: &Value) -> Option<String> {
    match v {
        Value::String(s) => Some(s.clone()),
        Value::Bool(b) => Some(b.to_string()),
        Value::Number(n) => Some(n.to_string()),
        _ => None,
    }
}

impl<'a> Attrs<'a> {
    fn new(file: &File<'_>, v: &'a Value, key: &'a str) -> Result<Self, LaunchError> {
        match v {
            Value::Mapping(map) => Ok(Attrs { map, key }),
            _ => Err(file.err(key, None, "expected a mapping of attributes")),
        }
    }

    fn check(&self, file: &File<'_>, allowed: &[&str]) -> Result<(), LaunchError> {
        for k in self.map.keys() {
            let name = scalar_text(k).unwrap_or_default();
            if name == "if" || name == "unless" || allowed.contains(&name.as_str()) {
                continue;
            }
            let mut known: Vec<&str> = allowed.to_vec();
            known.sort_unstable();
            return Err(file.err(
                &format!("{}.{name}", self.key),
                Some(&format!("{name}:")),
                format!(
                    "unknown attribute `{name}` (known: {}, if, unless)",
                    known.join(", ")
                ),
            ));
        }
        Ok(())
    }

    fn raw(&self, name: &str) -> Option<&'a Value> {
        self.map.get(name)
    }

    fn key_of(&self, name: &str) -> String {
        format!("{}.{name}", self.key)
    }

    /// The attribute as text, before substitution.
    fn text(&self, file: &File<'_>, name: &str) -> Result<Option<String>, LaunchError> {
        match self.raw(name) {
            None => Ok(None),
            Some(v) => scalar_text(v).map(Some).ok_or_else(|| {
                file.err(
                    &self.key_of(name),
                    Some(&format!("{name}:")),
                    "expected a string",
                )
            }),
        }
    }

    fn list(&self, file: &File<'_>, name: &str) -> Result<Option<&'a [Value]>, LaunchError> {
        match self.raw(name) {
            None => Ok(None),
            Some(Value::Sequence(s)) => Ok(Some(s)),
            Some(_) => Err(file.err(
                &self.key_of(name),
                Some(&format!("{name}:")),
                "expected a list",
            )),
        }
    }
}

fn bool_text(s: &str) -> Option<bool> {
    match s.to_ascii_lowercase().as_str() {
        "true" | "1" => Some(true),
        "false" | "0" => Some(false),
        _ => None,
    }
}

fn make_namespace(base: Option<&str>, ns: Option<&str>) -> Option<String> {
    let joined = match (base, ns.filter(|n| !n.is_empty())) {
        (_, Some(ns)) if ns.starts_with('/') => ns.to_owned(),
        (Some(base), Some(ns)) => format!("{}/{ns}", base.trim_end_matches('/')),
        (None, Some(ns)) => ns.to_owned(),
        (base, None) => base?.to_owned(),
    };
    let abs = if joined.starts_with('/') {
        joined
    } else {
        format!("/{joined}")
    };
    Some(if abs.len() > 1 {
        abs.trim_end_matches('/').to_owned()
    } else {
        abs
    })
}

/// Attributes both process actions share.
struct Common {
    env: BTreeMap<String, Option<String>>,
    cwd: Option<PathBuf>,
    output: Output,
    prefix: Vec<String>,
    required: bool,
    respawn: bool,
    respawn_delay_secs: f64,
    respawn_max_retries: i64,
    sigterm_timeout_secs: f64,
    sigkill_timeout_secs: f64,
    start_delay_secs: f64,
}

impl State<'_> {
    fn run_file(
        &mut self,
        text: &str,
        path: &Path,
        scope: &mut Scope,
        depth: usize,
    ) -> Result<(), LaunchError> {
        let doc: Value = serde_norway::from_str(text).map_err(|source| LaunchError::Yaml {
            path: path.to_owned(),
            source,
        })?;
        let dir = path
            .parent()
            .map(|d| {
                if d.as_os_str().is_empty() {
                    Path::new(".")
                } else {
                    d
                }
            })
            .unwrap_or(Path::new("."));
        let dir = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
        let file = File {
            path: path.to_owned(),
            dir,
            text,
        };
        let Value::Mapping(top) = &doc else {
            return Err(file.err(
                "(top level)",
                None,
                "expected `launch:` and a list of actions",
            ));
        };
        for k in top.keys() {
            if k.as_str() != Some("launch") {
                let name = scalar_text(k).unwrap_or_default();
                return Err(file.err(
                    &name,
                    Some(&format!("{name}:")),
                    "a launch file has one top-level key, `launch:`",
                ));
            }
        }
        match top.get("launch") {
            Some(Value::Sequence(actions)) => {
                self.run_actions(&file, actions, "launch", scope, depth)
            }
            Some(Value::Null) => Ok(()),
            _ => Err(file.err("launch", Some("launch:"), "expected a list of actions")),
        }
    }

    fn run_actions(
        &mut self,
        file: &File<'_>,
        actions: &[Value],
        key: &str,
        scope: &mut Scope,
        depth: usize,
    ) -> Result<(), LaunchError> {
        for (i, a) in actions.iter().enumerate() {
            let ikey = format!("{key}[{i}]");
            let kind_and_body = match a {
                Value::Mapping(m) if m.len() == 1 => m.iter().next(),
                _ => None,
            };
            let Some((kind, body)) = kind_and_body else {
                return Err(file.err(
                    &ikey,
                    None,
                    "an action is a mapping with one key (`- node: {...}`)",
                ));
            };
            let kind = scalar_text(kind).unwrap_or_default();
            let akey = format!("{ikey}.{kind}");
            self.action(file, &kind, body, &akey, scope, depth)?;
        }
        Ok(())
    }

    fn condition(
        &mut self,
        file: &File<'_>,
        attrs: &Attrs<'_>,
        scope: &Scope,
    ) -> Result<bool, LaunchError> {
        for (name, want) in [("if", true), ("unless", false)] {
            let Some(raw) = attrs.text(file, name)? else {
                continue;
            };
            let value = self.expand(file, scope, &attrs.key_of(name), &raw)?;
            let b = bool_text(value.trim()).ok_or_else(|| {
                file.err(
                    &attrs.key_of(name),
                    Some(&raw),
                    format!("a condition must be true, false, 1 or 0, got `{value}`"),
                )
            })?;
            if b != want {
                return Ok(false);
            }
        }
        Ok(true)
    }

    fn action(
        &mut self,
        file: &File<'_>,
        kind: &str,
        body: &Value,
        key: &str,
        scope: &mut Scope,
        depth: usize,
    ) -> Result<(), LaunchError> {
        if kind == "group" {
            return self.group(file, body, key, scope, depth);
        }
        if kind == "timer" {
            return self.timer(file, body, key, scope, depth);
        }
        let known = [
            "arg",
            "let",
            "node",
            "executable",
            "include",
            "push-ros-namespace",
            "push_ros_namespace",
            "set_parameter",
            "set_remap",
            "set_env",
            "unset_env",
        ];
        if !known.contains(&kind) {
            return Err(file.err(
                key,
                Some(&format!("{kind}:")),
                format!("unknown action `{kind}` (supported: {ACTIONS})"),
            ));
        }
        let attrs = Attrs::new(file, body, key)?;
        if !self.condition(file, &attrs, scope)? {
            return Ok(());
        }
        match kind {
            "arg" => self.arg(file, &attrs, scope),
            "let" => {
                attrs.check(file, &["name", "value"])?;
                let name = self.required(file, &attrs, scope, "name")?;
                let value = self.required(file, &attrs, scope, "value")?;
                scope.configs.insert(name, value);
                Ok(())
            }
            "node" => self.node(file, &attrs, scope),
            "executable" => self.executable(file, &attrs, scope),
            "include" => self.include(file, &attrs, scope, depth),
            "push-ros-namespace" | "push_ros_namespace" => {
                attrs.check(file, &["namespace"])?;
                let ns = self.required(file, &attrs, scope, "namespace")?;
                let full = make_namespace(scope.ros_namespace.as_deref(), Some(&ns));
                if let Some(full) = &full {
                    params::validate_namespace(full).map_err(|e| {
                        file.err(&attrs.key_of("namespace"), Some(&ns), e.to_string())
                    })?;
                }
                scope.ros_namespace = full;
                Ok(())
            }
            "set_parameter" => {
                attrs.check(file, &["name", "value"])?;
                let name = self.required(file, &attrs, scope, "name")?;
                let raw = attrs
                    .raw("value")
                    .ok_or_else(|| file.err(key, None, "missing attribute `value`"))?;
                let value = self.param_value(file, scope, &attrs.key_of("value"), raw, None)?;
                scope.global_params.push((name, value));
                Ok(())
            }
            "set_remap" => {
                attrs.check(file, &["from", "to"])?;
                let from = self.required(file, &attrs, scope, "from")?;
                let to = self.required(file, &attrs, scope, "to")?;
                check_remap(file, key, &from, &to)?;
                scope.remaps.push((from, to));
                Ok(())
            }
            "set_env" => {
                attrs.check(file, &["name", "value"])?;
                let name = self.required(file, &attrs, scope, "name")?;
                let value = self.required(file, &attrs, scope, "value")?;
                scope.env.insert(name, Some(value));
                Ok(())
            }
            _ => {
                attrs.check(file, &["name"])?;
                let name = self.required(file, &attrs, scope, "name")?;
                scope.env.insert(name, None);
                Ok(())
            }
        }
    }

    fn group(
        &mut self,
        file: &File<'_>,
        body: &Value,
        key: &str,
        scope: &mut Scope,
        depth: usize,
    ) -> Result<(), LaunchError> {
        let (children, attrs) = match body {
            Value::Sequence(children) => (children.as_slice(), None),
            Value::Mapping(_) => {
                let attrs = Attrs::new(file, body, key)?;
                attrs.check(file, &["scoped", "forwarding", "keep", "children"])?;
                let children = attrs.list(file, "children")?.unwrap_or(&[]);
                (children, Some(attrs))
            }
            _ => return Err(file.err(key, None, "expected a list of actions or `children:`")),
        };
        let ckey = if attrs.is_some() {
            format!("{key}.children")
        } else {
            key.to_owned()
        };
        let Some(attrs) = attrs else {
            let mut inner = scope.clone();
            return self.run_actions(file, children, &ckey, &mut inner, depth);
        };
        if !self.condition(file, &attrs, scope)? {
            return Ok(());
        }
        let scoped = self.flag(file, &attrs, scope, "scoped")?.unwrap_or(true);
        let forwarding = self
            .flag(file, &attrs, scope, "forwarding")?
            .unwrap_or(true);
        let mut keep = Vec::new();
        for (i, item) in attrs.list(file, "keep")?.unwrap_or(&[]).iter().enumerate() {
            let kkey = format!("{key}.keep[{i}]");
            let kattrs = Attrs::new(file, item, &kkey)?;
            kattrs.check(file, &["name", "value"])?;
            let name = self.required(file, &kattrs, scope, "name")?;
            let value = self.required(file, &kattrs, scope, "value")?;
            keep.push((name, value));
        }
        if !scoped {
            if !forwarding {
                return Err(file.err(
                    &attrs.key_of("forwarding"),
                    Some("forwarding:"),
                    "`forwarding: false` needs `scoped: true`",
                ));
            }
            scope.configs.extend(keep);
            return self.run_actions(file, children, &ckey, scope, depth);
        }
        let mut inner = scope.clone();
        if !forwarding {
            inner.configs.clear();
        }
        inner.configs.extend(keep);
        self.run_actions(file, children, &ckey, &mut inner, depth)
    }

    /// `timer: {period, children}`: the processes inside start `period` seconds later
    /// (nested timers add up); everything else inside acts at once, in this scope.
    fn timer(
        &mut self,
        file: &File<'_>,
        body: &Value,
        key: &str,
        scope: &mut Scope,
        depth: usize,
    ) -> Result<(), LaunchError> {
        let attrs = Attrs::new(file, body, key)?;
        attrs.check(file, &["period", "children"])?;
        if !self.condition(file, &attrs, scope)? {
            return Ok(());
        }
        let period = self
            .seconds(file, &attrs, scope, "period")?
            .ok_or_else(|| file.err(key, None, "missing attribute `period`"))?;
        let children = attrs.list(file, "children")?.unwrap_or(&[]);
        let saved = scope.delay_secs;
        scope.delay_secs += period;
        let result = self.run_actions(file, children, &format!("{key}.children"), scope, depth);
        scope.delay_secs = saved;
        result
    }

    fn arg(
        &mut self,
        file: &File<'_>,
        attrs: &Attrs<'_>,
        scope: &mut Scope,
    ) -> Result<(), LaunchError> {
        attrs.check(file, &["name", "default", "description", "choice"])?;
        let name = self.required(file, attrs, scope, "name")?;
        let default = self.optional(file, attrs, scope, "default")?;
        let description = attrs.text(file, "description")?;
        let mut choices = Vec::new();
        for (i, item) in attrs
            .list(file, "choice")?
            .unwrap_or(&[])
            .iter()
            .enumerate()
        {
            let ckey = format!("{}.choice[{i}]", attrs.key);
            let cattrs = Attrs::new(file, item, &ckey)?;
            cattrs.check(file, &["value"])?;
            choices.push(self.required(file, &cattrs, scope, "value")?);
        }
        let value = match (scope.configs.get(&name), &default) {
            (Some(v), _) => v.clone(),
            (None, Some(d)) => {
                scope.configs.insert(name.clone(), d.clone());
                d.clone()
            }
            (None, None) => {
                return Err(file.err(
                    &attrs.key_of("name"),
                    Some(&name),
                    format!("launch argument `{name}` is required: pass `{name}:=VALUE`"),
                ))
            }
        };
        if !choices.is_empty() && !choices.contains(&value) {
            return Err(file.err(
                &attrs.key_of("name"),
                Some(&name),
                format!(
                    "launch argument `{name}` is `{value}`, not one of: {}",
                    choices.join(", ")
                ),
            ));
        }
        if !self.args.iter().any(|a| a.name == name) {
            self.args.push(ArgInfo {
                name,
                default,
                description,
                choices,
                value,
                file: file.path.clone(),
            });
        }
        Ok(())
    }

    fn include(
        &mut self,
        file: &File<'_>,
        attrs: &Attrs<'_>,
        scope: &mut Scope,
        depth: usize,
    ) -> Result<(), LaunchError> {
        attrs.check(file, &["file", "arg"])?;
        let raw = attrs.text(file, "file")?.unwrap_or_default();
        let name = self.required(file, attrs, scope, "file")?;
        if !(name.ends_with(".yaml") || name.ends_with(".yml")) {
            return Err(file.err(
                &attrs.key_of("file"),
                Some(&raw),
                format!(
                    "`{name}`: only YAML launch files (.yaml) can be included; Python and XML \
                     launch files need `ros2 launch`"
                ),
            ));
        }
        let path = file.relative(&name);
        let mut values = Vec::new();
        for (i, item) in attrs.list(file, "arg")?.unwrap_or(&[]).iter().enumerate() {
            let akey = format!("{}.arg[{i}]", attrs.key);
            let aattrs = Attrs::new(file, item, &akey)?;
            aattrs.check(file, &["name", "value"])?;
            let n = self.required(file, &aattrs, scope, "name")?;
            let v = self.required(file, &aattrs, scope, "value")?;
            values.push((n, v));
        }
        if depth >= MAX_INCLUDE_DEPTH {
            return Err(file.err(
                &attrs.key_of("file"),
                Some(&raw),
                format!("includes nested deeper than {MAX_INCLUDE_DEPTH} (a cycle?)"),
            ));
        }
        let text = std::fs::read_to_string(&path).map_err(|e| {
            file.err(
                &attrs.key_of("file"),
                Some(&raw),
                format!("cannot read {}: {e}", path.display()),
            )
        })?;
        // As in ROS 2, the included file runs in this scope; its `arg` values are set
        // first, so they win over the included file's defaults.
        scope.configs.extend(values);
        self.run_file(&text, &path, scope, depth + 1)
    }

    fn node(
        &mut self,
        file: &File<'_>,
        attrs: &Attrs<'_>,
        scope: &Scope,
    ) -> Result<(), LaunchError> {
        let mut allowed = vec![
            "pkg",
            "exec",
            "name",
            "namespace",
            "param",
            "remap",
            "args",
            "ros_args",
            "exec_name",
        ];
        allowed.extend_from_slice(PROCESS_ATTRS);
        attrs.check(file, &allowed)?;
        let pkg = self.required(file, attrs, scope, "pkg")?;
        let exec = self.required(file, attrs, scope, "exec")?;
        let name = self.optional(file, attrs, scope, "name")?;
        if let Some(n) = &name {
            params::validate_node_name(n)
                .map_err(|e| file.err(&attrs.key_of("name"), Some(n), e.to_string()))?;
        }
        let ns_attr = self.optional(file, attrs, scope, "namespace")?;
        let namespace = make_namespace(scope.ros_namespace.as_deref(), ns_attr.as_deref());
        if let Some(ns) = &namespace {
            params::validate_namespace(ns).map_err(|e| {
                file.err(
                    &attrs.key_of("namespace"),
                    ns_attr.as_deref(),
                    e.to_string(),
                )
            })?;
        }
        let mut node_params: Vec<ParamArg> = scope
            .global_params
            .iter()
            .map(|(n, v)| ParamArg::Value {
                name: n.clone(),
                value: v.clone(),
            })
            .collect();
        for (i, item) in attrs.list(file, "param")?.unwrap_or(&[]).iter().enumerate() {
            let pkey = format!("{}.param[{i}]", attrs.key);
            self.node_param(file, scope, item, &pkey, "", &mut node_params)?;
        }
        let mut remaps = scope.remaps.clone();
        for (i, item) in attrs.list(file, "remap")?.unwrap_or(&[]).iter().enumerate() {
            let rkey = format!("{}.remap[{i}]", attrs.key);
            let rattrs = Attrs::new(file, item, &rkey)?;
            rattrs.check(file, &["from", "to"])?;
            let from = self.required(file, &rattrs, scope, "from")?;
            let to = self.required(file, &rattrs, scope, "to")?;
            check_remap(file, &rkey, &from, &to)?;
            remaps.push((from, to));
        }
        let args = self.cmdline_attr(file, attrs, scope, "args")?;
        let ros_args = self.cmdline_attr(file, attrs, scope, "ros_args")?;
        let (program, found) = find_node_executable(&pkg, &exec, self.opts)
            .map_err(|r| file.err(&attrs.key_of("exec"), Some(&exec), r))?;
        let common = self.common(file, attrs, scope)?;

        let mut argv = args;
        let mut ros = Vec::new();
        if let Some(n) = &name {
            ros.extend(["-r".to_owned(), format!("__node:={n}")]);
        }
        if let Some(ns) = &namespace {
            ros.extend(["-r".to_owned(), format!("__ns:={ns}")]);
        }
        for p in &node_params {
            match p {
                ParamArg::Value { name, value } => {
                    ros.extend(["-p".to_owned(), format!("{name}:={}", value.to_yaml())]);
                }
                ParamArg::File(path) => {
                    ros.extend([
                        "--params-file".to_owned(),
                        path.to_string_lossy().into_owned(),
                    ]);
                }
            }
        }
        for (from, to) in &remaps {
            ros.extend(["-r".to_owned(), format!("{from}:={to}")]);
        }
        ros.extend(ros_args);
        if !ros.is_empty() {
            argv.push("--ros-args".to_owned());
            argv.extend(ros);
        }
        let label = match self.optional(file, attrs, scope, "exec_name")? {
            Some(l) => l,
            None => match (&name, namespace.as_deref()) {
                (Some(n), Some(ns)) if ns != "/" => format!("{}/{n}", ns.trim_start_matches('/')),
                (Some(n), _) => n.clone(),
                (None, Some(ns)) if ns != "/" => format!("{}/{exec}", ns.trim_start_matches('/')),
                (None, _) => exec.clone(),
            },
        };
        let node = NodeInfo {
            pkg,
            exec,
            name,
            namespace,
            params: node_params,
            remaps,
        };
        self.push(program, found, argv, common, label, Some(node));
        Ok(())
    }

    fn executable(
        &mut self,
        file: &File<'_>,
        attrs: &Attrs<'_>,
        scope: &Scope,
    ) -> Result<(), LaunchError> {
        let mut allowed = vec!["cmd", "name", "shell"];
        allowed.extend_from_slice(PROCESS_ATTRS);
        attrs.check(file, &allowed)?;
        let raw = attrs
            .text(file, "cmd")?
            .ok_or_else(|| file.err(attrs.key, None, "missing attribute `cmd`"))?;
        let words = self.cmdline(file, scope, &attrs.key_of("cmd"), &raw)?;
        let Some(first) = words.first().cloned() else {
            return Err(file.err(&attrs.key_of("cmd"), Some(&raw), "empty command"));
        };
        let shell = self.flag(file, attrs, scope, "shell")?.unwrap_or(false);
        let common = self.common(file, attrs, scope)?;
        let (program, found, argv) = if shell {
            let text = self.expand(file, scope, &attrs.key_of("cmd"), &raw)?;
            let (sh, found) = find_command("sh", self.opts);
            (sh, found, vec!["-c".to_owned(), text])
        } else {
            let (p, found) = find_command(&first, self.opts);
            (p, found, words[1..].to_vec())
        };
        let label = match self.optional(file, attrs, scope, "name")? {
            Some(n) => n,
            None => Path::new(&first)
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or(first),
        };
        self.push(program, found, argv, common, label, None);
        Ok(())
    }

    fn push(
        &mut self,
        program: PathBuf,
        found: bool,
        argv: Vec<String>,
        common: Common,
        label: String,
        node: Option<NodeInfo>,
    ) {
        let (program, found, args) = if common.prefix.is_empty() {
            (program, found, argv)
        } else {
            let (p, f) = find_command(&common.prefix[0], self.opts);
            let mut args = common.prefix[1..].to_vec();
            args.push(program.to_string_lossy().into_owned());
            args.extend(argv);
            (p, f && found, args)
        };
        let mut unique = label.clone();
        let mut n = 2;
        while self.labels.contains(&unique) {
            unique = format!("{label}-{n}");
            n += 1;
        }
        self.labels.insert(unique.clone());
        self.processes.push(ProcessSpec {
            label: unique,
            node,
            program,
            program_found: found,
            args,
            env: common.env,
            cwd: common.cwd,
            output: common.output,
            required: common.required,
            respawn: common.respawn,
            respawn_delay_secs: common.respawn_delay_secs,
            respawn_max_retries: common.respawn_max_retries,
            sigterm_timeout_secs: common.sigterm_timeout_secs,
            sigkill_timeout_secs: common.sigkill_timeout_secs,
            start_delay_secs: common.start_delay_secs,
        });
    }

    fn common(
        &mut self,
        file: &File<'_>,
        attrs: &Attrs<'_>,
        scope: &Scope,
    ) -> Result<Common, LaunchError> {
        let mut env = scope.env.clone();
        for (i, item) in attrs.list(file, "env")?.unwrap_or(&[]).iter().enumerate() {
            let ekey = format!("{}.env[{i}]", attrs.key);
            let eattrs = Attrs::new(file, item, &ekey)?;
            eattrs.check(file, &["name", "value"])?;
            let name = self.required(file, &eattrs, scope, "name")?;
            let value = self.required(file, &eattrs, scope, "value")?;
            env.insert(name, Some(value));
        }
        let cwd = self.optional(file, attrs, scope, "cwd")?.map(PathBuf::from);
        let output = match self.optional(file, attrs, scope, "output")?.as_deref() {
            None | Some("screen") => Output::Screen,
            Some("log") => Output::Log,
            Some("both") => Output::Both,
            Some("own_log") => Output::OwnLog,
            Some(other) => {
                return Err(file.err(
                    &attrs.key_of("output"),
                    Some(&format!("output: {other}")),
                    format!("`output` is screen, log, both or own_log, got `{other}`"),
                ))
            }
        };
        let prefix = self.cmdline_attr(file, attrs, scope, "launch-prefix")?;
        let on_exit_shutdown = match self.optional(file, attrs, scope, "on_exit")?.as_deref() {
            None => false,
            Some("shutdown") => true,
            Some(other) => {
                return Err(file.err(
                    &attrs.key_of("on_exit"),
                    Some("on_exit:"),
                    format!("`on_exit` supports `shutdown` only (as ROS 2 launch), got `{other}`"),
                ))
            }
        };
        let required =
            on_exit_shutdown || self.flag(file, attrs, scope, "required")?.unwrap_or(false);
        let respawn = self.flag(file, attrs, scope, "respawn")?.unwrap_or(false);
        let respawn_delay_secs = self
            .seconds(file, attrs, scope, "respawn_delay")?
            .unwrap_or(0.0);
        let respawn_max_retries = match self.optional(file, attrs, scope, "respawn_max_retries")? {
            None => -1,
            Some(t) => t.trim().parse::<i64>().map_err(|_| {
                file.err(
                    &attrs.key_of("respawn_max_retries"),
                    Some("respawn_max_retries:"),
                    format!("expected an integer, got `{t}`"),
                )
            })?,
        };
        let sigterm_timeout_secs = self
            .seconds(file, attrs, scope, "sigterm_timeout")?
            .unwrap_or(5.0);
        let sigkill_timeout_secs = self
            .seconds(file, attrs, scope, "sigkill_timeout")?
            .unwrap_or(5.0);
        // Accepted for compatibility; output is always read through pipes.
        self.flag(file, attrs, scope, "emulate_tty")?;
        Ok(Common {
            env,
            cwd,
            output,
            prefix,
            required,
            respawn,
            respawn_delay_secs,
            respawn_max_retries,
            sigterm_timeout_secs,
            sigkill_timeout_secs,
            start_delay_secs: scope.delay_secs,
        })
    }

    fn node_param(
        &mut self,
        file: &File<'_>,
        scope: &Scope,
        item: &Value,
        key: &str,
        prefix: &str,
        out: &mut Vec<ParamArg>,
    ) -> Result<(), LaunchError> {
        let attrs = Attrs::new(file, item, key)?;
        if attrs.raw("from").is_some() {
            if !prefix.is_empty() {
                return Err(file.err(key, Some("from:"), "`from` cannot be nested"));
            }
            attrs.check(file, &["from"])?;
            let raw = attrs.text(file, "from")?.unwrap_or_default();
            let name = self.required(file, &attrs, scope, "from")?;
            let path = file.relative(&name);
            if !path.is_file() {
                return Err(file.err(
                    &attrs.key_of("from"),
                    Some(&raw),
                    format!("parameter file {} does not exist", path.display()),
                ));
            }
            let path = std::fs::canonicalize(&path).unwrap_or(path);
            out.push(ParamArg::File(path));
            return Ok(());
        }
        attrs.check(file, &["name", "value", "param", "type"])?;
        let name = self.required(file, &attrs, scope, "name")?;
        let full = if prefix.is_empty() {
            name
        } else {
            format!("{prefix}.{name}")
        };
        let ty = self.optional(file, &attrs, scope, "type")?;
        match (attrs.raw("value"), attrs.list(file, "param")?) {
            (Some(_), Some(_)) => {
                Err(file.err(key, None, "`value` and nested `param` exclude each other"))
            }
            (None, None) => Err(file.err(
                key,
                None,
                "a parameter needs `value` (or nested `param` entries, or `from: FILE`)",
            )),
            (Some(raw), None) => {
                let value =
                    self.param_value(file, scope, &attrs.key_of("value"), raw, ty.as_deref())?;
                out.push(ParamArg::Value { name: full, value });
                Ok(())
            }
            (None, Some(nested)) => {
                if ty.is_some() {
                    return Err(file.err(
                        key,
                        None,
                        "`type` and nested `param` exclude each other",
                    ));
                }
                for (i, n) in nested.iter().enumerate() {
                    self.node_param(file, scope, n, &format!("{key}.param[{i}]"), &full, out)?;
                }
                Ok(())
            }
        }
    }

    /// A parameter value: YAML scalars and lists as they are; strings after
    /// substitution are read as YAML (`"5"` is an integer, as launch_ros does) unless
    /// `type: str`.
    fn param_value(
        &mut self,
        file: &File<'_>,
        scope: &Scope,
        key: &str,
        raw: &Value,
        ty: Option<&str>,
    ) -> Result<ParamValue, LaunchError> {
        let needle = scalar_text(raw);
        let bad = |reason: String| file.err(key, needle.as_deref(), reason);
        let scalar = |this: &mut Self, v: &Value| -> Result<ParamValue, LaunchError> {
            match v {
                Value::String(s) => {
                    let text = this.expand(file, scope, key, s)?;
                    Ok(retype(&text))
                }
                other => {
                    ParamValue::from_yaml(other).map_err(|r| file.err(key, needle.as_deref(), r))
                }
            }
        };
        let value = match raw {
            Value::Sequence(items) => {
                let values = items
                    .iter()
                    .map(|v| scalar(self, v))
                    .collect::<Result<Vec<_>, _>>()?;
                combine(values).map_err(bad)?
            }
            Value::Mapping(_) => {
                return Err(bad(
                    "a mapping is not a parameter value; use nested `param:` entries".into(),
                ))
            }
            v => scalar(self, v)?,
        };
        match ty {
            None => Ok(value),
            Some(t) => convert(value, t).map_err(bad),
        }
    }

    fn expand(
        &mut self,
        file: &File<'_>,
        scope: &Scope,
        key: &str,
        raw: &str,
    ) -> Result<String, LaunchError> {
        if !subst::has_substitution(raw) {
            return Ok(raw.to_owned());
        }
        let parts = subst::parse(raw).map_err(|r| file.err(key, Some(raw), r))?;
        self.eval_parts(&parts, scope, file)
            .map_err(|r| file.err(key, Some(raw), r))
    }

    fn cmdline(
        &mut self,
        file: &File<'_>,
        scope: &Scope,
        key: &str,
        raw: &str,
    ) -> Result<Vec<String>, LaunchError> {
        let parts = subst::parse(raw).map_err(|r| file.err(key, Some(raw), r))?;
        let mut chars = Vec::new();
        for p in &parts {
            match p {
                Part::Text(t) => chars.extend(t.chars().map(|c| (c, true))),
                Part::Sub { name, args } => {
                    let v = self
                        .eval_sub(name, args, scope, file)
                        .map_err(|r| file.err(key, Some(raw), r))?;
                    chars.extend(v.chars().map(|c| (c, false)));
                }
            }
        }
        subst::split_cmdline(&chars).map_err(|r| file.err(key, Some(raw), r))
    }

    fn cmdline_attr(
        &mut self,
        file: &File<'_>,
        attrs: &Attrs<'_>,
        scope: &Scope,
        name: &str,
    ) -> Result<Vec<String>, LaunchError> {
        match attrs.text(file, name)? {
            None => Ok(Vec::new()),
            Some(raw) => self.cmdline(file, scope, &attrs.key_of(name), &raw),
        }
    }

    fn optional(
        &mut self,
        file: &File<'_>,
        attrs: &Attrs<'_>,
        scope: &Scope,
        name: &str,
    ) -> Result<Option<String>, LaunchError> {
        match attrs.text(file, name)? {
            None => Ok(None),
            Some(raw) => self
                .expand(file, scope, &attrs.key_of(name), &raw)
                .map(Some),
        }
    }

    fn required(
        &mut self,
        file: &File<'_>,
        attrs: &Attrs<'_>,
        scope: &Scope,
        name: &str,
    ) -> Result<String, LaunchError> {
        self.optional(file, attrs, scope, name)?
            .ok_or_else(|| file.err(attrs.key, None, format!("missing attribute `{name}`")))
    }

    fn flag(
        &mut self,
        file: &File<'_>,
        attrs: &Attrs<'_>,
        scope: &Scope,
        name: &str,
    ) -> Result<Option<bool>, LaunchError> {
        let Some(text) = self.optional(file, attrs, scope, name)? else {
            return Ok(None);
        };
        bool_text(text.trim()).map(Some).ok_or_else(|| {
            file.err(
                &attrs.key_of(name),
                Some(&format!("{name}:")),
                format!("expected true or false, got `{text}`"),
            )
        })
    }

    fn seconds(
        &mut self,
        file: &File<'_>,
        attrs: &Attrs<'_>,
        scope: &Scope,
        name: &str,
    ) -> Result<Option<f64>, LaunchError> {
        let Some(text) = self.optional(file, attrs, scope, name)? else {
            return Ok(None);
        };
        match text.trim().parse::<f64>() {
            Ok(s) if s.is_finite() && s >= 0.0 => Ok(Some(s)),
            _ => Err(file.err(
                &attrs.key_of(name),
                Some(&format!("{name}:")),
                format!("expected seconds >= 0, got `{text}`"),
            )),
        }
    }

    fn eval_parts(
        &mut self,
        parts: &[Part],
        scope: &Scope,
        file: &File<'_>,
    ) -> Result<String, String> {
        let mut out = String::new();
        for p in parts {
            match p {
                Part::Text(t) => out.push_str(t),
                Part::Sub { name, args } => out.push_str(&self.eval_sub(name, args, scope, file)?),
            }
        }
        Ok(out)
    }

    fn eval_sub(
        &mut self,
        name: &str,
        args: &[Vec<Part>],
        scope: &Scope,
        file: &File<'_>,
    ) -> Result<String, String> {
        const KNOWN: &[&str] = &[
            "var",
            "env",
            "optenv",
            "find-pkg-share",
            "find-pkg-prefix",
            "dirname",
            "filename",
            "anon",
            "not",
            "and",
            "or",
            "equals",
            "not-equals",
            "eval",
        ];
        if !KNOWN.contains(&name) {
            return Err(format!(
                "unknown substitution `$({name} ...)` (supported: {SUBSTITUTIONS})"
            ));
        }
        let vals = args
            .iter()
            .map(|a| self.eval_parts(a, scope, file))
            .collect::<Result<Vec<_>, _>>()?;
        let arity = |lo: usize, hi: usize| {
            if vals.len() < lo || vals.len() > hi {
                let want = if lo == hi {
                    lo.to_string()
                } else {
                    format!("{lo} or {hi}")
                };
                Err(format!(
                    "$({name}) takes {want} argument(s), got {}",
                    vals.len()
                ))
            } else {
                Ok(())
            }
        };
        let truth = |s: &str| {
            bool_text(s.trim()).ok_or_else(|| format!("$({name}) expects true or false, got `{s}`"))
        };
        // The environment as `set_env` / `unset_env` left it in this scope.
        let env_var = |k: &str| match scope.env.get(k) {
            Some(v) => v.clone(),
            None => self.opts.env.get(k).cloned(),
        };
        match name {
            "var" => {
                arity(1, 2)?;
                scope
                    .configs
                    .get(&vals[0])
                    .or(vals.get(1))
                    .cloned()
                    .ok_or_else(|| {
                        format!(
                            "undefined launch argument or variable `{}` in $(var {}): declare it \
                             with `arg` or `let` first",
                            vals[0], vals[0]
                        )
                    })
            }
            "env" => {
                arity(1, 2)?;
                env_var(&vals[0])
                    .or_else(|| vals.get(1).cloned())
                    .ok_or_else(|| {
                        format!(
                        "environment variable `{}` is not set (give a default: $(env {} DEFAULT))",
                        vals[0], vals[0]
                    )
                    })
            }
            "optenv" => {
                arity(1, 2)?;
                Ok(env_var(&vals[0])
                    .or_else(|| vals.get(1).cloned())
                    .unwrap_or_default())
            }
            "find-pkg-share" => {
                arity(1, 1)?;
                find_pkg_share(&vals[0], self.opts).map(|p| p.to_string_lossy().into_owned())
            }
            "find-pkg-prefix" => {
                arity(1, 1)?;
                find_pkg_prefix(&vals[0], self.opts).map(|p| p.to_string_lossy().into_owned())
            }
            "dirname" => {
                arity(0, 0)?;
                Ok(file.dir.to_string_lossy().into_owned())
            }
            "filename" => {
                arity(0, 0)?;
                Ok(file
                    .dir
                    .join(file.path.file_name().unwrap_or_default())
                    .to_string_lossy()
                    .into_owned())
            }
            "anon" => {
                arity(1, 1)?;
                let n = self.anon.len();
                Ok(self
                    .anon
                    .entry(vals[0].clone())
                    .or_insert_with(|| format!("{}_{}_{n}", vals[0], std::process::id()))
                    .clone())
            }
            "not" => {
                arity(1, 1)?;
                Ok((!truth(&vals[0])?).to_string())
            }
            "and" => {
                arity(2, 2)?;
                Ok((truth(&vals[0])? && truth(&vals[1])?).to_string())
            }
            "or" => {
                arity(2, 2)?;
                Ok((truth(&vals[0])? || truth(&vals[1])?).to_string())
            }
            "equals" | "not-equals" => {
                arity(2, 2)?;
                let eq = loosely_equal(&vals[0], &vals[1]);
                Ok((eq == (name == "equals")).to_string())
            }
            _ => {
                arity(1, 1)?;
                eval::eval(&vals[0]).map_err(|e| format!("$(eval {}): {e}", vals[0]))
            }
        }
    }
}

/// `equals` as ROS 2 compares: as booleans when both read as booleans, as numbers when
/// both read as numbers, else as text.
fn loosely_equal(a: &str, b: &str) -> bool {
    let (a, b) = (a.trim(), b.trim());
    let is_bool = |s: &str| matches!(s.to_ascii_lowercase().as_str(), "true" | "false");
    if is_bool(a) && is_bool(b) {
        return a.eq_ignore_ascii_case(b);
    }
    match (a.parse::<f64>(), b.parse::<f64>()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

fn check_remap(file: &File<'_>, key: &str, from: &str, to: &str) -> Result<(), LaunchError> {
    for name in [from, to] {
        params::validate_topic_name(name).map_err(|e| file.err(key, Some(name), e.to_string()))?;
    }
    Ok(())
}

/// Reads substituted text as a YAML scalar or flat list; anything else stays text.
fn retype(text: &str) -> ParamValue {
    ParamValue::parse_yaml_str(text).unwrap_or_else(|_| ParamValue::String(text.to_owned()))
}

/// One array from its elements (integers and doubles give doubles).
fn combine(values: Vec<ParamValue>) -> Result<ParamValue, String> {
    let kind = |v: &ParamValue| v.type_name();
    let Some(first) = values.first() else {
        return Ok(ParamValue::StringArray(Vec::new()));
    };
    if let Some(v) = values.iter().find(|v| kind(v).ends_with("_array")) {
        return Err(format!("an array element is itself an array ({v})"));
    }
    let all_same = values.iter().all(|v| kind(v) == kind(first));
    let numeric = values
        .iter()
        .all(|v| matches!(v, ParamValue::Integer(_) | ParamValue::Double(_)));
    if !all_same && !numeric {
        return Err(format!(
            "an array mixing {} and other elements: ROS 2 arrays hold one type",
            kind(first)
        ));
    }
    Ok(match first {
        ParamValue::Bool(_) => ParamValue::BoolArray(
            values
                .iter()
                .map(|v| matches!(v, ParamValue::Bool(true)))
                .collect(),
        ),
        ParamValue::String(_) => ParamValue::StringArray(
            values
                .into_iter()
                .map(|v| match v {
                    ParamValue::String(s) => s,
                    _ => String::new(),
                })
                .collect(),
        ),
        _ if all_same && matches!(first, ParamValue::Integer(_)) => ParamValue::IntegerArray(
            values
                .iter()
                .map(|v| match v {
                    ParamValue::Integer(i) => *i,
                    _ => 0,
                })
                .collect(),
        ),
        _ => ParamValue::DoubleArray(
            values
                .iter()
                .map(|v| match v {
                    ParamValue::Integer(i) => *i as f64,
                    ParamValue::Double(d) => *d,
                    _ => f64::NAN,
                })
                .collect(),
        ),
    })
}

/// `type: str|int|float|bool` on a parameter.
fn convert(value: ParamValue, ty: &str) -> Result<ParamValue, String> {
    let text = match &value {
        ParamValue::String(s) => s.clone(),
        other => other.to_yaml(),
    };
    let fail = || format!("`{text}` is not a {ty}");
    Ok(match ty {
        "str" => ParamValue::String(text),
        "int" => match value {
            ParamValue::Integer(_) => value,
            _ => ParamValue::Integer(text.trim().parse().map_err(|_| fail())?),
        },
        "float" => match value {
            ParamValue::Double(_) => value,
            ParamValue::Integer(i) => ParamValue::Double(i as f64),
            _ => ParamValue::Double(text.trim().parse().map_err(|_| fail())?),
        },
        "bool" => match value {
            ParamValue::Bool(_) => value,
            _ => ParamValue::Bool(bool_text(&text).ok_or_else(fail)?),
        },
        other => {
            return Err(format!(
                "unsupported parameter `type: {other}` (str, int, float, bool)"
            ))
        }
    })
}
