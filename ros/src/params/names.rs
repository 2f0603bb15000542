//! ROS 2 names: the one validator of node names, namespaces and topic names, and
//! topic name expansion (the ROS 2 design article "Topic and Service name mapping").

use super::*;

fn name_error(kind: &'static str, name: &str, reason: impl Into<String>) -> ParamsError {
    ParamsError::InvalidName {
        kind,
        name: name.to_owned(),
        reason: reason.into(),
    }
}

fn is_word(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// Checks a node name by rmw's rules: not empty, letters, digits and `_` only, not
/// starting with a digit, at most 255 characters.
///
/// # Errors
///
/// [`ParamsError::InvalidName`] naming the rule.
pub fn validate_node_name(name: &str) -> Result<()> {
    const KIND: &str = "node name";
    if name.is_empty() {
        return Err(name_error(KIND, name, "must not be empty"));
    }
    if let Some(c) = name.chars().find(|c| !is_word(*c)) {
        return Err(name_error(
            KIND,
            name,
            format!("contains `{c}`: only letters, digits and `_` are allowed"),
        ));
    }
    if name.starts_with(|c: char| c.is_ascii_digit()) {
        return Err(name_error(KIND, name, "must not start with a number"));
    }
    if name.len() > 255 {
        return Err(name_error(KIND, name, "is longer than 255 characters"));
    }
    Ok(())
}

/// Checks an absolute namespace by rmw's rules: starts with `/` (`/` alone is the root
/// namespace), no trailing or repeated `/`, tokens of letters, digits and `_` that do
/// not start with a digit.
///
/// # Errors
///
/// [`ParamsError::InvalidName`] naming the rule.
pub fn validate_namespace(ns: &str) -> Result<()> {
    const KIND: &str = "namespace";
    if ns.is_empty() {
        return Err(name_error(
            KIND,
            ns,
            "must not be empty (the root namespace is `/`)",
        ));
    }
    if !ns.starts_with('/') {
        return Err(name_error(KIND, ns, "must be absolute (start with `/`)"));
    }
    if ns == "/" {
        return Ok(());
    }
    check_absolute_tokens(KIND, ns)
}

fn check_absolute_tokens(kind: &'static str, name: &str) -> Result<()> {
    if name.ends_with('/') {
        return Err(name_error(kind, name, "must not end with `/`"));
    }
    if name.contains("//") {
        return Err(name_error(kind, name, "must not contain `//`"));
    }
    if let Some(c) = name.chars().find(|c| !is_word(*c) && *c != '/') {
        return Err(name_error(
            kind,
            name,
            format!("contains `{c}`: only letters, digits, `_` and `/` are allowed"),
        ));
    }
    if name
        .split('/')
        .any(|t| t.starts_with(|c: char| c.is_ascii_digit()))
    {
        return Err(name_error(
            kind,
            name,
            "a name token must not start with a number",
        ));
    }
    Ok(())
}

/// Checks a topic name as a node may write it, before expansion (rcl's rules): not
/// empty, no trailing or repeated `/`, letters, digits, `_`, `/`, `~` only at the start
/// and followed by `/` if anything follows, `{substitutions}` of letters, digits and
/// `_`, no token starting with a digit.
///
/// # Errors
///
/// [`ParamsError::InvalidName`] naming the rule.
pub fn validate_topic_name(name: &str) -> Result<()> {
    const KIND: &str = "topic name";
    if name.is_empty() {
        return Err(name_error(KIND, name, "must not be empty"));
    }
    if name.ends_with('/') {
        return Err(name_error(KIND, name, "must not end with `/`"));
    }
    if name.contains("//") {
        return Err(name_error(KIND, name, "must not contain `//`"));
    }
    let mut in_brace = false;
    let mut brace_len = 0;
    for (i, c) in name.char_indices() {
        match c {
            '~' => {
                if i != 0 {
                    return Err(name_error(KIND, name, "`~` is only allowed at the start"));
                }
                if name.len() > 1 && !name[1..].starts_with('/') {
                    return Err(name_error(KIND, name, "`~` must be followed by `/`"));
                }
            }
            '{' => {
                if in_brace {
                    return Err(name_error(KIND, name, "nested `{` in a substitution"));
                }
                in_brace = true;
                brace_len = 0;
            }
            '}' => {
                if !in_brace {
                    return Err(name_error(KIND, name, "`}` without `{`"));
                }
                if brace_len == 0 {
                    return Err(name_error(KIND, name, "empty substitution `{}`"));
                }
                in_brace = false;
            }
            '/' if in_brace => {
                return Err(name_error(KIND, name, "`/` inside a substitution"));
            }
            c if is_word(c) || c == '/' => {
                if in_brace {
                    brace_len += 1;
                }
            }
            c => {
                return Err(name_error(
                    KIND,
                    name,
                    format!(
                        "contains `{c}`: only letters, digits, `_`, `/`, `~` and `{{}}` are allowed"
                    ),
                ))
            }
        }
    }
    if in_brace {
        return Err(name_error(KIND, name, "unterminated `{` substitution"));
    }
    let body = name.strip_prefix('~').unwrap_or(name);
    if body
        .split('/')
        .any(|t| t.starts_with(|c: char| c.is_ascii_digit()))
    {
        return Err(name_error(
            KIND,
            name,
            "a name token must not start with a number",
        ));
    }
    Ok(())
}

/// Checks a fully qualified topic name (after expansion): absolute, no trailing or
/// repeated `/`, letters, digits, `_` and `/`, no token starting with a digit.
///
/// # Errors
///
/// [`ParamsError::InvalidName`] naming the rule.
pub fn validate_full_topic_name(name: &str) -> Result<()> {
    const KIND: &str = "topic name";
    if !name.starts_with('/') {
        return Err(name_error(KIND, name, "must be absolute (start with `/`)"));
    }
    if name == "/" {
        return Err(name_error(KIND, name, "must not end with `/`"));
    }
    check_absolute_tokens(KIND, name)
}

/// Expands a topic name for the node `node_name` in `namespace` (rcl's
/// `rcl_expand_topic_name`): `{node}` is the node name, `{ns}` and `{namespace}` the
/// namespace, a leading `~` the node's namespace and name, and a relative name is put
/// under the namespace. Absolute names stay as they are.
///
/// ```
/// use v2xpnp_ros::params::expand_topic_name as e;
/// assert_eq!(e("ping", "my_node", "/my_ns")?, "/my_ns/ping");
/// assert_eq!(e("/ping", "my_node", "/my_ns")?, "/ping");
/// assert_eq!(e("~", "my_node", "/my_ns")?, "/my_ns/my_node");
/// assert_eq!(e("~/ping", "my_node", "/")?, "/my_node/ping");
/// # Ok::<(), v2xpnp_ros::params::ParamsError>(())
/// ```
///
/// # Errors
///
/// [`ParamsError::InvalidName`] for an invalid input, node name, namespace or result,
/// or an unknown `{substitution}`.
pub fn expand_topic_name(name: &str, node_name: &str, namespace: &str) -> Result<String> {
    validate_topic_name(name)?;
    validate_node_name(node_name)?;
    validate_namespace(namespace)?;
    let ns_node = if namespace == "/" {
        format!("/{node_name}")
    } else {
        format!("{namespace}/{node_name}")
    };
    let mut text = if name == "~" {
        ns_node.clone()
    } else if let Some(rest) = name.strip_prefix("~/") {
        format!("{ns_node}/{rest}")
    } else {
        name.to_owned()
    };
    while let Some(open) = text.find('{') {
        let close = text[open..]
            .find('}')
            .map(|c| open + c)
            .ok_or_else(|| name_error("topic name", name, "unterminated `{` substitution"))?;
        let replacement = match &text[open + 1..close] {
            "node" => node_name.to_owned(),
            "ns" | "namespace" => namespace.to_owned(),
            other => {
                return Err(name_error(
                    "topic name",
                    name,
                    format!(
                    "unknown substitution `{{{other}}}` (known: {{node}}, {{ns}}, {{namespace}})"
                ),
                ))
            }
        };
        text.replace_range(open..=close, &replacement);
    }
    // `{ns}/x` in the root namespace gives `//x`.
    while text.contains("//") {
        text = text.replace("//", "/");
    }
    let full = if text.starts_with('/') {
        text
    } else if namespace == "/" {
        format!("/{text}")
    } else {
        format!("{namespace}/{text}")
    };
    validate_full_topic_name(&full)?;
    Ok(full)
}
