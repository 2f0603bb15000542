//! The ROS 2 launch YAML format (`*.launch.yaml`, as `ros2 launch` reads it) for our
//! executables: [`load`] reads a launch file and resolves it into a typed
//! [`LaunchDescription`], the processes to start with their command lines,
//! environment and exit policies. Starting and supervising them is `v2xpnp launch`
//! (`cli/src/cmd/launch.rs`); nothing here spawns a process.
//!
//! ```
//! use v2xpnp_ros::launch::{self, LaunchOptions};
//!
//! let dir = tempfile::tempdir()?;
//! let file = dir.path().join("demo.launch.yaml");
//! std::fs::write(&file, r#"
//! launch:
//! - arg: {name: agent, default: cav1}
//! - node:
//!     pkg: v2xpnp
//!     exec: agent_node
//!     name: agent_node
//!     namespace: $(var agent)
//!     param:
//!     - {name: agent_id, value: $(var agent)}
//!     - {name: step_hz, value: 2.0}
//! "#)?;
//! let mut opts = LaunchOptions::from_env();
//! opts.args.push(("agent".into(), "cav2".into()));
//! let desc = launch::load(&file, &opts)?;
//! let p = &desc.processes[0];
//! assert_eq!(p.label, "cav2/agent_node");
//! assert!(p.program.ends_with("agent_node"));
//! assert_eq!(
//!     p.args,
//!     ["--ros-args", "-r", "__node:=agent_node", "-r", "__ns:=/cav2",
//!      "-p", "agent_id:=cav2", "-p", "step_hz:=2.0"]
//! );
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # What is supported
//!
//! The file is `launch:` and a list of actions, each `- action: {attributes}`:
//! - `arg` (`name`, `default`, `description`, `choice: [{value: ...}]`): a launch
//!   argument; `name:=value` on the command line or an `include`'s `arg` sets it, else
//!   the default; without either it is an error.
//! - `let` (`name`, `value`): sets a variable.
//! - `node` (`pkg`, `exec`, `name`, `namespace`, `param`, `remap`, `args`, `ros_args`,
//!   `exec_name`, `env`, `cwd`, `output`, `launch-prefix`, `respawn`, `respawn_delay`,
//!   `respawn_max_retries`, `on_exit`, `sigterm_timeout`, `sigkill_timeout`,
//!   `emulate_tty`): a ROS node. `param` entries are `{name, value}` (the value typed
//!   as YAML after substitution; nested `param:` lists give dotted names) or
//!   `{from: FILE}`; `remap` entries are `{from, to}`. The command line is `exec args
//!   --ros-args -r __node:=NAME -r __ns:=NS -p ... --params-file ... -r from:=to
//!   ros_args`, as launch_ros builds it (values given as `-p name:=value` instead of
//!   a temporary parameter file).
//! - `executable` (`cmd`, `name`, `cwd`, `shell`, `env`, `output` and the exit and
//!   respawn attributes of `node`): any command, split as `shlex` does.
//! - `include` (`file`, `arg: [{name, value}]`): another YAML launch file. As in ROS 2
//!   it runs in the includer's scope (wrap it in a `group` to scope it).
//! - `group` (a list of actions, or `{scoped, forwarding, keep, children}`) with
//!   `push-ros-namespace` / `push_ros_namespace` (`namespace`), `set_parameter`
//!   (`name`, `value`), `set_remap` (`from`, `to`), `set_env` (`name`, `value`) and
//!   `unset_env` (`name`) inside; a scoped group (the default) keeps all of these and
//!   its variables to itself.
//! - `timer` (`period`, `children`): the processes inside start `period` seconds after
//!   launch.
//! - `if` / `unless` on every action (`true`, `false`, `1`, `0`, any case).
//! - Exit policy: `on_exit: shutdown` (ROS 2's spelling) or `required: true` (our
//!   extension, ROS 1's spelling): when the process exits, everything stops.
//!
//! Substitutions: `$(var NAME)`, `$(env NAME [DEFAULT])`, `$(optenv NAME [DEFAULT])`,
//! `$(find-pkg-share PKG)`, `$(find-pkg-prefix PKG)`, `$(dirname)`, `$(filename)`,
//! `$(anon NAME)`, `$(not X)`, `$(and A B)`, `$(or A B)`, `$(equals A B)`,
//! `$(not-equals A B)` and `$(eval EXPR)` for a small subset of Python (literals,
//! comparisons, `and`/`or`/`not`, arithmetic). Arguments may be quoted and nest.
//!
//! Packages: `v2xpnp` and `v2xpnp_ros` are this repository. `$(find-pkg-share
//! v2xpnp)` is [`LaunchOptions::share_dir`]: `$V2XPNP_SHARE_DIR`, else an installed
//! `PREFIX/share/v2xpnp` next to the executable's `PREFIX/bin`, else the source tree
//! the executable was built in (`target/release/../..`). Its executables
//! ([`PACKAGE_EXECUTABLES`]) are looked up in [`LaunchOptions::bin_dirs`]:
//! `$V2XPNP_BIN_DIR`, then the directory of the running executable (`target/release`).
//! Other packages are looked up in `$AMENT_PREFIX_PATH` (`share/PKG`, `lib/PKG/EXEC`).
//!
//! Rejected, with the file, line and key: unknown actions, unknown attributes,
//! unknown substitutions (`$(command)`, `$(find-exec)`, ...), `.py` and `.xml`
//! includes, undeclared command-line arguments, bad names, values and namespaces.
//! Relative `include` files and `param: from:` files are taken relative to the
//! directory of the file that names them.

