//! `v2xpnp launch FILE.launch.yaml [name:=value ...] [--dry-run] [--show-args]`: starts
//! the processes of a ROS 2 YAML launch file ([`v2xpnp_ros::launch`]) and supervises
//! them, as `ros2 launch` does.
//!
//! - Every line a process writes (stdout and stderr) is printed as `[label] line`
//!   (the label coloured when stdout is a terminal); the launcher's own lines are
//!   `[launch] ...`, among them `[launch] LABEL: started [pid N]`.
//! - Shutdown: on Ctrl-C (SIGINT), SIGTERM or SIGHUP, when a required process exits
//!   (`on_exit: shutdown` or `required: true`), or when a process cannot be started,
//!   every running process gets SIGINT, then SIGTERM after its `sigterm_timeout`, then
//!   SIGKILL after its `sigkill_timeout` (5 s each by default). A second Ctrl-C skips
//!   to the next signal at once. Each process runs in its own process group and the
//!   signals go to the group, so what a process started (`sh -c '...'`) stops too;
//!   when a process exits, whatever is left in its group is killed.
//! - `respawn: true` restarts a process `respawn_delay` seconds after it exits, at most
//!   `respawn_max_retries` times (negative: without limit), until shutdown.
//! - The launch ends when every process has exited. It fails (non-zero exit) when a
//!   required process exited with a failure or could not be started; a Ctrl-C
//!   shutdown is a success.
//! - `--dry-run` prints the resolved processes (command lines, environment, policies)
//!   and starts nothing; `--show-args` lists the declared launch arguments.
//!
//! If the launcher itself is killed with SIGKILL, its children are not stopped (as with
//! `ros2 launch`).

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, IsTerminal, Read, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::PathBuf;
use std::process::{Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};
use clap::{Args, ValueEnum};
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use v2xpnp_ros::launch::{self, LaunchDescription, LaunchOptions, ProcessSpec};

/// When to colour the `[label]` prefixes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ColorChoice {
    /// When stdout is a terminal.
    Auto,
    /// Always.
    Always,
    /// Never.
    Never,
}

/// `v2xpnp launch`.
#[derive(Debug, Args)]
pub struct LaunchArgs {
    /// The launch file, in the ROS 2 launch YAML format (`launch_yaml/vc.launch.yaml`).
    pub file: PathBuf,
    /// Launch arguments, `name:=value` (`bag:=bags/x.mcap transport:=dds`).
    pub args: Vec<String>,
    /// Print the resolved processes and exit without starting anything.
    #[arg(long)]
    pub dry_run: bool,
    /// Print the launch arguments the file declares and exit.
    #[arg(long)]
    pub show_args: bool,
    /// Colour the process labels.
    #[arg(long, value_enum, default_value_t = ColorChoice::Auto)]
    pub color: ColorChoice,
}

/// Runs `v2xpnp launch`.
///
/// # Errors
///
/// A launch file that does not resolve, a process that cannot be started, a required
/// process that failed, or output that cannot be written.
pub fn run(args: LaunchArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let mut opts = LaunchOptions::from_env();
    opts.args = LaunchOptions::parse_args(&args.args)?;
    let desc = launch::load(&args.file, &opts)?;
    if args.show_args {
        return show_args(&desc, out);
    }
    if args.dry_run {
        write!(out, "{desc}")?;
        return Ok(());
    }
    let color = match args.color {
        ColorChoice::Auto => std::io::stdout().is_terminal(),
        ColorChoice::Always => true,
        ColorChoice::Never => false,
    };
    supervise(desc, color, out)
}

fn show_args(desc: &LaunchDescription, out: &mut dyn Write) -> anyhow::Result<()> {
    writeln!(
        out,
        "Arguments of {} (pass as name:=value):",
        desc.file.display()
    )?;
    for a in &desc.args {
        writeln!(out, "\n    '{}':", a.name)?;
        writeln!(
            out,
            "        {}",
            a.description.as_deref().unwrap_or("no description given")
        )?;
        if !a.choices.is_empty() {
            writeln!(out, "        Valid choices are: {}", a.choices.join(", "))?;
        }
        match &a.default {
            Some(d) => writeln!(out, "        (default: '{d}')")?,
            None => writeln!(out, "        (required)")?,
        }
    }
    Ok(())
}

/// Colours for the labels, in order (ANSI).
const PALETTE: [&str; 10] = ["36", "32", "33", "35", "34", "96", "92", "93", "95", "94"];

/// What the reader threads report.
#[derive(Debug)]
enum Event {
    Line { idx: usize, text: String },
    Eof,
}

#[derive(Debug)]
enum Stage {
    Int,
    Term,
    Kill,
}

