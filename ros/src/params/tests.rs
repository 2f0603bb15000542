//! Tests of the parameter modules (the ROS 2 documentation's examples among them).
use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use super::*;

fn file(text: &str) -> ParamFile {
    match ParamFile::parse(text, Path::new("test.yaml")) {
        Ok(f) => f,
        Err(e) => panic!("{e}"),
    }
}

fn values(f: &ParamFile, fqn: &str) -> BTreeMap<String, ParamValue> {
    f.for_node(fqn)
        .map(|e| (e.name.clone(), e.value.clone()))
        .collect()
}

fn cfg(name: &str, ns: &str, args: &[&str]) -> NodeConfig {
    match NodeConfig::from_args(name, ns, args.iter().copied()) {
        Ok(c) => c,
        Err(e) => panic!("{e}"),
    }
}

fn value(c: &NodeConfig, name: &str) -> ParamValue {
    c.param(name)
        .map(|p| p.value.clone())
        .unwrap_or_else(|| panic!("no {name}"))
}

// The wildcard examples of the ROS 2 docs ("Parameters: Wildcards in node names").
#[test]
fn param_file_wildcards_follow_the_ros2_docs() {
    let f = file(
        "/**:\n  ros__parameters:\n    string_param: foo\n\
         /**/some_server:\n  ros__parameters:\n    server_param: 1\n\
         /some_ns/*:\n  ros__parameters:\n    ns_param: true\n",
    );
    let root = values(&f, "/some_server");
    assert_eq!(root.len(), 2, "{root:?}");
    assert_eq!(root["server_param"], ParamValue::Integer(1));
    let deep = values(&f, "/a/b/some_server");
    assert_eq!(deep["string_param"], ParamValue::String("foo".into()));
    assert!(deep.contains_key("server_param"));
    let in_ns = values(&f, "/some_ns/some_server");
    assert_eq!(in_ns.len(), 3);
    assert_eq!(values(&f, "/some_ns/sub/other").len(), 1);
    assert_eq!(values(&f, "/other").len(), 1);
}

#[test]
fn node_keys_match_by_rclcpp_rules() {
    let m = node_pattern_matches;
    assert!(m("/**", "/n") && m("/**", "/a/b/n") && m("**", "/a/n"));
    assert!(m("/**/n", "/n") && m("/**/n", "/a/b/n") && !m("/**/n", "/a/m"));
    assert!(m("/*/n", "/a/n") && !m("/*/n", "/n") && !m("/*/n", "/a/b/n"));
    assert!(m("/a/**/n", "/a/n") && m("/a/**/n", "/a/x/y/n") && !m("/a/**/n", "/b/n"));
    // A key without `/` is a node in the root namespace, not in any namespace.
    assert!(m("talker", "/talker") && !m("talker", "/ns/talker"));
    assert!(m("/ns/talker", "/ns/talker") && !m("/ns/talker", "/talker"));
    assert!(m("/ns/*", "/ns/x") && !m("/ns/*", "/ns"));
}

#[test]
fn param_file_takes_namespaces_as_nested_keys_and_flattens_parameters() {
    let f = file(
        "/cav1:\n  agent_node:\n    ros__parameters:\n      model:\n        config: lite.yaml\n\
         \x20       scale: {x: 1.5}\n      ids: [1, 2]\n",
    );
    let v = values(&f, "/cav1/agent_node");
    assert_eq!(v["model.config"], ParamValue::String("lite.yaml".into()));
    assert_eq!(v["model.scale.x"], ParamValue::Double(1.5));
    assert_eq!(v["ids"], ParamValue::IntegerArray(vec![1, 2]));
    assert!(values(&f, "/agent_node").is_empty());
    assert_eq!(f.entries[0].node, "/cav1/agent_node");
}