mod eval;
mod interp;
mod subst;

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};

use crate::params::ParamValue;

/// The packages that are this repository.
pub const PACKAGES: &[&str] = &["v2xpnp", "v2xpnp_ros"];

/// The executables of our package (looked up in [`LaunchOptions::bin_dirs`]).
pub const PACKAGE_EXECUTABLES: &[&str] = &["agent_node", "fusion_node", "map_node", "v2xpnp"];

/// Errors of reading and resolving a launch file.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// A launch file could not be read.
    #[error("cannot read launch file {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A launch file is not YAML.
    #[error("{}: {source}", path.display())]
    Yaml {
        /// The file.
        path: PathBuf,
        /// The parser's error, with line and column.
        #[source]
        source: serde_norway::Error,
    },
    /// Something in a launch file is wrong or unsupported.
    #[error("{}{}: at `{key}`: {reason}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
    Entity {
        /// The file.
        path: PathBuf,
        /// The line (of the first occurrence of the offending text), when found.
        line: Option<usize>,
        /// Where in the file (`launch[2].node.param[0].value`).
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// A command-line launch argument that is malformed or not declared.
    #[error("launch argument `{arg}`: {reason}")]
    Arg {
        /// The argument.
        arg: String,
        /// What is wrong.
        reason: String,
    },
}

/// How [`load`] resolves packages, executables, arguments and the environment.
#[derive(Debug, Clone, PartialEq)]
pub struct LaunchOptions {
    /// Launch arguments from the command line (`name:=value`), in order.
    pub args: Vec<(String, String)>,
    /// Where our executables are looked up, in order.
    pub bin_dirs: Vec<PathBuf>,
    /// What `$(find-pkg-share v2xpnp)` gives.
    pub share_dir: PathBuf,
    /// The environment `$(env)` reads (and the processes inherit).
    pub env: BTreeMap<String, String>,
}

impl LaunchOptions {
    /// Options for this process: its environment, `$V2XPNP_BIN_DIR` and the running
    /// executable's directory (and its parent, for test binaries in `deps/`), and the
    /// share directory described in the [module docs](self); no arguments.
    pub fn from_env() -> Self {
        let env: BTreeMap<String, String> = std::env::vars().collect();
        let exe_dir = std::env::current_exe()
            .ok()
            .and_then(|p| p.parent().map(Path::to_path_buf));
        let mut bin_dirs = Vec::new();
        if let Some(dir) = env.get("V2XPNP_BIN_DIR").filter(|d| !d.is_empty()) {
            bin_dirs.push(PathBuf::from(dir));
        }
        if let Some(dir) = &exe_dir {
            bin_dirs.push(dir.clone());
            if dir.file_name().is_some_and(|n| n == "deps") {
                if let Some(parent) = dir.parent() {
                    bin_dirs.push(parent.to_path_buf());
                }
            }
        }
        let share_dir = default_share_dir(&env, exe_dir.as_deref());
        LaunchOptions {
            args: Vec::new(),
            bin_dirs,
            share_dir,
            env,
        }
    }

