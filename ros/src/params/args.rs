//! The `--ros-args ... [--]` part of a command line: parameters, parameter files,
//! remaps, log levels.

use std::path::PathBuf;

use super::*;

/// A logging severity of `--log-level`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    /// `debug`.
    Debug,
    /// `info`.
    Info,
    /// `warn`.
    Warn,
    /// `error`.
    Error,
    /// `fatal` (tracing has no such level: `error`).
    Fatal,
    /// `unset`: the logger's default.
    Unset,
}

impl LogLevel {
    /// Parses a level name, case-insensitively.
    pub fn parse(text: &str) -> Option<Self> {
        Some(match text.to_ascii_lowercase().as_str() {
            "debug" => LogLevel::Debug,
            "info" => LogLevel::Info,
            "warn" => LogLevel::Warn,
            "error" => LogLevel::Error,
            "fatal" => LogLevel::Fatal,
            "unset" => LogLevel::Unset,
            _ => return None,
        })
    }

    /// The matching `tracing` filter directive (`debug`, ..., `error`), `None` for
    /// [`LogLevel::Unset`].
    pub fn as_tracing_directive(self) -> Option<&'static str> {
        match self {
            LogLevel::Debug => Some("debug"),
            LogLevel::Info => Some("info"),
            LogLevel::Warn => Some("warn"),
            LogLevel::Error | LogLevel::Fatal => Some("error"),
            LogLevel::Unset => None,
        }
    }
}

/// One `--log-level [logger:=]level`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogLevelRule {
    /// The logger (`agent_node`, `cav1.agent_node`); `None` for all.
    pub logger: Option<String>,
    /// The level.
    pub level: LogLevel,
}

/// One parameter source of the command line, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamSpec {
    /// `-p [node:]name:=value`.
    Rule {
        /// The node prefix (`agent_node:step_hz:=4`), matched against the node's name
        /// or, as a pattern, its fully qualified name.
        node: Option<String>,
        /// The parameter name.
        name: String,
        /// The value.
        value: ParamValue,
        /// The rule as given.
        text: String,
    },
    /// `--params-file FILE`.
    File(PathBuf),
}

/// What a `-r` rule remaps.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RemapKind {
    /// A topic or service name: `from:=to`.
    Name {
        /// The name to match, expanded against the node.
        from: String,
        /// The name to use instead, expanded against the node.
        to: String,
    },
    /// The node's namespace: `__ns:=/cav1`.
    Namespace(String),
    /// The node's name: `__node:=name` (also `__name:=name`).
    NodeName(String),
}

/// One `-r [node:]rule`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RemapRule {
    /// The node name prefix, if any: the rule applies to that node only.
    pub node: Option<String>,
    /// What it remaps.
    pub kind: RemapKind,
    /// The rule as given.
    pub text: String,
}

impl RemapRule {
    pub(crate) fn applies_to(&self, node_name: &str) -> bool {
        self.node.as_deref().is_none_or(|n| n == node_name)
    }
}

/// The ROS-specific part of a command line, in order, and the other arguments.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    /// Parameter rules and files, in command-line order (later ones win).
    pub params: Vec<ParamSpec>,
    /// Remap rules, in command-line order (the first matching one applies).
    pub remaps: Vec<RemapRule>,
    /// `--log-level` rules.
    pub log_levels: Vec<LogLevelRule>,
    /// The arguments outside `--ros-args ... --`, for the program itself.
    pub non_ros: Vec<String>,
}