#[test]
fn param_file_values_have_ros2_types() {
    let f = file(
        "n:\n  ros__parameters:\n    b: true\n    B: False\n    i: -3\n    d: 2.0\n    e: 1e3\n\
         \x20   s: abc\n    q: '5'\n    yes_is_a_string: yes\n    ba: [true, false]\n\
         \x20   da: [1, 2.5]\n    sa: [a, 'b c']\n    empty: []\n    inf: .inf\n",
    );
    let v = values(&f, "/n");
    assert_eq!(v["b"], ParamValue::Bool(true));
    assert_eq!(v["B"], ParamValue::Bool(false));
    assert_eq!(v["i"], ParamValue::Integer(-3));
    assert_eq!(v["d"], ParamValue::Double(2.0));
    assert_eq!(v["e"], ParamValue::Double(1000.0));
    assert_eq!(v["s"], ParamValue::String("abc".into()));
    assert_eq!(v["q"], ParamValue::String("5".into()));
    assert_eq!(v["yes_is_a_string"], ParamValue::String("yes".into()));
    assert_eq!(v["ba"], ParamValue::BoolArray(vec![true, false]));
    assert_eq!(v["da"], ParamValue::DoubleArray(vec![1.0, 2.5]));
    assert_eq!(
        v["sa"],
        ParamValue::StringArray(vec!["a".into(), "b c".into()])
    );
    assert_eq!(v["empty"], ParamValue::StringArray(vec![]));
    assert_eq!(v["inf"], ParamValue::Double(f64::INFINITY));
}

#[test]
fn param_file_rejects_what_is_not_the_ros2_layout() {
    let bad = [
        ("ros__parameters:\n  a: 1\n", "needs a node name"),
        ("node:\n  a: 1\n", "ros__parameters"),
        ("node:\n  ros__parameters:\n    a:\n", "no value"),
        ("node:\n  ros__parameters:\n    a: [1, x]\n", "mixing"),
        ("node:\n  ros__parameters:\n    a: [[1]]\n", "array holding"),
        (
            "node:\n  ros__parameters:\n    a: 10000000000000000000\n",
            "int64",
        ),
        ("- a\n- b\n", "mapping"),
    ];
    for (text, want) in bad {
        let e = ParamFile::parse(text, Path::new("bad.yaml"))
            .err()
            .unwrap_or_else(|| panic!("accepted {text:?}"));
        let msg = e.to_string();
        assert!(
            msg.contains("bad.yaml") && msg.contains(want),
            "{text:?}: {msg}"
        );
    }
    let e = ParamFile::parse("a: [1\n", Path::new("y.yaml")).err();
    assert!(matches!(e, Some(ParamsError::Yaml { .. })), "{e:?}");
}

#[test]
fn later_entries_and_sources_override_earlier_ones() -> Result<()> {
    let dir = tempfile::tempdir().map_err(|source| ParamsError::Io {
        path: "tmp".into(),
        source,
    })?;
    let a = dir.path().join("a.yaml");
    let b = dir.path().join("b.yaml");
    let write = |p: &Path, t: &str| {
        std::fs::write(p, t).map_err(|source| ParamsError::Io {
            path: p.to_owned(),
            source,
        })
    };
    // In one file, the later entry wins even if it is less specific.
    write(
        &a,
        "/ns/n:\n  ros__parameters: {x: 1, y: 1, z: 1}\n/**:\n  ros__parameters: {y: 2}\n",
    )?;
    write(&b, "/**/n:\n  ros__parameters: {z: 3}\n")?;
    let (a, b) = (a.to_string_lossy(), b.to_string_lossy());
    let c = cfg(
        "n",
        "/ns",
        &[
            "--ros-args",
            "--params-file",
            &a,
            "-p",
            "x:=10",
            "-p",
            "z:=10",
            "--params-file",
            &b,
        ],
    );
    assert_eq!(value(&c, "x"), ParamValue::Integer(10));
    assert_eq!(value(&c, "y"), ParamValue::Integer(2));
    assert_eq!(value(&c, "z"), ParamValue::Integer(3));
    assert!(
        matches!(&c.param("z").map(|p| &p.origin), Some(ParamOrigin::File { section, .. }) if section == "/**/n")
    );
    assert!(
        matches!(&c.param("x").map(|p| &p.origin), Some(ParamOrigin::Rule { rule }) if rule == "x:=10")
    );
    let missing = NodeConfig::from_args(
        "n",
        "/",
        ["--ros-args", "--params-file", "/nonexistent/p.yaml"],
    );
    assert!(
        matches!(missing, Err(ParamsError::Io { .. })),
        "{missing:?}"
    );
    Ok(())
}

