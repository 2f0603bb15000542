//! The ROS 2 launch YAML format, rule by rule: arguments, variables, substitutions,
//! groups and namespaces, includes, node and executable command lines, conditions,
//! exit policies, and the errors for what is not supported.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use v2xpnp_ros::launch::{
    self, LaunchDescription, LaunchError, LaunchOptions, ParamArg, ProcessSpec,
};
use v2xpnp_ros::params::ParamValue;

type TestResult = Result<(), Box<dyn std::error::Error>>;

struct Dir {
    dir: tempfile::TempDir,
    opts: LaunchOptions,
}

impl Dir {
    fn new() -> Self {
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let bin = dir.path().join("bin");
        std::fs::create_dir_all(&bin).unwrap_or_else(|e| panic!("{e}"));
        let mut env = BTreeMap::new();
        env.insert("HOME".to_owned(), "/home/tester".to_owned());
        env.insert("PATH".to_owned(), "/usr/bin:/bin".to_owned());
        let opts = LaunchOptions {
            args: Vec::new(),
            bin_dirs: vec![bin],
            share_dir: PathBuf::from("/share/v2xpnp"),
            env,
        };
        Dir { dir, opts }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.path(name);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent).unwrap_or_else(|e| panic!("{e}"));
        }
        std::fs::write(&p, text).unwrap_or_else(|e| panic!("{e}"));
        p
    }

    fn load(&self, text: &str, args: &[(&str, &str)]) -> Result<LaunchDescription, LaunchError> {
        let path = self.write("main.launch.yaml", text);
        let mut opts = self.opts.clone();
        opts.args = args
            .iter()
            .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
            .collect();
        launch::load(&path, &opts)
    }

    fn ok(&self, text: &str, args: &[(&str, &str)]) -> LaunchDescription {
        self.load(text, args).unwrap_or_else(|e| panic!("{e}"))
    }

    fn err(&self, text: &str, args: &[(&str, &str)]) -> String {
        match self.load(text, args) {
            Ok(d) => panic!("accepted:\n{text}\ngave {d:?}"),
            Err(e) => e.to_string(),
        }
    }
}

fn only(desc: &LaunchDescription) -> &ProcessSpec {
    assert_eq!(desc.processes.len(), 1, "{:?}", desc.processes);
    &desc.processes[0]
}

#[test]
fn arguments_defaults_overrides_choices_and_required() {
    let d = Dir::new();
    let text = "launch:\n- arg: {name: a, default: one, description: first}\n- arg: {name: b}\n\
                - executable: {cmd: \"echo $(var a) $(var b)\"}\n";
    let desc = d.ok(text, &[("b", "two")]);
    assert_eq!(only(&desc).args, ["one", "two"]);
    assert_eq!(desc.args[0].description.as_deref(), Some("first"));
    assert_eq!(desc.args[1].value, "two");
    let desc = d.ok(text, &[("a", "uno"), ("b", "2")]);
    assert_eq!(only(&desc).args, ["uno", "2"]);
    let msg = d.err(text, &[]);
    assert!(
        msg.contains("main.launch.yaml:3") && msg.contains("`b` is required"),
        "{msg}"
    );
    let msg = d.err(text, &[("b", "x"), ("c", "y")]);
    assert!(
        msg.contains("`c`") && msg.contains("not declared") && msg.contains("a, b"),
        "{msg}"
    );
    let choice =
        "launch:\n- arg: {name: t, default: dds, choice: [{value: dds}, {value: iceoryx2}]}\n";
    d.ok(choice, &[("t", "iceoryx2")]);
    assert!(d
        .err(choice, &[("t", "tcp")])
        .contains("not one of: dds, iceoryx2"));
    let parsed = LaunchOptions::parse_args(["a:=1", "b:=x:=y", "c:="]).unwrap_or_default();
    assert_eq!(
        parsed,
        [
            ("a".into(), "1".into()),
            ("b".into(), "x:=y".into()),
            ("c".into(), "".into())
        ]
    );
    assert!(LaunchOptions::parse_args(["novalue"]).is_err());
}

#[test]
fn let_sets_variables_in_order() {
    let d = Dir::new();
    let desc = d.ok(
        "launch:\n- let: {name: x, value: a}\n- let: {name: y, value: \"$(var x)b\"}\n\
         - let: {name: x, value: c}\n- executable: {cmd: \"echo $(var x) $(var y)\"}\n",
        &[],
    );
    assert_eq!(only(&desc).args, ["c", "ab"]);
    let msg = d.err("launch:\n- executable: {cmd: \"echo $(var nope)\"}\n", &[]);
    assert!(
        msg.contains("main.launch.yaml:2")
            && msg.contains("launch[0].executable.cmd")
            && msg.contains("undefined launch argument or variable `nope`"),
        "{msg}"
    );
}

