//! Generates the Rust message types from the `.msg` files, so every field, constant
//! and schema text comes from one source.
//!
//! Inputs: `upstream/<pkg>/msg/*.msg` (the standard ROS 2 and Autoware definitions we
//! interoperate with) and `v2xpnp_msgs/msg/*.msg` (our own interface package).
//! Output: `$OUT_DIR/generated.rs`, one module per ROS package, one struct per message,
//! each implementing `RosMessage` with its type name, DDS name and full `ros2msg`
//! definition (the text rosbag2 stores as an MCAP schema).

// A build script should stop loudly on a broken .msg file: panics are its error path.
#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)]

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq)]
enum Base {
    Prim(&'static str),
    Str,
    Msg { pkg: String, name: String },
}

#[derive(Debug, Clone, PartialEq)]
enum Arity {
    Single,
    Fixed(usize),
    Seq,
}

#[derive(Debug, Clone)]
struct FieldType {
    base: Base,
    arity: Arity,
}

#[derive(Debug)]
struct Field {
    ty: FieldType,
    name: String,
    default: Option<String>,
}

#[derive(Debug)]
struct Constant {
    ty: Base,
    name: String,
    value: String,
}

#[derive(Debug)]
struct MsgDef {
    name: String,
    text: String,
    constants: Vec<Constant>,
    fields: Vec<Field>,
    /// Index of the first field after a `#@tail` line: fields added later, which
    /// older recordings lack (`RosMessage::LEGACY_TAIL_WORDS`).
    tail_start: Option<usize>,
}

fn prim(name: &str) -> Option<&'static str> {
    Some(match name {
        "bool" => "bool",
        "byte" | "char" | "uint8" => "u8",
        "int8" => "i8",
        "int16" => "i16",
        "uint16" => "u16",
        "int32" => "i32",
        "uint32" => "u32",
        "int64" => "i64",
        "uint64" => "u64",
        "float32" => "f32",
        "float64" => "f64",
        _ => return None,
    })
}

fn parse_base(token: &str, pkg: &str) -> Base {
    // Bounded strings (`string<=N`) are plain strings on the wire.
    let token = token.split("<=").next().unwrap_or(token);
    if let Some(p) = prim(token) {
        return Base::Prim(p);
    }
    if token == "string" {
        return Base::Str;
    }
    let parts: Vec<&str> = token.split('/').collect();
    match parts.as_slice() {
        [name] => Base::Msg {
            pkg: pkg.to_string(),
            name: name.to_string(),
        },
        [p, name] | [p, "msg", name] => Base::Msg {
            pkg: p.to_string(),
            name: name.to_string(),
        },
        _ => panic!("cannot parse type `{token}` in package {pkg}"),
    }
}

fn parse_type(token: &str, pkg: &str) -> FieldType {
    if let Some(open) = token.find('[') {
        let inner = &token[open + 1..token.len() - 1];
        let base = parse_base(&token[..open], pkg);
        let arity = if inner.is_empty() || inner.starts_with("<=") {
            Arity::Seq
        } else {
            Arity::Fixed(
                inner
                    .parse()
                    .unwrap_or_else(|_| panic!("bad array size in `{token}`")),
            )
        };
        FieldType { base, arity }
    } else {
        FieldType {
            base: parse_base(token, pkg),
            arity: Arity::Single,
        }
    }
}

fn parse_msg(pkg: &str, name: &str, text: &str) -> MsgDef {
    let mut constants = Vec::new();
    let mut fields = Vec::new();
    let mut tail_start = None;
    for raw in text.lines() {
        if raw.trim_start().starts_with("#@tail") {
            assert!(tail_start.is_none(), "{pkg}/{name}: two #@tail lines");
            tail_start = Some(fields.len());
        }
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let (ty_token, rest) = line
            .split_once(char::is_whitespace)
            .unwrap_or_else(|| panic!("{pkg}/{name}: cannot parse line `{raw}`"));
        let rest = rest.trim();
        if let Some((cname, value)) = rest.split_once('=') {
            constants.push(Constant {
                ty: parse_base(ty_token, pkg),
                name: cname.trim().to_string(),
                value: value.trim().to_string(),
            });
        } else {
            let (fname, default) = match rest.split_once(char::is_whitespace) {
                Some((f, d)) => (f.to_string(), Some(d.trim().to_string())),
                None => (rest.to_string(), None),
            };
            fields.push(Field {
                ty: parse_type(ty_token, pkg),
                name: fname,
                default,
            });
        }
    }
    MsgDef {
        name: name.into(),
        text: text.into(),
        constants,
        fields,
        tail_start,
    }
}

fn read_package(dir: &Path, pkg: &str, out: &mut BTreeMap<(String, String), MsgDef>) {
    let mut entries: Vec<PathBuf> = fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("read {}: {e}", dir.display()))
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "msg"))
        .collect();
    entries.sort();
    for path in entries {
        println!("cargo:rerun-if-changed={}", path.display());
        let name = path
            .file_stem()
            .expect("stem")
            .to_string_lossy()
            .to_string();
        let text = fs::read_to_string(&path).expect("read msg");
        out.insert(
            (pkg.to_string(), name.clone()),
            parse_msg(pkg, &name, &text),
        );
    }
}