#[test]
fn ros_args_type_values_as_yaml() {
    let c = cfg(
        "n",
        "/",
        &[
            "--ros-args",
            "-p",
            "i:=5",
            "-p",
            "d:=2.5",
            "-p",
            "b:=true",
            "-p",
            "s:=hello",
            "-p",
            "q:='5'",
            "--param",
            "l:=[1, 2, 3]",
            "-p",
            "sl:=[a, b]",
            "-p",
            "e:=",
            "-p",
            "path:=/tmp/x.yaml",
        ],
    );
    assert_eq!(value(&c, "i"), ParamValue::Integer(5));
    assert_eq!(value(&c, "d"), ParamValue::Double(2.5));
    assert_eq!(value(&c, "b"), ParamValue::Bool(true));
    assert_eq!(value(&c, "s"), ParamValue::String("hello".into()));
    assert_eq!(value(&c, "q"), ParamValue::String("5".into()));
    assert_eq!(value(&c, "l"), ParamValue::IntegerArray(vec![1, 2, 3]));
    assert_eq!(
        value(&c, "sl"),
        ParamValue::StringArray(vec!["a".into(), "b".into()])
    );
    assert_eq!(value(&c, "e"), ParamValue::String(String::new()));
    assert_eq!(value(&c, "path"), ParamValue::String("/tmp/x.yaml".into()));
}

#[test]
fn ros_args_sections_and_other_arguments() -> Result<()> {
    let a = RosArgs::parse([
        "--verbose",
        "--ros-args",
        "-p",
        "a:=1",
        "--",
        "file.txt",
        "--ros-args",
        "-r",
        "x:=y",
    ])?;
    assert_eq!(a.non_ros, ["--verbose", "file.txt"]);
    assert_eq!(a.params.len(), 1);
    assert_eq!(a.remaps.len(), 1);
    for bad in [
        vec!["--ros-args", "-p"],
        vec!["--ros-args", "-p", "a=1"],
        vec!["--ros-args", "--bogus"],
        vec!["--ros-args", "--enclave", "/e"],
        vec!["--ros-args", "-r", "a:=1bad"],
        vec!["--ros-args", "-r", "__ns:=relative"],
        vec!["--ros-args", "-r", "__node:=bad-name"],
        vec!["--ros-args", "-r", "__foo:=x"],
        vec!["--ros-args", "--log-level", "loud"],
        vec!["--ros-args", "-p", ":=1"],
    ] {
        assert!(RosArgs::parse(bad.clone()).is_err(), "accepted {bad:?}");
    }
    Ok(())
}

#[test]
fn node_and_namespace_remaps_rename_the_node() {
    let c = cfg(
        "talker",
        "/",
        &["--ros-args", "-r", "__ns:=/cav1", "-r", "__node:=agent"],
    );
    assert_eq!(
        (c.name(), c.namespace(), c.fqn().as_str()),
        ("agent", "/cav1", "/cav1/agent")
    );
    // The first matching rule applies; prefixed rules only for their node.
    let c = cfg(
        "talker",
        "",
        &[
            "--ros-args",
            "-r",
            "other:__ns:=/x",
            "-r",
            "talker:__ns:=/y",
            "-r",
            "__ns:=/z",
        ],
    );
    assert_eq!(c.fqn(), "/y/talker");
    let c = cfg("talker", "rel", &["--ros-args", "-r", "__name:=t2"]);
    assert_eq!(c.fqn(), "/rel/t2");
}