    /// Parses `name:=value` launch arguments.
    ///
    /// # Errors
    ///
    /// [`LaunchError::Arg`] for an argument without `:=` or with an empty name.
    pub fn parse_args<I, S>(args: I) -> Result<Vec<(String, String)>, LaunchError>
    where
        I: IntoIterator<Item = S>,
        S: AsRef<str>,
    {
        args.into_iter()
            .map(|a| {
                let a = a.as_ref();
                match a.split_once(":=") {
                    Some((n, v)) if !n.is_empty() => Ok((n.to_owned(), v.to_owned())),
                    _ => Err(LaunchError::Arg {
                        arg: a.to_owned(),
                        reason: "expected `name:=value`".into(),
                    }),
                }
            })
            .collect()
    }
}

fn default_share_dir(env: &BTreeMap<String, String>, exe_dir: Option<&Path>) -> PathBuf {
    crate::share::share_dir_from(env, exe_dir)
}

/// A resolved launch file: its arguments and the processes to start, in order.
#[derive(Debug, Clone, PartialEq)]
pub struct LaunchDescription {
    /// The launch file.
    pub file: PathBuf,
    /// Every launch argument declared (included files too), with the value used.
    pub args: Vec<ArgInfo>,
    /// The processes, in launch-file order.
    pub processes: Vec<ProcessSpec>,
}

/// A declared launch argument.
#[derive(Debug, Clone, PartialEq)]
pub struct ArgInfo {
    /// Its name.
    pub name: String,
    /// Its default, if any.
    pub default: Option<String>,
    /// Its description.
    pub description: Option<String>,
    /// The allowed values (`choice`), if restricted.
    pub choices: Vec<String>,
    /// The value it had when declared.
    pub value: String,
    /// The file that declares it.
    pub file: PathBuf,
}

/// Where a process's output goes (`output:`). `v2xpnp launch` prints every line to
/// the screen, prefixed with the process label, whatever this says.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Output {
    /// `screen`.
    #[default]
    Screen,
    /// `log`.
    Log,
    /// `both`.
    Both,
    /// `own_log`.
    OwnLog,
}

/// What a `node` action says about the ROS node.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeInfo {
    /// The package (`v2xpnp`).
    pub pkg: String,
    /// The executable (`agent_node`).
    pub exec: String,
    /// The node name passed as `__node:=`, if any.
    pub name: Option<String>,
    /// The absolute namespace passed as `__ns:=`, if any.
    pub namespace: Option<String>,
    /// The parameters passed, in order (global `set_parameter` ones first).
    pub params: Vec<ParamArg>,
    /// The remaps passed, in order (global `set_remap` ones first).
    pub remaps: Vec<(String, String)>,
}

impl NodeInfo {
    /// The fully qualified node name, when the launch file gives the name.
    pub fn fqn(&self) -> Option<String> {
        let name = self.name.as_deref()?;
        Some(match self.namespace.as_deref() {
            None | Some("/") => format!("/{name}"),
            Some(ns) => format!("{ns}/{name}"),
        })
    }
}

/// One parameter source passed to a node.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamArg {
    /// `-p name:=value`.
    Value {
        /// The (dotted) name.
        name: String,
        /// The value.
        value: ParamValue,
    },
    /// `--params-file FILE`.
    File(PathBuf),
}

/// One process to start.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcessSpec {
    /// The label its output lines are prefixed with (`cav1/agent_node`), unique.
    pub label: String,
    /// What the `node` action said, for nodes.
    pub node: Option<NodeInfo>,
    /// The program.
    pub program: PathBuf,
    /// Whether [`Self::program`] was found (an executable not built yet is `false`).
    pub program_found: bool,
    /// Its arguments (not the program).
    pub args: Vec<String>,
    /// Environment changes over the launcher's: `Some(value)` sets, `None` removes.
    pub env: BTreeMap<String, Option<String>>,
    /// Its working directory, if not the launcher's.
    pub cwd: Option<PathBuf>,
    /// `output:`.
    pub output: Output,
    /// `on_exit: shutdown` or `required: true`: when it exits, everything stops (and
    /// the launch fails if it failed).
    pub required: bool,
    /// Restart it when it exits (`respawn`).
    pub respawn: bool,
    /// Seconds to wait before restarting (`respawn_delay`).
    pub respawn_delay_secs: f64,
    /// How often to restart; negative: without limit (`respawn_max_retries`).
    pub respawn_max_retries: i64,
    /// Seconds between SIGINT and SIGTERM on shutdown (`sigterm_timeout`, 5).
    pub sigterm_timeout_secs: f64,
    /// Seconds between SIGTERM and SIGKILL on shutdown (`sigkill_timeout`, 5).
    pub sigkill_timeout_secs: f64,
    /// Seconds after launch to start it (a `timer` around it), 0 for at once.
    pub start_delay_secs: f64,
}