fn rust_ident(name: &str) -> String {
    const KEYWORDS: &[&str] = &[
        "as", "break", "const", "continue", "crate", "else", "enum", "extern", "false", "fn",
        "for", "if", "impl", "in", "let", "loop", "match", "mod", "move", "mut", "pub", "ref",
        "return", "static", "struct", "super", "trait", "true", "type", "unsafe", "use", "where",
        "while", "async", "await", "dyn", "abstract", "become", "box", "do", "final", "macro",
        "override", "priv", "typeof", "unsized", "virtual", "yield", "try",
    ];
    if KEYWORDS.contains(&name) {
        format!("r#{name}")
    } else {
        name.to_string()
    }
}

fn base_rust(base: &Base) -> String {
    match base {
        Base::Prim(p) => (*p).to_string(),
        Base::Str => "String".to_string(),
        Base::Msg { pkg, name } => format!("super::{pkg}::{name}"),
    }
}

fn field_rust(ty: &FieldType) -> String {
    let b = base_rust(&ty.base);
    match ty.arity {
        Arity::Single => b,
        Arity::Fixed(n) => format!("[{b}; {n}]"),
        Arity::Seq => format!("Vec<{b}>"),
    }
}

fn literal(base: &Base, value: &str) -> String {
    match base {
        Base::Prim("bool") => match value {
            "true" | "True" | "1" => "true".into(),
            _ => "false".into(),
        },
        Base::Prim(p @ ("f32" | "f64")) => {
            let v: f64 = value
                .parse()
                .unwrap_or_else(|_| panic!("bad float literal `{value}`"));
            format!("{v:?}_{p}")
        }
        Base::Prim(p) => {
            let v: i128 = value
                .parse()
                .unwrap_or_else(|_| panic!("bad integer literal `{value}`"));
            format!("{v}_{p}")
        }
        Base::Str => format!("{:?}", value.trim_matches(|c| c == '"' || c == '\'')),
        Base::Msg { .. } => panic!("message types cannot have literal values"),
    }
}

/// Dependencies of a message, depth first, each once, as rosbag2 lists them.
fn collect_deps(
    key: &(String, String),
    all: &BTreeMap<(String, String), MsgDef>,
    seen: &mut BTreeSet<(String, String)>,
    order: &mut Vec<(String, String)>,
) {
    let def = all
        .get(key)
        .unwrap_or_else(|| panic!("unknown message {}/{}", key.0, key.1));
    for f in &def.fields {
        if let Base::Msg { pkg, name } = &f.ty.base {
            let dep = (pkg.clone(), name.clone());
            if !all.contains_key(&dep) {
                panic!(
                    "{}/{} uses {pkg}/{name}, which has no .msg file",
                    key.0, key.1
                );
            }
            if seen.insert(dep.clone()) {
                order.push(dep.clone());
                collect_deps(&dep, all, seen, order);
            }
        }
    }
}

fn full_definition(key: &(String, String), all: &BTreeMap<(String, String), MsgDef>) -> String {
    let mut seen = BTreeSet::new();
    seen.insert(key.clone());
    let mut order = Vec::new();
    collect_deps(key, all, &mut seen, &mut order);
    let mut text = all[key].text.clone();
    for dep in order {
        if !text.ends_with('\n') {
            text.push('\n');
        }
        text.push_str(&"=".repeat(80));
        text.push('\n');
        let _ = writeln!(text, "MSG: {}/{}", dep.0, dep.1);
        text.push_str(&all[&dep].text);
    }
    text
}

fn generate(all: &BTreeMap<(String, String), MsgDef>) -> String {
    let mut out = String::new();
    let packages: BTreeSet<&String> = all.keys().map(|(p, _)| p).collect();
    for pkg in packages {
        let _ = writeln!(out, "/// Messages of the ROS 2 package `{pkg}`.");
        let _ = writeln!(out, "pub mod {pkg} {{");
        for ((p, _), def) in all.iter().filter(|((p, _), _)| p == pkg) {
            write_struct(&mut out, p, def, all);
        }
        out.push_str("}\n\n");
    }
    // A list of every type, for tools that need to iterate over all of them.
    out.push_str("/// Calls `$m!(path::Type)` once for every generated message type.\n");
    out.push_str("#[macro_export]\nmacro_rules! for_each_message {\n    ($m:ident) => {\n");
    for (pkg, name) in all.keys() {
        let _ = writeln!(out, "        $m!($crate::{pkg}::{name});");
    }
    out.push_str("    };\n}\n");
    out
}