#[derive(Debug)]
enum State {
    /// Not started yet, or waiting to be respawned.
    Pending {
        at: Instant,
    },
    Running {
        child: std::process::Child,
        pid: i32,
        /// The shutdown signal sent last and when to send the next.
        stop: Option<(Stage, Instant)>,
    },
    Done,
}

#[derive(Debug)]
struct Proc {
    spec: ProcessSpec,
    state: State,
    respawns: i64,
}

/// SIGINT, SIGTERM and SIGHUP, caught (signal-hook) and read without blocking. Caught
/// rather than blocked or ignored: a child's exec resets caught signals to their
/// default, so the children stop on these signals even when the launcher itself was
/// started with SIGINT ignored (a background job of a non-interactive shell). When the
/// launch is over, the signals act as by default again (terminate).
struct Signals {
    iter: signal_hook::iterator::Signals,
    default_again: Arc<AtomicBool>,
}

impl Signals {
    fn new() -> anyhow::Result<Self> {
        use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
        let signals = [SIGINT, SIGTERM, SIGHUP];
        let default_again = Arc::new(AtomicBool::new(false));
        for s in signals {
            signal_hook::flag::register_conditional_default(s, Arc::clone(&default_again))
                .context("installing the signal handlers")?;
        }
        let iter = signal_hook::iterator::Signals::new(signals)
            .context("installing the SIGINT/SIGTERM/SIGHUP handlers")?;
        Ok(Signals {
            iter,
            default_again,
        })
    }

    fn poll(&mut self) -> Vec<Signal> {
        self.iter
            .pending()
            .filter_map(|s| Signal::try_from(s).ok())
            .collect()
    }
}

impl Drop for Signals {
    fn drop(&mut self) {
        self.iter.handle().close();
        self.default_again.store(true, Ordering::SeqCst);
    }
}

fn secs(s: f64) -> Duration {
    Duration::try_from_secs_f64(s).unwrap_or(Duration::from_secs(5))
}

fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(0), _) => "finished cleanly".into(),
        (Some(c), _) => format!("exited with code {c}"),
        (None, Some(s)) => match Signal::try_from(s) {
            Ok(sig) => format!("was killed by {sig}"),
            Err(_) => format!("was killed by signal {s}"),
        },
        (None, None) => "exited".into(),
    }
}

/// The supervisor's output: labelled lines, the first write error kept (and the
/// processes still stopped) rather than returned at once.
struct Printer<'o> {
    out: &'o mut dyn Write,
    color: bool,
    error: Option<std::io::Error>,
}

impl Printer<'_> {
    fn line(&mut self, label: &str, color: &str, text: &str) {
        if self.error.is_some() {
            return;
        }
        let r = if self.color {
            writeln!(self.out, "\x1b[1;{color}m[{label}]\x1b[0m {text}")
        } else {
            writeln!(self.out, "[{label}] {text}")
        };
        if let Err(e) = r.and_then(|()| self.out.flush()) {
            self.error = Some(e);
        }
    }

    fn launch(&mut self, text: &str) {
        self.line("launch", "1", text);
    }
}

