//! Substitutions: `$(name arg ...)` inside launch-file strings, parsed by the launch
//! frontend's grammar (nested substitutions, `'...'` and `"..."` quoted arguments that
//! may themselves hold substitutions), and command lines split as `shlex` does, where
//! the result of a substitution is never split.

/// One piece of a launch-file string.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Part {
    /// Literal text.
    Text(String),
    /// `$(name args...)`; each argument is itself a template.
    Sub { name: String, args: Vec<Vec<Part>> },
}

/// Parses a launch-file string into text and substitutions.
pub(crate) fn parse(text: &str) -> Result<Vec<Part>, String> {
    let chars: Vec<char> = text.chars().collect();
    let mut pos = 0;
    let parts = parse_template(&chars, &mut pos, None)?;
    Ok(parts)
}

/// Whether `text` holds a substitution at all.
pub(crate) fn has_substitution(text: &str) -> bool {
    text.contains("$(")
}

fn push_text(parts: &mut Vec<Part>, c: char) {
    if let Some(Part::Text(t)) = parts.last_mut() {
        t.push(c);
    } else {
        parts.push(Part::Text(c.to_string()));
    }
}

/// Parses text and substitutions until `end` (a closing quote) or the end of input.
fn parse_template(chars: &[char], pos: &mut usize, end: Option<char>) -> Result<Vec<Part>, String> {
    let mut parts = Vec::new();
    while *pos < chars.len() {
        let c = chars[*pos];
        if Some(c) == end {
            return Ok(parts);
        }
        if end.is_some() && c == '\\' && *pos + 1 < chars.len() {
            let next = chars[*pos + 1];
            if Some(next) == end || next == '\\' {
                push_text(&mut parts, next);
                *pos += 2;
                continue;
            }
        }
        if c == '$' && chars.get(*pos + 1) == Some(&'(') {
            *pos += 2;
            parts.push(parse_sub(chars, pos)?);
            continue;
        }
        push_text(&mut parts, c);
        *pos += 1;
    }
    match end {
        Some(q) => Err(format!("unterminated quote {q}")),
        None => Ok(parts),
    }
}

/// Parses `name args...)` after `$(`.
fn parse_sub(chars: &[char], pos: &mut usize) -> Result<Part, String> {
    let start = *pos;
    while *pos < chars.len()
        && (chars[*pos].is_ascii_alphanumeric() || matches!(chars[*pos], '-' | '_'))
    {
        *pos += 1;
    }
    let name: String = chars[start..*pos].iter().collect();
    if name.is_empty() {
        return Err("`$(` must be followed by a substitution name".into());
    }
    let mut args = Vec::new();
    loop {
        while *pos < chars.len() && chars[*pos].is_whitespace() {
            *pos += 1;
        }
        let Some(&c) = chars.get(*pos) else {
            return Err(format!("unterminated `$({name}` (missing `)`)"));
        };
        if c == ')' {
            *pos += 1;
            return Ok(Part::Sub { name, args });
        }
        if start == *pos || !chars[*pos - 1].is_whitespace() {
            return Err(format!("expected a space or `)` after `$({name}`"));
        }
        args.push(parse_arg(chars, pos, &name)?);
    }
}

/// One argument: unquoted characters, quoted strings and nested substitutions until
/// whitespace or `)`.
fn parse_arg(chars: &[char], pos: &mut usize, name: &str) -> Result<Vec<Part>, String> {
    let mut parts = Vec::new();
    while let Some(&c) = chars.get(*pos) {
        if c.is_whitespace() || c == ')' {
            break;
        }
        if c == '\'' || c == '"' {
            *pos += 1;
            let inner = parse_template(chars, pos, Some(c))?;
            *pos += 1; // the closing quote
            if parts.is_empty() && inner.is_empty() {
                parts.push(Part::Text(String::new()));
            }
            for p in inner {
                match p {
                    Part::Text(t) => t.chars().for_each(|ch| push_text(&mut parts, ch)),
                    sub => parts.push(sub),
                }
            }
            continue;
        }
        if c == '$' && chars.get(*pos + 1) == Some(&'(') {
            *pos += 2;
            parts.push(parse_sub(chars, pos)?);
            continue;
        }
        push_text(&mut parts, c);
        *pos += 1;
    }
    if chars.get(*pos).is_none() {
        return Err(format!("unterminated `$({name}` (missing `)`)"));
    }
    Ok(parts)
}