impl RosArgs {
    /// Parses a command line without the program name (`std::env::args().skip(1)`):
    /// everything between `--ros-args` and `--` (or the end) is ROS-specific; there may
    /// be several such sections.
    ///
    /// Supported: `-p`/`--param [node:]name:=value`, `--params-file FILE`,
    /// `-r`/`--remap [node:]from:=to` (and `__ns:=/ns`, `__node:=name`, `__name:=name`),
    /// `--log-level [logger:=]level`; `--enable-/--disable-rosout-logs`,
    /// `-stdout-logs` and `-external-lib-logs` are accepted and have no effect.
    ///
    /// # Errors
    ///
    /// [`ParamsError::RosArg`] for an unknown or malformed ROS argument (`--enclave`
    /// and `--log-config-file` are not supported), [`ParamsError::InvalidName`] for a
    /// remap with an invalid name.
    pub fn parse<I, S>(args: I) -> Result<Self>
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        let mut out = RosArgs::default();
        let mut it = args.into_iter().map(Into::into);
        let mut in_ros = false;
        while let Some(arg) = it.next() {
            if arg == "--ros-args" {
                in_ros = true;
                continue;
            }
            if !in_ros {
                out.non_ros.push(arg);
                continue;
            }
            let mut operand = |flag: &str| {
                it.next().ok_or_else(|| ParamsError::RosArg {
                    arg: flag.to_owned(),
                    reason: "needs a value after it".into(),
                })
            };
            match arg.as_str() {
                "--" => in_ros = false,
                "-p" | "--param" => {
                    let rule = operand(&arg)?;
                    out.params.push(parse_param_rule(&rule)?);
                }
                "--params-file" => out.params.push(ParamSpec::File(operand(&arg)?.into())),
                "-r" | "--remap" => {
                    let rule = operand(&arg)?;
                    out.remaps.push(parse_remap_rule(&rule)?);
                }
                "--log-level" => {
                    let rule = operand(&arg)?;
                    out.log_levels.push(parse_log_level(&rule)?);
                }
                "--enable-rosout-logs"
                | "--disable-rosout-logs"
                | "--enable-stdout-logs"
                | "--disable-stdout-logs"
                | "--enable-external-lib-logs"
                | "--disable-external-lib-logs" => {}
                "-e" | "--enclave" | "--log-config-file" | "--log-file-name" => {
                    return Err(ParamsError::RosArg {
                        arg,
                        reason: "not supported by v2xpnp nodes".into(),
                    })
                }
                _ => {
                    return Err(ParamsError::RosArg {
                        arg,
                        reason: "unknown ROS argument (known: -p/--param, --params-file, \
                                 -r/--remap, --log-level; end the ROS arguments with `--`)"
                            .into(),
                    })
                }
            }
        }
        Ok(out)
    }
}

fn split_rule<'a>(rule: &'a str, what: &str) -> Result<(&'a str, &'a str)> {
    rule.split_once(":=").ok_or_else(|| ParamsError::RosArg {
        arg: rule.to_owned(),
        reason: format!("expected `{what}`"),
    })
}

fn parse_param_rule(rule: &str) -> Result<ParamSpec> {
    let (lhs, value_text) = split_rule(rule, "[node:]name:=value")?;
    let (node, name) = match lhs.split_once(':') {
        Some((n, p)) => (Some(n.to_owned()), p),
        None => (None, lhs),
    };
    if name.is_empty() {
        return Err(ParamsError::RosArg {
            arg: rule.to_owned(),
            reason: "empty parameter name".into(),
        });
    }
    let value = ParamValue::parse_yaml_str(value_text).map_err(|reason| ParamsError::RosArg {
        arg: rule.to_owned(),
        reason: format!("value {reason}"),
    })?;
    Ok(ParamSpec::Rule {
        node,
        name: name.to_owned(),
        value,
        text: rule.to_owned(),
    })
}

fn parse_remap_rule(rule: &str) -> Result<RemapRule> {
    let (lhs, to) = split_rule(rule, "[node:]from:=to")?;
    let (node, from) = match lhs.split_once(':') {
        Some((n, f)) => {
            validate_node_name(n)?;
            (Some(n.to_owned()), f)
        }
        None => (None, lhs),
    };
    let kind = match from {
        "__ns" => {
            validate_namespace(to)?;
            RemapKind::Namespace(to.to_owned())
        }
        "__node" | "__name" => {
            validate_node_name(to)?;
            RemapKind::NodeName(to.to_owned())
        }
        _ if from.starts_with("__") => {
            return Err(ParamsError::RosArg {
                arg: rule.to_owned(),
                reason: format!("unknown special remap `{from}` (known: __ns, __node, __name)"),
            })
        }
        _ => {
            validate_topic_name(from)?;
            validate_topic_name(to)?;
            RemapKind::Name {
                from: from.to_owned(),
                to: to.to_owned(),
            }
        }
    };
    Ok(RemapRule {
        node,
        kind,
        text: rule.to_owned(),
    })
}

fn parse_log_level(rule: &str) -> Result<LogLevelRule> {
    let (logger, level) = match rule.split_once(":=") {
        Some((l, v)) => (Some(l.to_owned()), v),
        None => (None, rule),
    };
    let level = LogLevel::parse(level).ok_or_else(|| ParamsError::RosArg {
        arg: rule.to_owned(),
        reason: "unknown level (debug, info, warn, error, fatal, unset)".into(),
    })?;
    Ok(LogLevelRule { logger, level })
}