fn supervise(desc: LaunchDescription, color: bool, out: &mut dyn Write) -> anyhow::Result<()> {
    let mut signals = Signals::new()?;
    let start = Instant::now();
    let mut procs: Vec<Proc> = desc
        .processes
        .into_iter()
        .map(|spec| Proc {
            state: State::Pending {
                at: start + secs(spec.start_delay_secs),
            },
            spec,
            respawns: 0,
        })
        .collect();
    let colors: Vec<&str> = (0..procs.len())
        .map(|i| PALETTE[i % PALETTE.len()])
        .collect();
    let mut printer = Printer {
        out,
        color,
        error: None,
    };
    let (tx, rx) = mpsc::channel::<Event>();
    let mut readers = 0usize;
    let mut shutdown: Option<String> = None;
    let mut failure: Option<String> = None;

    if procs.is_empty() {
        printer.launch("no processes to start");
    }
    loop {
        drain(
            &rx,
            &procs,
            &colors,
            &mut printer,
            &mut readers,
            Duration::from_millis(20),
        );
        if printer.error.is_some() && shutdown.is_none() {
            shutdown = Some("output cannot be written".into());
            begin_shutdown(&mut procs, &mut printer);
        }

        for sig in signals.poll() {
            if shutdown.is_none() {
                printer.launch(&format!("{sig} received: stopping every process"));
                shutdown = Some(sig.to_string());
                begin_shutdown(&mut procs, &mut printer);
            } else {
                printer.launch(&format!("{sig} received again: escalating"));
                escalate(&mut procs, &mut printer);
            }
        }

        let now = Instant::now();
        let mut cannot_start = false;
        for (idx, p) in procs.iter_mut().enumerate() {
            if let State::Pending { at } = p.state {
                if shutdown.is_some() {
                    p.state = State::Done;
                } else if now >= at {
                    match spawn(idx, &p.spec, &tx) {
                        Ok((child, pid, n)) => {
                            readers += n;
                            printer.launch(&format!("{}: started [pid {pid}]", p.spec.label));
                            p.state = State::Running {
                                child,
                                pid,
                                stop: None,
                            };
                        }
                        Err(e) => {
                            let msg = format!(
                                "{}: cannot start {}: {e:#}",
                                p.spec.label,
                                p.spec.program.display()
                            );
                            printer.launch(&msg);
                            p.state = State::Done;
                            failure.get_or_insert(msg.clone());
                            shutdown = Some(msg);
                            cannot_start = true;
                            break;
                        }
                    }
                }
            }
        }

        if cannot_start {
            printer.launch("stopping every process");
            begin_shutdown(&mut procs, &mut printer);
        }

        let now = Instant::now();
        let mut required_exit: Option<usize> = None;
        for (idx, p) in procs.iter_mut().enumerate() {
            let State::Running { child, pid, stop } = &mut p.state else {
                continue;
            };
            let pid = *pid;
            match child.try_wait() {
                Ok(Some(status)) => {
                    // Whatever the process left in its group goes with it.
                    let _ = kill(Pid::from_raw(-pid), Signal::SIGKILL);
                    printer.launch(&format!(
                        "{}: {} [pid {pid}]",
                        p.spec.label,
                        describe(status)
                    ));
                    p.state = State::Done;
                    if shutdown.is_some() {
                        continue;
                    }
                    if p.spec.required {
                        if !status.success() {
                            failure.get_or_insert(format!(
                                "required process `{}` {}",
                                p.spec.label,
                                describe(status)
                            ));
                        }
                        required_exit = Some(idx);
                    } else if p.spec.respawn
                        && (p.spec.respawn_max_retries < 0
                            || p.respawns < p.spec.respawn_max_retries)
                    {
                        p.respawns += 1;
                        printer.launch(&format!(
                            "{}: respawning in {} s",
                            p.spec.label, p.spec.respawn_delay_secs
                        ));
                        p.state = State::Pending {
                            at: now + secs(p.spec.respawn_delay_secs),
                        };
                    }
                }
                Ok(None) => {
                    if let Some((stage, at)) = stop {
                        if now >= *at {
                            next_signal(&p.spec, pid, stage, at, &mut printer);
                        }
                    }
                }
                Err(e) => {
                    printer.launch(&format!(
                        "{}: cannot wait for [pid {pid}]: {e}",
                        p.spec.label
                    ));
                    let _ = kill(Pid::from_raw(-pid), Signal::SIGKILL);
                    let _ = child.wait();
                    p.state = State::Done;
                }
            }
        }
        if let Some(idx) = required_exit {
            let label = procs[idx].spec.label.clone();
            printer.launch(&format!(
                "required process {label} exited: stopping every process"
            ));
            shutdown = Some(format!("{label} exited"));
            begin_shutdown(&mut procs, &mut printer);
        }

        if procs.iter().all(|p| matches!(p.state, State::Done)) {
            break;
        }
    }

    // The last lines: until every reader has seen the end of its pipe (or a grace
    // period, should something still hold a pipe open).
    let deadline = Instant::now() + Duration::from_secs(2);
    while readers > 0 && Instant::now() < deadline {
        drain(
            &rx,
            &procs,
            &colors,
            &mut printer,
            &mut readers,
            Duration::from_millis(20),
        );
    }
    if shutdown.is_none() {
        printer.launch("every process has exited");
    }
    drop(signals);
    if let Some(e) = printer.error {
        return Err(e).context("writing the launch output");
    }
    if let Some(f) = failure {
        bail!("{f}");
    }
    Ok(())
}

/// Prints what the readers sent, waiting up to `wait` for the first event.
fn drain(
    rx: &Receiver<Event>,
    procs: &[Proc],
    colors: &[&str],
    printer: &mut Printer<'_>,
    readers: &mut usize,
    wait: Duration,
) {
    let mut next = rx.recv_timeout(wait);
    loop {
        match next {
            Ok(Event::Line { idx, text }) => {
                let label = procs.get(idx).map(|p| p.spec.label.as_str()).unwrap_or("?");
                printer.line(label, colors.get(idx).copied().unwrap_or("0"), &text);
            }
            Ok(Event::Eof) => *readers = readers.saturating_sub(1),
            Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => return,
        }
        next = rx.try_recv().map_err(|_| RecvTimeoutError::Timeout);
    }
}