/// Splits a command line like `shlex.split`: whitespace separates words, `'...'` and
/// `"..."` quote, `\` escapes outside single quotes. Characters marked `false` (the
/// results of substitutions) are never split or unquoted.
pub(crate) fn split_cmdline(chars: &[(char, bool)]) -> Result<Vec<String>, String> {
    let mut words = Vec::new();
    let mut word = String::new();
    let mut in_word = false;
    let mut quote: Option<char> = None;
    let mut i = 0;
    while i < chars.len() {
        let (c, splittable) = chars[i];
        i += 1;
        if !splittable {
            word.push(c);
            in_word = true;
            continue;
        }
        match quote {
            Some(q) if c == q => quote = None,
            Some('"') if c == '\\' => match chars.get(i) {
                Some(&(n, true)) if matches!(n, '"' | '\\' | '$' | '`') => {
                    word.push(n);
                    i += 1;
                }
                _ => word.push(c),
            },
            Some(_) => word.push(c),
            None if c == '\'' || c == '"' => {
                quote = Some(c);
                in_word = true;
            }
            None if c == '\\' => {
                if let Some(&(n, _)) = chars.get(i) {
                    word.push(n);
                    i += 1;
                    in_word = true;
                }
            }
            None if c.is_whitespace() => {
                if in_word {
                    words.push(std::mem::take(&mut word));
                    in_word = false;
                }
            }
            None => {
                word.push(c);
                in_word = true;
            }
        }
    }
    if let Some(q) = quote {
        return Err(format!("unterminated quote {q} in the command line"));
    }
    if in_word {
        words.push(word);
    }
    Ok(words)
}

/// Quotes `s` for a POSIX shell when it needs it (for printing command lines).
// Ours: shlex 1.3's try_quote gives '__ns:=/cav1' (it quotes = and ,) and "it's"; our tests assert __ns:=/cav1 and 'it'\''s'.
pub(crate) fn shell_quote(s: &str) -> String {
    let safe = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./:=@%+,".contains(c));
    if safe {
        s.to_owned()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn text(s: &str) -> Part {
        Part::Text(s.into())
    }

    fn sub(name: &str, args: Vec<Vec<Part>>) -> Part {
        Part::Sub {
            name: name.into(),
            args,
        }
    }

    #[test]
    fn parses_text_and_nested_substitutions() {
        assert_eq!(parse("plain $ text"), Ok(vec![text("plain $ text")]));
        assert_eq!(
            parse("a$(var x)b"),
            Ok(vec![
                text("a"),
                sub("var", vec![vec![text("x")]]),
                text("b")
            ])
        );
        assert_eq!(
            parse("$(env HOME '/tmp x')"),
            Ok(vec![sub(
                "env",
                vec![vec![text("HOME")], vec![text("/tmp x")]]
            )])
        );
        assert_eq!(
            parse("$(var $(var name))"),
            Ok(vec![sub(
                "var",
                vec![vec![sub("var", vec![vec![text("name")]])]]
            )])
        );
        assert_eq!(
            parse("$(eval \"'$(var m)' == 'vc'\")"),
            Ok(vec![sub(
                "eval",
                vec![vec![
                    text("'"),
                    sub("var", vec![vec![text("m")]]),
                    text("' == 'vc'")
                ]]
            )])
        );
        assert_eq!(
            parse("$(dirname)/x"),
            Ok(vec![sub("dirname", vec![]), text("/x")])
        );
        assert_eq!(
            parse("$(optenv X '')"),
            Ok(vec![sub("optenv", vec![vec![text("X")], vec![text("")]])])
        );
        for bad in ["$(var x", "$(", "$()", "$(var 'x)", "$(var x)$(env"] {
            assert!(parse(bad).is_err(), "accepted {bad:?}");
        }
    }

    fn split(s: &str) -> Result<Vec<String>, String> {
        split_cmdline(&s.chars().map(|c| (c, true)).collect::<Vec<_>>())
    }

    #[test]
    fn splits_command_lines_like_shlex() {
        assert_eq!(
            split("a  b\tc"),
            Ok(vec!["a".into(), "b".into(), "c".into()])
        );
        assert_eq!(
            split("sh -c 'echo hi; exit 3'"),
            Ok(vec!["sh".into(), "-c".into(), "echo hi; exit 3".into()])
        );
        assert_eq!(
            split(r#"x "a \"b\"" c\ d ''"#),
            Ok(vec!["x".into(), "a \"b\"".into(), "c d".into(), "".into()])
        );
        assert!(split("'open").is_err());
        // Substituted characters stay in one word.
        let mut chars: Vec<(char, bool)> = "--bag ".chars().map(|c| (c, true)).collect();
        chars.extend("my bag.mcap".chars().map(|c| (c, false)));
        assert_eq!(
            split_cmdline(&chars),
            Ok(vec!["--bag".into(), "my bag.mcap".into()])
        );
        assert_eq!(shell_quote("a b"), "'a b'");
        assert_eq!(shell_quote("__ns:=/cav1"), "__ns:=/cav1");
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
    }
}
