//! Parameter values: the ROS 2 parameter types, typed from YAML 1.2 scalars, and
//! where a value was set.

use std::fmt;

use super::*;

/// A parameter value: the types of ROS 2 parameters (`rcl_interfaces/ParameterType`),
/// without byte arrays.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    /// `true`, `false`.
    Bool(bool),
    /// A 64-bit signed integer.
    Integer(i64),
    /// A 64-bit float.
    Double(f64),
    /// A string.
    String(String),
    /// `[true, false]`.
    BoolArray(Vec<bool>),
    /// `[1, 2]`.
    IntegerArray(Vec<i64>),
    /// `[1.0, 2.5]`.
    DoubleArray(Vec<f64>),
    /// `[a, b]`; also the empty array `[]`.
    StringArray(Vec<String>),
}

impl ParamValue {
    /// The ROS 2 type name (`bool`, `integer`, `double`, `string`, `bool_array`, ...).
    pub fn type_name(&self) -> &'static str {
        match self {
            ParamValue::Bool(_) => "bool",
            ParamValue::Integer(_) => "integer",
            ParamValue::Double(_) => "double",
            ParamValue::String(_) => "string",
            ParamValue::BoolArray(_) => "bool_array",
            ParamValue::IntegerArray(_) => "integer_array",
            ParamValue::DoubleArray(_) => "double_array",
            ParamValue::StringArray(_) => "string_array",
        }
    }

    /// Converts one YAML value (a scalar or a flat sequence) into a parameter value.
    ///
    /// # Errors
    ///
    /// The reason, for null, mappings, tagged values, nested or mixed sequences and
    /// integers beyond `i64`.
    pub fn from_yaml(value: &serde_norway::Value) -> Result<Self, String> {
        use serde_norway::Value as Y;
        match value {
            Y::Null => Err("has no value (null)".into()),
            Y::Bool(b) => Ok(ParamValue::Bool(*b)),
            Y::Number(n) => number(n).map(|s| match s {
                Scalar::Int(i) => ParamValue::Integer(i),
                Scalar::Float(f) => ParamValue::Double(f),
            }),
            Y::String(s) => Ok(ParamValue::String(s.clone())),
            Y::Sequence(items) => sequence(items),
            Y::Mapping(_) => Err("is a mapping, not a parameter value".into()),
            Y::Tagged(t) => Err(format!("has a YAML tag `{}`, not supported", t.tag)),
        }
    }

    /// Parses the text of a `-p name:=value` rule as YAML (`5`, `2.0`, `true`, `abc`,
    /// `'5'` for the string, `[1, 2]`); the empty text is the empty string.
    ///
    /// # Errors
    ///
    /// The reason, when the text is not YAML or not a parameter value.
    pub fn parse_yaml_str(text: &str) -> Result<Self, String> {
        if text.trim().is_empty() {
            return Ok(ParamValue::String(text.to_owned()));
        }
        let value: serde_norway::Value =
            serde_norway::from_str(text).map_err(|e| format!("not YAML: {e}"))?;
        ParamValue::from_yaml(&value)
    }

    /// The value as YAML text that [`ParamValue::parse_yaml_str`] reads back to the
    /// same value (strings are quoted when they would read as something else).
    pub fn to_yaml(&self) -> String {
        fn list<T>(xs: &[T], f: impl Fn(&T) -> String) -> String {
            format!("[{}]", xs.iter().map(f).collect::<Vec<_>>().join(", "))
        }
        match self {
            ParamValue::Bool(b) => b.to_string(),
            ParamValue::Integer(i) => i.to_string(),
            ParamValue::Double(d) => yaml_float(*d),
            ParamValue::String(s) => yaml_string(s),
            ParamValue::BoolArray(xs) => list(xs, |b| b.to_string()),
            ParamValue::IntegerArray(xs) => list(xs, |i| i.to_string()),
            ParamValue::DoubleArray(xs) => list(xs, |d| yaml_float(*d)),
            ParamValue::StringArray(xs) => list(xs, |s| yaml_string(s)),
        }
    }
}

impl fmt::Display for ParamValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_yaml())
    }
}

enum Scalar {
    Int(i64),
    Float(f64),
}

fn number(n: &serde_norway::Number) -> Result<Scalar, String> {
    if let Some(i) = n.as_i64() {
        Ok(Scalar::Int(i))
    } else if n.is_u64() {
        Err(format!("integer {n} does not fit in int64"))
    } else {
        n.as_f64()
            .map(Scalar::Float)
            .ok_or_else(|| format!("number {n} is not representable"))
    }
}