#[test]
fn node_prefixed_param_rules_apply_to_that_node_only() {
    let args = [
        "--ros-args",
        "-p",
        "talker:a:=1",
        "-p",
        "other:a:=2",
        "-p",
        "/**/talker:b:=3",
    ];
    let c = cfg("talker", "/ns", &args);
    assert_eq!(value(&c, "a"), ParamValue::Integer(1));
    assert_eq!(value(&c, "b"), ParamValue::Integer(3));
    let c = cfg("listener", "/ns", &args);
    assert!(c.params().is_empty());
}

#[test]
fn log_level_rules() {
    let c = cfg("n", "/cav1", &["--ros-args", "--log-level", "WARN"]);
    assert_eq!(c.log_level(), Some(LogLevel::Warn));
    let c = cfg(
        "n",
        "/cav1",
        &[
            "--ros-args",
            "--log-level",
            "cav1.n:=debug",
            "--log-level",
            "info",
        ],
    );
    assert_eq!(c.log_level(), Some(LogLevel::Debug));
    assert_eq!(LogLevel::Fatal.as_tracing_directive(), Some("error"));
    assert_eq!(cfg("n", "/", &[]).log_level(), None);
}

// The examples of the ROS 2 design article "Topic and Service name mapping".
#[test]
fn topic_name_validation_follows_the_ros2_design_examples() {
    for ok in [
        "foo",
        "abc123",
        "_foo",
        "Foo",
        "BAR",
        "~",
        "foo/bar",
        "~/foo",
        "{foo}_bar",
        "foo/{ping}/bar",
        "foo/_bar",
        "foo_/bar",
        "foo_",
        "/foo",
        "/foo/bar",
    ] {
        assert!(
            validate_topic_name(ok).is_ok(),
            "{ok}: {:?}",
            validate_topic_name(ok)
        );
    }
    for bad in [
        "123abc",
        "123",
        "foo bar",
        " ",
        "",
        "foo//bar",
        "/~",
        "~foo",
        "foo~",
        "foo~/bar",
        "foo/~bar",
        "foo/~/bar",
        "foo/",
        "foo/1x",
        "{foo",
        "foo}",
        "{}",
        "{a/b}",
        "a-b",
    ] {
        assert!(validate_topic_name(bad).is_err(), "accepted {bad:?}");
    }
    for (ok, bad) in [("a_1", "1a"), ("_", "a b")] {
        assert!(validate_node_name(ok).is_ok());
        assert!(validate_node_name(bad).is_err());
    }
    assert!(validate_namespace("/").is_ok() && validate_namespace("/a/b_2").is_ok());
    for bad in ["", "a", "/a/", "//a", "/a//b", "/1a", "/a-b"] {
        assert!(validate_namespace(bad).is_err(), "accepted {bad:?}");
    }
    assert!(validate_full_topic_name("/").is_err());
}

#[test]
fn topic_expansion_follows_the_ros2_design_table() -> Result<()> {
    // | input | node my_node, no namespace | node my_node in /my_ns |
    let table = [
        ("ping", "/ping", "/my_ns/ping"),
        ("/ping", "/ping", "/ping"),
        ("~", "/my_node", "/my_ns/my_node"),
        ("~/ping", "/my_node/ping", "/my_ns/my_node/ping"),
        ("{node}", "/my_node", "/my_ns/my_node"),
        ("{ns}/ping", "/ping", "/my_ns/ping"),
        ("{namespace}/{node}/x", "/my_node/x", "/my_ns/my_node/x"),
        ("a/b", "/a/b", "/my_ns/a/b"),
    ];
    for (input, root, in_ns) in table {
        assert_eq!(expand_topic_name(input, "my_node", "/")?, root, "{input}");
        assert_eq!(
            expand_topic_name(input, "my_node", "/my_ns")?,
            in_ns,
            "{input}"
        );
    }
    assert!(expand_topic_name("{foo}_bar", "n", "/").is_err());
    assert!(expand_topic_name("ping", "1n", "/").is_err());
    Ok(())
}