impl ProcessSpec {
    /// The command line, quoted for a POSIX shell.
    pub fn command_line(&self) -> String {
        std::iter::once(self.program.to_string_lossy().into_owned())
            .chain(self.args.iter().cloned())
            .map(|a| subst::shell_quote(&a))
            .collect::<Vec<_>>()
            .join(" ")
    }
}

impl fmt::Display for LaunchDescription {
    /// The dry-run listing: arguments, then each process with its command line,
    /// environment and policies.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "launch file: {}", self.file.display())?;
        if !self.args.is_empty() {
            writeln!(f, "arguments:")?;
            for a in &self.args {
                write!(f, "  {}:={}", a.name, subst::shell_quote(&a.value))?;
                if let Some(d) = &a.description {
                    write!(f, "    # {d}")?;
                }
                writeln!(f)?;
            }
        }
        writeln!(f, "processes ({}):", self.processes.len())?;
        for p in &self.processes {
            writeln!(f, "[{}]", p.label)?;
            writeln!(f, "  cmd: {}", p.command_line())?;
            if !p.program_found {
                writeln!(
                    f,
                    "  note: {} not found (not built yet?)",
                    p.program.display()
                )?;
            }
            for (k, v) in &p.env {
                match v {
                    Some(v) => writeln!(f, "  env: {k}={}", subst::shell_quote(v))?,
                    None => writeln!(f, "  env: unset {k}")?,
                }
            }
            if let Some(cwd) = &p.cwd {
                writeln!(f, "  cwd: {}", cwd.display())?;
            }
            let mut policy = Vec::new();
            if p.start_delay_secs > 0.0 {
                policy.push(format!("starts after {} s", p.start_delay_secs));
            }
            if p.required {
                policy.push("required (on_exit: shutdown)".to_owned());
            }
            if p.respawn {
                let retries = if p.respawn_max_retries < 0 {
                    "unlimited".to_owned()
                } else {
                    format!("at most {}", p.respawn_max_retries)
                };
                policy.push(format!(
                    "respawn after {} s, {retries}",
                    p.respawn_delay_secs
                ));
            }
            if !policy.is_empty() {
                writeln!(f, "  policy: {}", policy.join(", "))?;
            }
        }
        Ok(())
    }
}

/// Reads the launch file `path` and resolves it with `opts`.
///
/// # Errors
///
/// [`LaunchError`] naming the file (and line and key) for anything unreadable, wrong
/// or unsupported, and for command-line arguments no file declares.
pub fn load(path: &Path, opts: &LaunchOptions) -> Result<LaunchDescription, LaunchError> {
    interp::load(path, opts)
}

/// Parses and resolves launch-file text as if it were the file `path` (tests, tools).
///
/// # Errors
///
/// As [`load`].
pub fn load_str(
    text: &str,
    path: &Path,
    opts: &LaunchOptions,
) -> Result<LaunchDescription, LaunchError> {
    interp::load_str(text, path, opts)
}

/// `$(find-pkg-share pkg)`: our share directory for [`PACKAGES`], else
/// `PREFIX/share/pkg` of the first `$AMENT_PREFIX_PATH` prefix that has it.
///
/// # Errors
///
/// The reason, for a package that is nowhere.
pub fn find_pkg_share(pkg: &str, opts: &LaunchOptions) -> Result<PathBuf, String> {
    if PACKAGES.contains(&pkg) {
        return Ok(opts.share_dir.clone());
    }
    ament_prefixes(opts)
        .map(|p| p.join("share").join(pkg))
        .find(|p| p.is_dir())
        .ok_or_else(|| not_found(pkg))
}

