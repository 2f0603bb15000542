//! `$(eval EXPR)`: a small subset of Python expressions, enough for launch conditions
//! and arithmetic on arguments: literals (`1`, `2.5`, `'text'`, `"text"`, `True`,
//! `False`, `None`), `not`, `and`, `or` (Python's short-circuit values), comparisons
//! (`==`, `!=`, `<`, `<=`, `>`, `>=`, chained as in Python), `+ - * / // %`, unary `-`,
//! and parentheses. The result prints as Python's `str()` does (`True`, `4`, `2.0`).
//! Names, calls, attributes, indexing and `in` are rejected.

use std::cmp::Ordering;

#[derive(Debug, Clone, PartialEq)]
enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
}

impl Value {
    fn truthy(&self) -> bool {
        match self {
            Value::None => false,
            Value::Bool(b) => *b,
            Value::Int(i) => *i != 0,
            Value::Float(f) => *f != 0.0,
            Value::Str(s) => !s.is_empty(),
        }
    }

    fn type_name(&self) -> &'static str {
        match self {
            Value::None => "NoneType",
            Value::Bool(_) => "bool",
            Value::Int(_) => "int",
            Value::Float(_) => "float",
            Value::Str(_) => "str",
        }
    }

    /// Numbers as Python sees them (`True` is 1).
    fn number(&self) -> Option<Num> {
        match self {
            Value::Bool(b) => Some(Num::I(i64::from(*b))),
            Value::Int(i) => Some(Num::I(*i)),
            Value::Float(f) => Some(Num::F(*f)),
            _ => None,
        }
    }

    fn display(&self) -> String {
        match self {
            Value::None => "None".into(),
            Value::Bool(true) => "True".into(),
            Value::Bool(false) => "False".into(),
            Value::Int(i) => i.to_string(),
            Value::Float(f) if f.is_nan() => "nan".into(),
            Value::Float(f) if f.is_infinite() => if *f > 0.0 { "inf" } else { "-inf" }.into(),
            Value::Float(f) => format!("{f:?}"),
            Value::Str(s) => s.clone(),
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Num {
    I(i64),
    F(f64),
}

impl Num {
    fn f(self) -> f64 {
        match self {
            Num::I(i) => i as f64,
            Num::F(f) => f,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Tok {
    Num(Value),
    Str(String),
    Name(String),
    Op(&'static str),
}

fn tokenize(src: &str) -> Result<Vec<Tok>, String> {
    const OPS: [&str; 15] = [
        "==", "!=", "<=", ">=", "//", "<", ">", "+", "-", "*", "/", "%", "(", ")", "**",
    ];
    let chars: Vec<char> = src.chars().collect();
    let mut toks = Vec::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if c.is_whitespace() {
            i += 1;
        } else if c == '\'' || c == '"' {
            let mut s = String::new();
            i += 1;
            loop {
                let Some(&ch) = chars.get(i) else {
                    return Err("unterminated string literal".into());
                };
                i += 1;
                if ch == c {
                    break;
                }
                if ch == '\\' {
                    let Some(&esc) = chars.get(i) else {
                        return Err("unterminated string literal".into());
                    };
                    i += 1;
                    s.push(match esc {
                        'n' => '\n',
                        't' => '\t',
                        other => other,
                    });
                } else {
                    s.push(ch);
                }
            }
            toks.push(Tok::Str(s));
        } else if c.is_ascii_digit()
            || (c == '.' && chars.get(i + 1).is_some_and(char::is_ascii_digit))
        {
            let start = i;
            while i < chars.len()
                && (chars[i].is_ascii_alphanumeric() || chars[i] == '.' || chars[i] == '_')
            {
                if matches!(chars[i], 'e' | 'E') && matches!(chars.get(i + 1), Some('+' | '-')) {
                    i += 1;
                }
                i += 1;
            }
            let text: String = chars[start..i].iter().filter(|c| **c != '_').collect();
            let value = if let Ok(v) = text.parse::<i64>() {
                Value::Int(v)
            } else if let Ok(v) = text.parse::<f64>() {
                Value::Float(v)
            } else {
                return Err(format!("bad number `{text}`"));
            };
            toks.push(Tok::Num(value));
        } else if c.is_alphabetic() || c == '_' {
            let start = i;
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            toks.push(Tok::Name(chars[start..i].iter().collect()));
        } else {
            let rest: String = chars[i..chars.len().min(i + 2)].iter().collect();
            let Some(op) = OPS
                .iter()
                .filter(|op| rest.starts_with(**op))
                .max_by_key(|op| op.len())
            else {
                return Err(format!("unsupported character `{c}`"));
            };
            if *op == "**" {
                return Err("`**` is not supported".into());
            }
            toks.push(Tok::Op(op));
            i += op.len();
        }
    }
    Ok(toks)
}

struct Parser {
    toks: Vec<Tok>,
    pos: usize,
}

impl Parser {
    fn peek(&self) -> Option<&Tok> {
        self.toks.get(self.pos)
    }

    fn eat_name(&mut self, name: &str) -> bool {
        if matches!(self.peek(), Some(Tok::Name(n)) if n == name) {
            self.pos += 1;
            true
        } else {
            false
        }
    }

    fn eat_op(&mut self, ops: &[&'static str]) -> Option<&'static str> {
        match self.peek() {
            Some(Tok::Op(op)) if ops.contains(op) => {
                let op = *op;
                self.pos += 1;
                Some(op)
            }
            _ => None,
        }
    }

    fn or(&mut self) -> Result<Value, String> {
        let mut left = self.and()?;
        while self.eat_name("or") {
            let right = self.and()?;
            left = if left.truthy() { left } else { right };
        }
        Ok(left)
    }

    fn and(&mut self) -> Result<Value, String> {
        let mut left = self.not()?;
        while self.eat_name("and") {
            let right = self.not()?;
            left = if left.truthy() { right } else { left };
        }
        Ok(left)
    }

    fn not(&mut self) -> Result<Value, String> {
        if self.eat_name("not") {
            return Ok(Value::Bool(!self.not()?.truthy()));
        }
        self.comparison()
    }

    fn comparison(&mut self) -> Result<Value, String> {
        let mut left = self.sum()?;
        let mut result: Option<bool> = None;
        while let Some(op) = self.eat_op(&["==", "!=", "<", "<=", ">", ">="]) {
            let right = self.sum()?;
            let holds = compare(op, &left, &right)?;
            result = Some(result.unwrap_or(true) && holds);
            left = right;
        }
        Ok(match result {
            Some(b) => Value::Bool(b),
            None => left,
        })
    }

    fn sum(&mut self) -> Result<Value, String> {
        let mut left = self.product()?;
        while let Some(op) = self.eat_op(&["+", "-"]) {
            let right = self.product()?;
            left = arith(op, &left, &right)?;
        }
        Ok(left)
    }

    fn product(&mut self) -> Result<Value, String> {
        let mut left = self.unary()?;
        while let Some(op) = self.eat_op(&["*", "/", "//", "%"]) {
            let right = self.unary()?;
            left = arith(op, &left, &right)?;
        }
        Ok(left)
    }

    fn unary(&mut self) -> Result<Value, String> {
        if self.eat_op(&["-"]).is_some() {
            let v = self.unary()?;
            return match v.number() {
                Some(Num::I(i)) => Ok(Value::Int(-i)),
                Some(Num::F(f)) => Ok(Value::Float(-f)),
                None => Err(format!("bad operand type for unary -: '{}'", v.type_name())),
            };
        }
        if self.eat_op(&["+"]).is_some() {
            return self.unary();
        }
        self.atom()
    }

    fn atom(&mut self) -> Result<Value, String> {
        let tok = self.peek().cloned();
        self.pos += 1;
        match tok {
            Some(Tok::Num(v)) => Ok(v),
            Some(Tok::Str(mut s)) => {
                // Adjacent literals concatenate, as in Python.
                while let Some(Tok::Str(next)) = self.peek().cloned() {
                    s.push_str(&next);
                    self.pos += 1;
                }
                Ok(Value::Str(s))
            }
            Some(Tok::Name(n)) => match n.as_str() {
                "True" => Ok(Value::Bool(true)),
                "False" => Ok(Value::Bool(false)),
                "None" => Ok(Value::None),
                _ => Err(format!(
                    "name `{n}` is not supported (only literals and operators; quote strings: '{n}')"
                )),
            },
            Some(Tok::Op("(")) => {
                let v = self.or()?;
                if self.eat_op(&[")"]).is_none() {
                    return Err("missing `)`".into());
                }
                Ok(v)
            }
            Some(Tok::Op(op)) => Err(format!("unexpected `{op}`")),
            None => Err("unexpected end of expression".into()),
        }
    }
}

fn compare(op: &str, a: &Value, b: &Value) -> Result<bool, String> {
    let ord = match (a.number(), b.number()) {
        (Some(x), Some(y)) => x.f().partial_cmp(&y.f()),
        _ => match (a, b) {
            (Value::Str(x), Value::Str(y)) => Some(x.cmp(y)),
            _ => {
                return match op {
                    "==" => Ok(a == b),
                    "!=" => Ok(a != b),
                    _ => Err(format!(
                        "'{op}' not supported between '{}' and '{}'",
                        a.type_name(),
                        b.type_name()
                    )),
                }
            }
        },
    };
    Ok(match op {
        "==" => ord == Some(Ordering::Equal),
        "!=" => ord != Some(Ordering::Equal),
        "<" => ord == Some(Ordering::Less),
        "<=" => matches!(ord, Some(Ordering::Less | Ordering::Equal)),
        ">" => ord == Some(Ordering::Greater),
        _ => matches!(ord, Some(Ordering::Greater | Ordering::Equal)),
    })
}

fn arith(op: &str, a: &Value, b: &Value) -> Result<Value, String> {
    if let (Value::Str(x), Value::Str(y), "+") = (a, b, op) {
        return Ok(Value::Str(format!("{x}{y}")));
    }
    let unsupported = || {
        format!(
            "unsupported operand types for {op}: '{}' and '{}'",
            a.type_name(),
            b.type_name()
        )
    };
    let (Some(x), Some(y)) = (a.number(), b.number()) else {
        return Err(unsupported());
    };
    if let (Num::I(x), Num::I(y)) = (x, y) {
        let overflow = || format!("integer overflow in {op}");
        return match op {
            "+" => x.checked_add(y).map(Value::Int).ok_or_else(overflow),
            "-" => x.checked_sub(y).map(Value::Int).ok_or_else(overflow),
            "*" => x.checked_mul(y).map(Value::Int).ok_or_else(overflow),
            "/" if y == 0 => Err("division by zero".into()),
            "/" => Ok(Value::Float(x as f64 / y as f64)),
            _ if y == 0 => Err("integer division or modulo by zero".into()),
            "//" => Ok(Value::Int(
                x.div_euclid(y) - i64::from(x.rem_euclid(y) != 0 && y < 0),
            )),
            _ => Ok(Value::Int(((x % y) + y) % y)),
        };
    }
    let (x, y) = (x.f(), y.f());
    match op {
        "+" => Ok(Value::Float(x + y)),
        "-" => Ok(Value::Float(x - y)),
        "*" => Ok(Value::Float(x * y)),
        _ if y == 0.0 => Err("float division by zero".into()),
        "/" => Ok(Value::Float(x / y)),
        "//" => Ok(Value::Float((x / y).floor())),
        _ => Ok(Value::Float(x - y * (x / y).floor())),
    }
}

/// Evaluates `src`, returning the result as Python's `str()` prints it.
pub(crate) fn eval(src: &str) -> Result<String, String> {
    let mut p = Parser {
        toks: tokenize(src)?,
        pos: 0,
    };
    let v = p.or()?;
    if let Some(t) = p.peek() {
        return Err(format!("unexpected {t:?} after the expression"));
    }
    Ok(v.display())
}

#[cfg(test)]
mod tests {
    use super::eval;

    #[test]
    fn evaluates_python_expressions() {
        let cases = [
            ("1 + 2 * 3", "7"),
            ("(1 + 2) * 3", "9"),
            ("7 / 2", "3.5"),
            ("7 // 2", "3"),
            ("-7 // 2", "-4"),
            ("-7 % 3", "2"),
            ("2.0 * 3", "6.0"),
            ("'vc' == 'vc'", "True"),
            ("'a' + 'b'", "ab"),
            ("\"dds\" != 'iceoryx2'", "True"),
            ("1 < 2 < 3", "True"),
            ("3 > 2 > 2", "False"),
            ("not True", "False"),
            ("True and 5", "5"),
            ("0 or 'x'", "x"),
            ("'' and 1", ""),
            ("None", "None"),
            ("1 == 1.0", "True"),
            ("1e3", "1000.0"),
            ("-(-2)", "2"),
            ("'a' < 'b'", "True"),
        ];
        for (src, want) in cases {
            assert_eq!(eval(src).as_deref(), Ok(want), "{src}");
        }
        for bad in [
            "x",
            "1 +",
            "(1",
            "1 / 0",
            "'a' - 'b'",
            "f(1)",
            "2 ** 3",
            "'open",
            "1 2",
            "'a' < 1",
        ] {
            assert!(eval(bad).is_err(), "accepted {bad:?}");
        }
    }
}