fn sequence(items: &[serde_norway::Value]) -> Result<ParamValue, String> {
    use serde_norway::Value as Y;
    let Some(first) = items.first() else {
        return Ok(ParamValue::StringArray(Vec::new()));
    };
    let kind = |v: &Y| match v {
        Y::Bool(_) => "bool",
        Y::Number(n) if n.as_i64().is_some() || n.is_u64() => "integer",
        Y::Number(_) => "double",
        Y::String(_) => "string",
        Y::Null => "null",
        Y::Sequence(_) => "array",
        Y::Mapping(_) => "mapping",
        Y::Tagged(_) => "tagged value",
    };
    for v in items {
        if matches!(v, Y::Null | Y::Sequence(_) | Y::Mapping(_) | Y::Tagged(_)) {
            return Err(format!(
                "is an array holding a {}: ROS 2 arrays hold bools, integers, doubles or strings",
                kind(v)
            ));
        }
    }
    let numeric = |k: &str| k == "integer" || k == "double";
    let k0 = kind(first);
    let mut all = k0;
    for v in items {
        let k = kind(v);
        if k == all {
            continue;
        }
        if numeric(k) && numeric(all) {
            all = "double";
            continue;
        }
        return Err(format!(
            "is an array mixing {k0} and {k} elements: ROS 2 arrays hold one type"
        ));
    }
    let scalars = items
        .iter()
        .map(|v| match v {
            Y::Number(n) => number(n).map(Some),
            _ => Ok(None),
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(match all {
        "bool" => ParamValue::BoolArray(items.iter().map(|v| matches!(v, Y::Bool(true))).collect()),
        "integer" => ParamValue::IntegerArray(
            scalars
                .iter()
                .map(|s| match s {
                    Some(Scalar::Int(i)) => *i,
                    _ => 0,
                })
                .collect(),
        ),
        "double" => ParamValue::DoubleArray(
            scalars
                .iter()
                .map(|s| match s {
                    Some(Scalar::Int(i)) => *i as f64,
                    Some(Scalar::Float(f)) => *f,
                    None => f64::NAN,
                })
                .collect(),
        ),
        _ => ParamValue::StringArray(
            items
                .iter()
                .map(|v| match v {
                    Y::String(s) => s.clone(),
                    _ => String::new(),
                })
                .collect(),
        ),
    })
}

fn yaml_float(d: f64) -> String {
    if d.is_nan() {
        ".nan".into()
    } else if d.is_infinite() {
        if d > 0.0 { ".inf" } else { "-.inf" }.into()
    } else {
        // `{:?}` always keeps a `.` or an exponent (2.0, 1e20), so it reads back as a float.
        format!("{d:?}")
    }
}

fn yaml_string(s: &str) -> String {
    // Also quoted: what another YAML reader (rcl's, YAML 1.1) could take for a number,
    // a boolean or null (`007`, `yes`, `off`).
    let ambiguous = s.parse::<f64>().is_ok()
        || matches!(
            s.to_ascii_lowercase().as_str(),
            "y" | "n" | "yes" | "no" | "on" | "off" | "true" | "false" | "null" | "~"
        );
    let plain_ok = !s.is_empty()
        && !ambiguous
        && s.trim() == s
        && !s.contains(['\n', '\r', '\t', '"', '\''])
        && matches!(ParamValue::parse_yaml_str(s), Ok(ParamValue::String(ref back)) if back == s);
    if plain_ok {
        return s.to_owned();
    }
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if c.is_control() => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// Where a parameter's value was set, for error messages.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamOrigin {
    /// A parameter file, under a node key.
    File {
        /// The file.
        path: PathBuf,
        /// The node key it was under (`/**`, `/cav1/agent_node`).
        section: String,
    },
    /// A command-line rule `-p [node:]name:=value`.
    Rule {
        /// The rule as given.
        rule: String,
    },
    /// The node's own declaration (the struct default).
    Default,
    /// A ROS 2 parameter service call at run time (`~/set_parameters`).
    Service {
        /// The service (`/cav1/fusion_node/set_parameters`).
        service: String,
    },
}

impl fmt::Display for ParamOrigin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParamOrigin::File { path, section } => {
                write!(f, "set in {} under `{section}`", path.display())
            }
            ParamOrigin::Rule { rule } => write!(f, "set by `-p {rule}`"),
            ParamOrigin::Default => f.write_str("default"),
            ParamOrigin::Service { service } => write!(f, "set through {service}"),
        }
    }
}

/// A parameter value and where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    /// The value.
    pub value: ParamValue,
    /// Where it was set (the last source that set it).
    pub origin: ParamOrigin,
}