#[test]
fn substitutions_env_packages_files_and_logic() {
    let d = Dir::new();
    let prefix = d.path("ament");
    std::fs::create_dir_all(prefix.join("share/other_pkg")).unwrap_or_else(|e| panic!("{e}"));
    let mut opts = d.opts.clone();
    opts.env.insert(
        "AMENT_PREFIX_PATH".into(),
        prefix.to_string_lossy().into_owned(),
    );
    let path = d.write(
        "sub/x.launch.yaml",
        "launch:\n- executable:\n    cmd: >-\n      echo $(env HOME) $(env NOPE fallback) [$(optenv NOPE)] $(optenv HOME)\n      \
         $(find-pkg-share v2xpnp) $(find-pkg-share v2xpnp_ros) $(find-pkg-share other_pkg)\n      \
         $(dirname) $(filename) $(not true) $(and true 0) $(or false 1)\n      \
         $(equals 1 1.0) $(equals True true) $(not-equals a b) $(eval '2 * 3 + 1')\n      \
         $(eval \"'$(env HOME)' == '/home/tester'\") $(var $(env NOPE x) default)\n",
    );
    let desc = launch::load(&path, &opts).unwrap_or_else(|e| panic!("{e}"));
    let dir = std::fs::canonicalize(d.path("sub")).unwrap_or_default();
    let want = [
        "/home/tester".to_owned(),
        "fallback".into(),
        "[]".into(),
        "/home/tester".into(),
        "/share/v2xpnp".into(),
        "/share/v2xpnp".into(),
        prefix
            .join("share/other_pkg")
            .to_string_lossy()
            .into_owned(),
        dir.to_string_lossy().into_owned(),
        dir.join("x.launch.yaml").to_string_lossy().into_owned(),
        "false".into(),
        "false".into(),
        "true".into(),
        "true".into(),
        "true".into(),
        "true".into(),
        "7".into(),
        "True".into(),
        "default".into(),
    ];
    assert_eq!(only(&desc).args, want);
    // $(anon) is stable per name within one launch.
    let desc = d.ok(
        "launch:\n- executable: {cmd: \"echo $(anon n) $(anon n) $(anon m)\"}\n",
        &[],
    );
    let a = &only(&desc).args;
    assert!(
        a[0] == a[1] && a[0] != a[2] && a[0].starts_with("n_"),
        "{a:?}"
    );
}

#[test]
fn unsupported_and_malformed_substitutions_name_file_line_and_key() {
    let d = Dir::new();
    let cases = [
        ("launch:\n- arg: {name: a, default: x}\n- executable:\n    cmd: \"echo $(command ls)\"\n", ":4", "unknown substitution `$(command ...)`"),
        ("launch:\n- executable:\n    cmd: echo\n    name: \"$(find-exec sh)\"\n", ":4", "launch[0].executable.name"),
        ("launch:\n- executable: {cmd: \"echo $(var a\"}\n", ":2", "missing `)`"),
        ("launch:\n- executable: {cmd: \"echo $(env A B C)\"}\n", ":2", "takes 1 or 2 argument(s), got 3"),
        ("launch:\n- executable: {cmd: \"echo $(env UNSET_VAR)\"}\n", ":2", "`UNSET_VAR` is not set"),
        ("launch:\n- executable: {cmd: \"echo $(find-pkg-share nope)\"}\n", ":2", "package `nope` not found"),
        ("launch:\n- executable: {cmd: \"echo $(eval 'os.system(1)')\"}\n", ":2", "$(eval"),
        ("launch:\n- executable: {cmd: \"echo $(not maybe)\"}\n", ":2", "expects true or false"),
    ];
    for (text, line, want) in cases {
        let msg = d.err(text, &[]);
        assert!(
            msg.contains(&format!("main.launch.yaml{line}")) && msg.contains(want),
            "{text}\n=> {msg}"
        );
    }
}