fn spawn(
    idx: usize,
    spec: &ProcessSpec,
    tx: &Sender<Event>,
) -> anyhow::Result<(std::process::Child, i32, usize)> {
    let mut cmd = Command::new(&spec.program);
    cmd.args(&spec.args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0);
    for (k, v) in &spec.env {
        match v {
            Some(v) => cmd.env(k, v),
            None => cmd.env_remove(k),
        };
    }
    if let Some(cwd) = &spec.cwd {
        cmd.current_dir(cwd);
    }
    let mut child = cmd.spawn().with_context(|| {
        if spec.program_found {
            String::new()
        } else {
            "not found (not built yet? `cargo build --release`)".to_owned()
        }
    })?;
    let pid = i32::try_from(child.id()).context("pid out of range")?;
    let mut n = 0;
    if let Some(s) = child.stdout.take() {
        read_lines(idx, s, tx.clone());
        n += 1;
    }
    if let Some(s) = child.stderr.take() {
        read_lines(idx, s, tx.clone());
        n += 1;
    }
    Ok((child, pid, n))
}

fn read_lines(idx: usize, stream: impl Read + Send + 'static, tx: Sender<Event>) {
    std::thread::spawn(move || {
        let mut reader = BufReader::new(stream);
        let mut buf = Vec::new();
        loop {
            buf.clear();
            match reader.read_until(b'\n', &mut buf) {
                Ok(0) | Err(_) => break,
                Ok(_) => {
                    while matches!(buf.last(), Some(b'\n' | b'\r')) {
                        buf.pop();
                    }
                    let text = String::from_utf8_lossy(&buf).into_owned();
                    if tx.send(Event::Line { idx, text }).is_err() {
                        return;
                    }
                }
            }
        }
        let _ = tx.send(Event::Eof);
    });
}

fn signal_group(pid: i32, sig: Signal) {
    // ESRCH: the group is gone already.
    let _ = kill(Pid::from_raw(-pid), sig);
}

/// SIGINT to every running process, SIGTERM after its `sigterm_timeout`.
fn begin_shutdown(procs: &mut [Proc], printer: &mut Printer<'_>) {
    let now = Instant::now();
    for p in procs.iter_mut() {
        match &mut p.state {
            State::Pending { .. } => p.state = State::Done,
            State::Running { pid, stop, .. } if stop.is_none() => {
                signal_group(*pid, Signal::SIGINT);
                printer.launch(&format!("{}: sending SIGINT [pid {pid}]", p.spec.label));
                *stop = Some((Stage::Int, now + secs(p.spec.sigterm_timeout_secs)));
            }
            _ => {}
        }
    }
}

/// Sends the next signal now to every process being stopped (a second Ctrl-C).
fn escalate(procs: &mut [Proc], printer: &mut Printer<'_>) {
    let now = Instant::now();
    for p in procs.iter_mut() {
        if let State::Running {
            pid,
            stop: Some((stage, at)),
            ..
        } = &mut p.state
        {
            *at = now;
            let pid = *pid;
            next_signal(&p.spec, pid, stage, at, printer);
        }
    }
}

fn next_signal(
    spec: &ProcessSpec,
    pid: i32,
    stage: &mut Stage,
    at: &mut Instant,
    printer: &mut Printer<'_>,
) {
    let now = Instant::now();
    match stage {
        Stage::Int => {
            printer.launch(&format!(
                "{}: still running {} s after SIGINT: sending SIGTERM [pid {pid}]",
                spec.label, spec.sigterm_timeout_secs
            ));
            signal_group(pid, Signal::SIGTERM);
            *stage = Stage::Term;
            *at = now + secs(spec.sigkill_timeout_secs);
        }
        Stage::Term => {
            printer.launch(&format!("{}: sending SIGKILL [pid {pid}]", spec.label));
            signal_group(pid, Signal::SIGKILL);
            *stage = Stage::Kill;
            *at = now + Duration::from_secs(3600);
        }
        Stage::Kill => {}
    }
}

/// Labels and pids of a supervisor's output (`[launch] LABEL: started [pid N]`), for
/// tests and tools that watch a launch.
pub fn started_pids(output: &str) -> BTreeMap<String, Vec<i32>> {
    let mut map: BTreeMap<String, Vec<i32>> = BTreeMap::new();
    for line in output.lines() {
        let Some(rest) = line.strip_prefix("[launch] ") else {
            continue;
        };
        let Some((label, tail)) = rest.split_once(": started [pid ") else {
            continue;
        };
        if let Some(pid) = tail.strip_suffix(']').and_then(|p| p.parse().ok()) {
            map.entry(label.to_owned()).or_default().push(pid);
        }
    }
    map
}