fn write_struct(
    out: &mut String,
    pkg: &str,
    def: &MsgDef,
    all: &BTreeMap<(String, String), MsgDef>,
) {
    let name = &def.name;
    let first_comment: Vec<&str> = def
        .text
        .lines()
        .take_while(|l| l.trim_start().starts_with('#'))
        .map(|l| l.trim_start().trim_start_matches('#').trim())
        .collect();
    let _ = writeln!(out, "    /// `{pkg}/msg/{name}`.");
    if !first_comment.is_empty() {
        let _ = writeln!(out, "    ///");
        for l in first_comment {
            let _ = writeln!(out, "    /// {l}");
        }
    }
    let _ = writeln!(
        out,
        "    #[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]"
    );
    let _ = writeln!(out, "    pub struct {name} {{");
    for f in &def.fields {
        match (&f.ty.base, &f.ty.arity) {
            (Base::Prim("u8"), Arity::Seq) => {
                let _ = writeln!(out, "        #[serde(with = \"serde_bytes\")]");
            }
            (_, Arity::Fixed(n)) if *n > 32 => {
                let _ = writeln!(
                    out,
                    "        #[serde(with = \"serde_big_array::BigArray\")]"
                );
            }
            _ => {}
        }
        let _ = writeln!(
            out,
            "        pub {}: {},",
            rust_ident(&f.name),
            field_rust(&f.ty)
        );
    }
    out.push_str("    }\n\n");

    // Constants.
    if !def.constants.is_empty() {
        let _ = writeln!(out, "    impl {name} {{");
        for c in &def.constants {
            let ty = match &c.ty {
                Base::Str => "&'static str".to_string(),
                other => base_rust(other),
            };
            let value = match &c.ty {
                Base::Str => format!("{:?}", c.value.trim_matches(|ch| ch == '"' || ch == '\'')),
                other => literal(other, &c.value),
            };
            let _ = writeln!(out, "        pub const {}: {ty} = {value};", c.name);
        }
        out.push_str("    }\n\n");
    }

    // Default with the .msg default values.
    let _ = writeln!(out, "    impl Default for {name} {{");
    let _ = writeln!(out, "        fn default() -> Self {{");
    let _ = writeln!(out, "            Self {{");
    for f in &def.fields {
        let value = match (&f.default, &f.ty.arity) {
            (Some(d), Arity::Single) => {
                let lit = literal(&f.ty.base, d);
                if f.ty.base == Base::Str {
                    format!("String::from({lit})")
                } else {
                    lit
                }
            }
            (Some(_), _) => panic!("{pkg}/{name}: array defaults are not supported"),
            (None, Arity::Fixed(_)) => "std::array::from_fn(|_| Default::default())".into(),
            (None, _) => "Default::default()".into(),
        };
        let _ = writeln!(out, "                {}: {value},", rust_ident(&f.name));
    }
    out.push_str("            }\n        }\n    }\n\n");

    // The tail older recordings lack: 4-byte words only (u32, i32, sequence
    // lengths), so a decoder reads a message that ends before it by appending zeros
    // (`cdr::decode`).
    let tail_words = def.tail_start.map_or(0, |start| {
        for f in &def.fields[start..] {
            let word = matches!(
                (&f.ty.base, &f.ty.arity),
                (_, Arity::Seq) | (Base::Prim("u32" | "i32"), Arity::Single)
            );
            assert!(
                word,
                "{pkg}/{name}: tail field `{}` must be a uint32, int32 or sequence",
                f.name
            );
        }
        def.fields.len() - start
    });

    let key = (pkg.to_string(), name.clone());
    let definition = full_definition(&key, all);
    let _ = writeln!(out, "    impl crate::RosMessage for {name} {{");
    let _ = writeln!(
        out,
        "        const TYPE_NAME: &'static str = \"{pkg}/msg/{name}\";"
    );
    let _ = writeln!(
        out,
        "        const DDS_TYPE_NAME: &'static str = \"{pkg}::msg::dds_::{name}_\";"
    );
    let _ = writeln!(
        out,
        "        const DEFINITION: &'static str = {definition:?};"
    );
    if tail_words > 0 {
        let _ = writeln!(
            out,
            "        const LEGACY_TAIL_WORDS: usize = {tail_words};"
        );
    }
    out.push_str("    }\n\n");
}

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("manifest dir"));
    let mut all = BTreeMap::new();

    let upstream = root.join("upstream");
    println!("cargo:rerun-if-changed={}", upstream.display());
    let mut pkgs: Vec<PathBuf> = fs::read_dir(&upstream)
        .expect("read upstream/")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.is_dir())
        .collect();
    pkgs.sort();
    for dir in pkgs {
        let pkg = dir.file_name().expect("name").to_string_lossy().to_string();
        read_package(&dir.join("msg"), &pkg, &mut all);
    }
    let ours = root.join("v2xpnp_msgs").join("msg");
    println!("cargo:rerun-if-changed={}", ours.display());
    read_package(&ours, "v2xpnp_msgs", &mut all);

    let code = generate(&all);
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR")).join("generated.rs");
    fs::write(out, code).expect("write generated.rs");
}