#[test]
fn unknown_actions_attributes_and_layouts_are_rejected() {
    let d = Dir::new();
    let cases = [
        ("launch:\n- node_container: {name: x}\n", ":2", "unknown action `node_container`"),
        ("launch:\n- executable:\n    cmd: echo\n    respawnn: \"true\"\n", ":4", "unknown attribute `respawnn`"),
        ("launch:\n- node: {pkg: v2xpnp, exec: agent_node, parameters: []}\n", ":2", "unknown attribute `parameters`"),
        ("nodes: []\n", ":1", "one top-level key"),
        ("launch:\n- {a: 1, b: 2}\n", "", "mapping with one key"),
        ("launch:\n- executable:\n    cmd: echo\n    on_exit: restart\n", ":4", "`shutdown` only"),
        ("launch:\n- executable:\n    cmd: echo\n    output: file\n", ":4", "screen, log, both or own_log"),
        ("launch:\n- executable:\n    cmd: echo\n    respawn_delay: \"-1\"\n", ":4", "seconds >= 0"),
        ("launch:\n- executable:\n    cmd: echo\n    if: maybe\n", ":4", "true, false, 1 or 0"),
        ("launch:\n- node: {pkg: v2xpnp, exec: agent_nod}\n", ":2", "no executable `agent_nod`"),
        ("launch:\n- node: {pkg: v2xpnp, exec: agent_node, name: bad-name}\n", ":2", "invalid node name"),
        ("launch:\n- node: {pkg: v2xpnp, exec: agent_node, namespace: /1bad}\n", ":2", "invalid namespace"),
        ("launch:\n- node:\n    pkg: v2xpnp\n    exec: agent_node\n    remap: [{from: a b, to: c}]\n", ":5", "invalid topic name"),
        ("launch:\n- node:\n    pkg: v2xpnp\n    exec: agent_node\n    param: [{name: p}]\n", "", "needs `value`"),
        ("launch:\n- node:\n    pkg: v2xpnp\n    exec: agent_node\n    param: [{from: missing.yaml}]\n", ":5", "does not exist"),
        ("launch:\n- include: {file: other.launch.py}\n", ":2", "only YAML launch files"),
        ("launch:\n- include: {file: missing.launch.yaml}\n", ":2", "cannot read"),
        ("launch:\n- node: {pkg: some_ros_pkg, exec: talker}\n", ":2", "AMENT_PREFIX_PATH"),
        ("launch: [\n", "", "main.launch.yaml"),
    ];
    for (text, line, want) in cases {
        let msg = d.err(text, &[]);
        assert!(
            msg.contains(&format!("main.launch.yaml{line}")) && msg.contains(want),
            "{text}\n=> {msg}"
        );
    }
}

#[test]
fn node_command_lines_follow_launch_ros() -> TestResult {
    let d = Dir::new();
    let params = d.write("params.yaml", "/**:\n  ros__parameters: {a: 1}\n");
    let desc = d.ok(
        "launch:\n- arg: {name: rate, default: \"4\"}\n- set_parameter: {name: use_sim_time, value: true}\n\
         - set_remap: {from: /clock, to: /sim/clock}\n- node:\n    pkg: v2xpnp\n    exec: agent_node\n\
         \x20   name: agent_node\n    namespace: cav1\n    args: \"--verbose 'two words'\"\n    ros_args: \"--log-level debug\"\n\
         \x20   param:\n    - {name: step_hz, value: $(var rate)}\n    - {name: id, value: \"007\", type: str}\n\
         \x20   - {name: ratio, value: \"$(var rate).5\"}\n    - {name: ids, value: [1, \"$(var rate)\"]}\n\
         \x20   - {name: mix, value: [1, 2.5]}\n    - {name: on, value: \"true\"}\n    - {name: path, value: /a/b c.yaml}\n\
         \x20   - from: params.yaml\n    - name: model\n      param:\n      - {name: config, value: lite.yaml}\n\
         \x20     - name: head\n        param: [{name: score, value: 0.2}]\n\
         \x20   remap:\n    - {from: lidar/points, to: /velodyne_points}\n",
        &[],
    );
    let p = only(&desc);
    assert_eq!(p.label, "cav1/agent_node");
    assert_eq!(p.program, d.opts.bin_dirs[0].join("agent_node"));
    assert!(!p.program_found);
    let params = std::fs::canonicalize(params)?
        .to_string_lossy()
        .into_owned();
    let want = [
        "--verbose",
        "two words",
        "--ros-args",
        "-r",
        "__node:=agent_node",
        "-r",
        "__ns:=/cav1",
        "-p",
        "use_sim_time:=true",
        "-p",
        "step_hz:=4",
        "-p",
        "id:=\"007\"",
        "-p",
        "ratio:=4.5",
        "-p",
        "ids:=[1, 4]",
        "-p",
        "mix:=[1.0, 2.5]",
        "-p",
        "on:=true",
        "-p",
        "path:=/a/b c.yaml",
        "--params-file",
        &params,
        "-p",
        "model.config:=lite.yaml",
        "-p",
        "model.head.score:=0.2",
        "-r",
        "/clock:=/sim/clock",
        "-r",
        "lidar/points:=/velodyne_points",
        "--log-level",
        "debug",
    ];
    assert_eq!(p.args, want);
    let node = p.node.as_ref().ok_or("no node info")?;
    assert_eq!(node.fqn().as_deref(), Some("/cav1/agent_node"));
    assert!(node.params.contains(&ParamArg::Value {
        name: "id".into(),
        value: ParamValue::String("007".into())
    }));
    // The node reads back exactly these values.
    let cfg = v2xpnp_ros::params::NodeConfig::from_args("agent_node", "/", p.args.iter().cloned())?;
    assert_eq!(
        cfg.param("id").map(|p| p.value.clone()),
        Some(ParamValue::String("007".into()))
    );
    assert_eq!(
        cfg.param("a").map(|p| p.value.clone()),
        Some(ParamValue::Integer(1))
    );
    assert_eq!(
        cfg.param("ids").map(|p| p.value.clone()),
        Some(ParamValue::IntegerArray(vec![1, 4]))
    );
    assert_eq!(cfg.resolve_topic("lidar/points")?, "/velodyne_points");
    assert_eq!(cfg.args(), ["--verbose", "two words"]);

    // A node with nothing to pass gets no --ros-args; an executable that exists is found.
    let exe = d.opts.bin_dirs[0].join("fusion_node");
    std::fs::write(&exe, "#!/bin/sh\n")?;
    std::fs::set_permissions(&exe, std::os::unix::fs::PermissionsExt::from_mode(0o755))?;
    let desc = d.ok(
        "launch:\n- node: {pkg: v2xpnp_ros, exec: fusion_node}\n",
        &[],
    );
    let p = only(&desc);
    assert!(
        p.program_found && p.args.is_empty() && p.label == "fusion_node",
        "{p:?}"
    );
    Ok(())
}