/// `$(find-pkg-prefix pkg)`: for [`PACKAGES`] the install prefix (`PREFIX` of
/// `PREFIX/share/v2xpnp`), or the source tree itself; else the `$AMENT_PREFIX_PATH`
/// prefix holding `share/pkg`.
///
/// # Errors
///
/// The reason, for a package that is nowhere.
pub fn find_pkg_prefix(pkg: &str, opts: &LaunchOptions) -> Result<PathBuf, String> {
    if PACKAGES.contains(&pkg) {
        let share = &opts.share_dir;
        let installed = share.file_name().is_some_and(|n| n == "v2xpnp")
            && share
                .parent()
                .is_some_and(|p| p.file_name().is_some_and(|n| n == "share"));
        return Ok(match share.parent().and_then(Path::parent) {
            Some(prefix) if installed => prefix.to_path_buf(),
            _ => share.clone(),
        });
    }
    ament_prefixes(opts)
        .find(|p| p.join("share").join(pkg).is_dir())
        .ok_or_else(|| not_found(pkg))
}

fn not_found(pkg: &str) -> String {
    format!(
        "package `{pkg}` not found (ours are {}; others are looked up in $AMENT_PREFIX_PATH)",
        PACKAGES.join(", ")
    )
}

fn ament_prefixes(opts: &LaunchOptions) -> impl Iterator<Item = PathBuf> + '_ {
    opts.env
        .get("AMENT_PREFIX_PATH")
        .map(String::as_str)
        .unwrap_or("")
        .split(':')
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
}

/// The program of a `node` action: for our packages the first of
/// [`LaunchOptions::bin_dirs`] that holds `exec` (or, for a known executable not built
/// yet, where it would be, with `false`); for other packages `PREFIX/lib/pkg/exec`.
///
/// # Errors
///
/// The reason, for an executable that is not ours and not found.
pub fn find_node_executable(
    pkg: &str,
    exec: &str,
    opts: &LaunchOptions,
) -> Result<(PathBuf, bool), String> {
    if exec.is_empty() || exec.contains('/') {
        return Err(format!("`exec` must be an executable name, got `{exec}`"));
    }
    if PACKAGES.contains(&pkg) {
        if let Some(found) = opts
            .bin_dirs
            .iter()
            .map(|d| d.join(exec))
            .find(|p| is_executable(p))
        {
            return Ok((found, true));
        }
        if PACKAGE_EXECUTABLES.contains(&exec) {
            let first = opts
                .bin_dirs
                .first()
                .map(|d| d.join(exec))
                .unwrap_or_else(|| PathBuf::from(exec));
            return Ok((first, false));
        }
        return Err(format!(
            "package `{pkg}` has no executable `{exec}` (it has {}; searched {})",
            PACKAGE_EXECUTABLES.join(", "),
            dirs_text(&opts.bin_dirs)
        ));
    }
    let mut searched = Vec::new();
    for prefix in ament_prefixes(opts) {
        let p = prefix.join("lib").join(pkg).join(exec);
        if is_executable(&p) {
            return Ok((p, true));
        }
        searched.push(prefix);
    }
    Err(format!(
        "executable `{exec}` of package `{pkg}` not found (searched $AMENT_PREFIX_PATH: {})",
        dirs_text(&searched)
    ))
}

/// The program of an `executable` action's first word: a path stays as it is; a bare
/// name is looked up in [`LaunchOptions::bin_dirs`], then in `$PATH`.
pub fn find_command(cmd: &str, opts: &LaunchOptions) -> (PathBuf, bool) {
    if cmd.contains('/') {
        let p = PathBuf::from(cmd);
        let found = is_executable(&p);
        return (p, found);
    }
    let path = opts.env.get("PATH").map(String::as_str).unwrap_or("");
    opts.bin_dirs
        .iter()
        .cloned()
        .chain(path.split(':').filter(|p| !p.is_empty()).map(PathBuf::from))
        .map(|d| d.join(cmd))
        .find(|p| is_executable(p))
        .map(|p| (p, true))
        .unwrap_or_else(|| match opts.bin_dirs.first() {
            // One of ours, not built yet: where it will be.
            Some(dir) if PACKAGE_EXECUTABLES.contains(&cmd) => (dir.join(cmd), false),
            _ => (PathBuf::from(cmd), false),
        })
}

fn dirs_text(dirs: &[PathBuf]) -> String {
    if dirs.is_empty() {
        return "nothing".into();
    }
    dirs.iter()
        .map(|d| d.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

fn is_executable(p: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}