#[test]
fn remaps_match_expanded_names_and_the_first_rule_wins() -> Result<()> {
    let c = cfg(
        "agent_node",
        "/cav1",
        &[
            "--ros-args",
            "-r",
            "lidar/points:=/velodyne_points",
            "-r",
            "/cav1/lidar/points:=/never",
            "-r",
            "~/debug:=dbg",
            "-r",
            "fusion_node:/v2x/bev_features:=/other",
            "-r",
            "agent_node:/map/vector:=/map2",
        ],
    );
    assert_eq!(c.resolve_topic("lidar/points")?, "/velodyne_points");
    assert_eq!(c.resolve_topic("/cav1/lidar/points")?, "/velodyne_points");
    assert_eq!(c.resolve_topic("~/debug")?, "/cav1/dbg");
    assert_eq!(c.resolve_topic("/v2x/bev_features")?, "/v2x/bev_features");
    assert_eq!(c.resolve_topic("/map/vector")?, "/map2");
    assert_eq!(
        c.resolve_topic("localization/odometry")?,
        "/cav1/localization/odometry"
    );
    Ok(())
}

/// An enum parameter (lower-case YAML strings).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(rename_all = "lowercase")]
enum Transport {
    Iceoryx2,
    Dds,
}

#[derive(Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
struct Model {
    /// A nested parameter: `model.config`.
    config: String,
    scale: f64,
}

impl Default for Model {
    fn default() -> Self {
        Model {
            config: "lite.yaml".into(),
            scale: 1.0,
        }
    }
}

#[derive(Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
struct Demo {
    rate_hz: f64,
    frames: u32,
    name: String,
    transport: Transport,
    ids: Vec<i64>,
    tags: Vec<String>,
    model: Model,
    limit: Option<f64>,
}

impl Default for Demo {
    fn default() -> Self {
        Demo {
            rate_hz: 2.0,
            frames: 5,
            name: "x".into(),
            transport: Transport::Iceoryx2,
            ids: vec![],
            tags: vec!["a".into()],
            model: Model::default(),
            limit: None,
        }
    }
}

#[test]
fn typed_view_fills_a_serde_struct_with_defaults() -> Result<()> {
    let mut c = cfg(
        "n",
        "/",
        &[
            "--ros-args",
            "-p",
            "rate_hz:=4",
            "-p",
            "ids:=[1, -2]",
            "-p",
            "transport:=dds",
            "-p",
            "model.scale:=0.5",
            "-p",
            "use_sim_time:=true",
            "-p",
            "limit:=3.5",
        ],
    );
    c.apply_file(&file(
        "/**:\n  ros__parameters:\n    model: {config: paper.yaml}\n    tags: []\n",
    ));
    let p = c.typed::<Demo>()?;
    assert!(p.use_sim_time);
    assert_eq!(
        p.node,
        Demo {
            rate_hz: 4.0,
            ids: vec![1, -2],
            transport: Transport::Dds,
            tags: vec![],
            model: Model {
                config: "paper.yaml".into(),
                scale: 0.5
            },
            limit: Some(3.5),
            ..Demo::default()
        }
    );
    assert_eq!(cfg("n", "/", &[]).typed::<Demo>()?.node, Demo::default());
    Ok(())
}