#[test]
fn groups_scope_namespaces_variables_parameters_and_environment() {
    let d = Dir::new();
    let desc = d.ok(
        "launch:\n- let: {name: v, value: outer}\n- push-ros-namespace: {namespace: top}\n\
         - group:\n  - push-ros-namespace: {namespace: inner}\n  - let: {name: v, value: inner}\n\
         \x20 - set_parameter: {name: p, value: 1}\n  - set_env: {name: E, value: \"1\"}\n\
         \x20 - node: {pkg: v2xpnp, exec: agent_node, name: a}\n\
         \x20 - node: {pkg: v2xpnp, exec: agent_node, name: b, namespace: /abs}\n\
         - node: {pkg: v2xpnp, exec: agent_node, name: c, args: $(var v)}\n\
         - group:\n    scoped: \"false\"\n    children:\n    - push_ros_namespace: {namespace: leaked}\n\
         \x20   - let: {name: v, value: leaked}\n    - unset_env: {name: HOME}\n\
         - node: {pkg: v2xpnp, exec: agent_node, name: d, args: $(var v)}\n\
         - group:\n    forwarding: \"false\"\n    keep: [{name: k, value: kept}]\n    children:\n\
         \x20   - executable: {cmd: \"echo $(var k) $(optenv E none)\"}\n",
        &[],
    );
    let labels: Vec<&str> = desc.processes.iter().map(|p| p.label.as_str()).collect();
    assert_eq!(
        labels,
        ["top/inner/a", "abs/b", "top/c", "top/leaked/d", "echo"]
    );
    let a = &desc.processes[0];
    assert!(a.args.contains(&"__ns:=/top/inner".to_owned()) && a.args.contains(&"p:=1".to_owned()));
    assert_eq!(a.env.get("E"), Some(&Some("1".to_owned())));
    let c = &desc.processes[2];
    assert_eq!(c.args[0], "outer", "a scoped group's let does not leak");
    assert!(!c.args.contains(&"p:=1".to_owned()) && c.env.is_empty());
    let dd = &desc.processes[3];
    assert_eq!(dd.args[0], "leaked");
    assert_eq!(dd.env.get("HOME"), Some(&None));
    // forwarding: false starts from the kept configurations only; $(var v) would fail.
    assert_eq!(desc.processes[4].args, ["kept", "none"]);
    let msg = d.err("launch:\n- group:\n    forwarding: \"false\"\n    children:\n    - executable: {cmd: \"echo $(var x)\"}\n", &[("x", "1")]);
    assert!(msg.contains("undefined"), "{msg}");
}

#[test]
fn includes_pass_arguments_and_share_the_scope() {
    let d = Dir::new();
    d.write(
        "parts/one.launch.yaml",
        "launch:\n- arg: {name: who, default: nobody}\n- let: {name: from_include, value: yes}\n\
         - node: {pkg: v2xpnp, exec: agent_node, name: n, namespace: $(var who)}\n",
    );
    let desc = d.ok(
        "launch:\n- arg: {name: top, default: t}\n- include:\n    file: parts/one.launch.yaml\n    arg: [{name: who, value: cav1}]\n\
         - include:\n    file: $(dirname)/parts/one.launch.yaml\n    arg: [{name: who, value: \"$(var top)2\"}]\n\
         - group:\n  - include: {file: parts/one.launch.yaml}\n\
         - executable: {cmd: \"echo $(var from_include) $(var who)\"}\n",
        &[],
    );
    let labels: Vec<&str> = desc.processes.iter().map(|p| p.label.as_str()).collect();
    // The third include sees `who` from the second (ROS 2 includes are not scoped).
    assert_eq!(labels, ["cav1/n", "t2/n", "t2/n-2", "echo"]);
    assert_eq!(desc.processes[3].args, ["yes", "t2"]);
    let names: Vec<&str> = desc.args.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names, ["top", "who"]);
    // Command-line arguments reach included files.
    let desc = d.ok(
        "launch:\n- include: {file: parts/one.launch.yaml}\n",
        &[("who", "rsu1")],
    );
    assert_eq!(only(&desc).label, "rsu1/n");
    // A cycle is caught.
    d.write(
        "loop.launch.yaml",
        "launch:\n- include: {file: loop.launch.yaml}\n",
    );
    let msg = launch::load(&d.path("loop.launch.yaml"), &d.opts)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(msg.contains("deeper than"), "{msg}");
}

#[test]
fn executables_conditions_and_exit_policies() {
    let d = Dir::new();
    let desc = d.ok(
        "launch:\n- arg: {name: on, default: \"true\"}\n\
         - executable:\n    cmd: sh -c 'echo \"$0\" $(var on)' x\n    name: req\n    on_exit: shutdown\n\
         \x20   env: [{name: A, value: b}]\n    cwd: /tmp\n    sigterm_timeout: \"1.5\"\n    sigkill_timeout: \"0.5\"\n\
         - executable: {cmd: sleep 1, required: \"true\", if: $(var on)}\n\
         - executable: {cmd: sleep 2, unless: $(var on)}\n\
         - executable: {cmd: sleep 3, if: \"$(eval '1 + 1 == 2')\", respawn: \"True\", respawn_delay: \"0.25\", respawn_max_retries: \"3\"}\n\
         - executable: {cmd: echo $(var on), shell: \"true\", name: sh}\n\
         - executable: {cmd: sleep 4, launch-prefix: \"nice -n 5\"}\n",
        &[],
    );
    let labels: Vec<&str> = desc.processes.iter().map(|p| p.label.as_str()).collect();
    // The label is the executable's, not the prefix's.
    assert_eq!(labels, ["req", "sleep", "sleep-2", "sh", "sleep-3"]);
    let req = &desc.processes[0];
    assert!(req.program.ends_with("sh") && req.program_found);
    assert_eq!(req.args, ["-c", "echo \"$0\" true", "x"]);
    assert!(req.required && !req.respawn);
    assert_eq!(req.env.get("A"), Some(&Some("b".into())));
    assert_eq!(req.cwd.as_deref(), Some(Path::new("/tmp")));
    assert_eq!(
        (req.sigterm_timeout_secs, req.sigkill_timeout_secs),
        (1.5, 0.5)
    );
    assert!(desc.processes[1].required && desc.processes[1].args == ["1"]);
    let respawn = &desc.processes[2];
    assert!(
        respawn.respawn && respawn.respawn_delay_secs == 0.25 && respawn.respawn_max_retries == 3
    );
    assert_eq!(respawn.args, ["3"]);
    assert_eq!(desc.processes[3].args, ["-c", "echo true"]);
    let nice = &desc.processes[4];
    assert!(nice.program.ends_with("nice"));
    assert_eq!(nice.args[..2], ["-n", "5"]);
    assert!(
        nice.args[2].ends_with("sleep") && nice.args[3] == "4",
        "{:?}",
        nice.args
    );
    let d2 = d.ok("launch:\n- timer:\n    period: \"1.5\"\n    children:\n    - timer:\n        period: 1\n        children:\n        - executable: {cmd: sleep 5}\n- executable: {cmd: sleep 6}\n", &[]);
    assert_eq!(d2.processes[0].start_delay_secs, 2.5);
    assert_eq!(d2.processes[1].start_delay_secs, 0.0);
}