fn typed_err(c: &NodeConfig) -> String {
    match c.typed::<Demo>() {
        Ok(p) => panic!("accepted {p:?}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn typed_view_errors_name_the_parameter_and_the_file() {
    let mut c = cfg("n", "/ns", &[]);
    c.apply_file(
        &ParamFile::parse(
            "/**/n:\n  ros__parameters:\n    frames: many\n",
            Path::new("launch_yaml/params/nodes.yaml"),
        )
        .unwrap_or_else(|e| panic!("{e}")),
    );
    let msg = typed_err(&c);
    assert!(
        msg.contains("`frames`")
            && msg.contains("launch_yaml/params/nodes.yaml")
            && msg.contains("/**/n"),
        "{msg}"
    );

    let msg = typed_err(&cfg("n", "/", &["--ros-args", "-p", "frames:=-1"]));
    assert!(
        msg.contains("`frames`") && msg.contains("-p frames:=-1"),
        "{msg}"
    );
    let msg = typed_err(&cfg("n", "/", &["--ros-args", "-p", "transport:=tcp"]));
    assert!(
        msg.contains("`transport`") && msg.contains("unknown variant"),
        "{msg}"
    );
    let msg = typed_err(&cfg("n", "/", &["--ros-args", "-p", "ids:=[a]"]));
    assert!(msg.contains("`ids`"), "{msg}");
    let msg = typed_err(&cfg("n", "/", &["--ros-args", "-p", "use_sim_time:=1"]));
    assert!(
        msg.contains("use_sim_time") && msg.contains("bool"),
        "{msg}"
    );

    let mut c = cfg("n", "/", &[]);
    c.apply_file(&file("n:\n  ros__parameters:\n    rate_hx: 3.0\n"));
    let msg = typed_err(&c);
    assert!(
        msg.contains("unknown parameter `rate_hx`")
            && msg.contains("test.yaml")
            && msg.contains("rate_hz"),
        "{msg}"
    );
    let msg = typed_err(&cfg("n", "/", &["--ros-args", "-p", "model.size:=3"]));
    assert!(msg.contains("unknown parameter `model.size`"), "{msg}");
    let msg = typed_err(&cfg("n", "/", &["--ros-args", "-p", "model:=3"]));
    assert!(msg.contains("`model`"), "{msg}");
    let msg = typed_err(&cfg(
        "n",
        "/",
        &["--ros-args", "-p", "a:=1", "-p", "a.b:=2"],
    ));
    assert!(msg.contains("prefix"), "{msg}");
}

#[test]
fn unknown_parameters_are_errors_without_deny_unknown_fields_too() {
    #[derive(Debug, Deserialize, Default)]
    #[serde(default)]
    struct Lax {
        #[allow(dead_code)]
        a: i64,
    }
    let c = cfg("n", "/", &["--ros-args", "-p", "b:=1"]);
    let e = c
        .typed::<Lax>()
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(e.contains("unknown parameter `b`"), "{e}");
    #[derive(Debug, Deserialize)]
    struct Required {
        #[allow(dead_code)]
        agent_id: String,
    }
    let e = cfg("n", "/ns", &[])
        .typed::<Required>()
        .err()
        .map(|e| e.to_string());
    assert!(
        e.as_deref()
            .is_some_and(|e| e.contains("/ns/n") && e.contains("agent_id")),
        "{e:?}"
    );
}

#[test]
fn values_print_as_yaml_that_reads_back() {
    let vals = [
        ParamValue::Bool(true),
        ParamValue::Integer(-4),
        ParamValue::Double(2.0),
        ParamValue::Double(1e-7),
        ParamValue::Double(f64::NEG_INFINITY),
        ParamValue::String("cav1".into()),
        ParamValue::String("5".into()),
        ParamValue::String("true".into()),
        ParamValue::String("".into()),
        ParamValue::String("a: b # c".into()),
        ParamValue::String("it's \"q\"\n".into()),
        ParamValue::String("[x]".into()),
        ParamValue::String("007".into()),
        ParamValue::String("yes".into()),
        ParamValue::String("1e5".into()),
        ParamValue::DoubleArray(vec![1.0, 2.5]),
        ParamValue::StringArray(vec!["a b".into(), "1".into()]),
        ParamValue::StringArray(vec![]),
        ParamValue::BoolArray(vec![false]),
        ParamValue::IntegerArray(vec![1, 2]),
    ];
    for v in vals {
        let text = v.to_yaml();
        assert_eq!(ParamValue::parse_yaml_str(&text), Ok(v.clone()), "{text}");
    }
    assert_eq!(ParamValue::String("cav1".into()).to_yaml(), "cav1");
    assert_eq!(ParamValue::String("5".into()).to_yaml(), "\"5\"");
}
