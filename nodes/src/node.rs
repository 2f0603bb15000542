//! What both nodes share: their error type, start-up (parameters, tracing, the
//! model), the shutdown flag and the receive loop helpers.

use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use v2xpnp_models::config::ModelConfig;
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::Runtime;

use crate::params::{self, AgentType, NodeConfig};
use crate::transport::{self, TransportError, TransportKind, TypedSubscriber};

/// Why a node cannot start or go on.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// Parameters or names.
    #[error(transparent)]
    Params(#[from] params::ParamsError),
    /// The transport.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The model (configuration, weights, device).
    #[error("{context}: {source}")]
    Model {
        /// What was being done.
        context: String,
        /// The model's error.
        source: v2xpnp_models::ModelError,
    },
    /// Signal handlers.
    #[error("cannot install the SIGINT/SIGTERM handlers: {0}")]
    Signals(std::io::Error),
}

/// The `tracing` target of the nodes' per-step timing lines (debug level):
/// `RUST_LOG=info,v2xpnp_timing=debug` shows them.
pub const TIMING_TARGET: &str = "v2xpnp_timing";

/// `Result` of the nodes.
pub type Result<T, E = NodeError> = std::result::Result<T, E>;

/// The `BevFeature.agent_type` code of an agent type.
pub fn agent_type_code(t: AgentType) -> u8 {
    match t {
        AgentType::Cav => v2xpnp_models::runtime::AGENT_CAV,
        AgentType::Rsu => v2xpnp_models::runtime::AGENT_RSU,
    }
}

/// The transport kind of a node's `transport` parameter.
pub fn transport_kind(t: params::Transport) -> TransportKind {
    match t {
        params::Transport::Iceoryx2 => TransportKind::Iceoryx2,
        params::Transport::Dds => TransportKind::Dds,
    }
}

/// Sets up `tracing` for a node executable: `RUST_LOG` if set, else `info` (or the
/// `--log-level` of the command line), with the DDS log noise filtered.
pub fn init_tracing(cfg: &NodeConfig) {
    use tracing_subscriber::EnvFilter;
    let level = cfg
        .log_level()
        .and_then(|l| l.as_tracing_directive())
        .unwrap_or("info");
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        EnvFilter::new(format!("{level},{}", transport::dds::QUIET_LOG_DIRECTIVES))
    });
    use std::io::IsTerminal;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .try_init();
}

/// libtorch intra-op threads of a node when `V2XPNP_TORCH_THREADS` is unset.
///
/// One: a host runs several nodes (a launch of five on two cores), and libtorch's
/// default (one thread per core in every process) oversubscribes the cores: agent
/// inference then took about twice as long and the agents lost step clouds at
/// playback rate 1.0 (`cargo bench -p v2xpnp-tests --bench node_latency -- --torch-threads 0`,
/// numbers in `BENCHMARKS.md`).
pub const DEFAULT_TORCH_THREADS: i32 = 1;

/// The libtorch thread count `V2XPNP_TORCH_THREADS` asks for: unset or empty
/// [`DEFAULT_TORCH_THREADS`], `0` libtorch's own default (one per core), `N` N.
pub fn torch_threads_from_env() -> Option<i32> {
    match std::env::var("V2XPNP_TORCH_THREADS") {
        Err(_) => Some(DEFAULT_TORCH_THREADS),
        Ok(v) if v.trim().is_empty() => Some(DEFAULT_TORCH_THREADS),
        Ok(v) => match v.trim().parse::<i32>() {
            Ok(0) => None,
            Ok(n) if n > 0 => Some(n),
            _ => {
                tracing::warn!(
                    "V2XPNP_TORCH_THREADS={v:?} is not a thread count: using {DEFAULT_TORCH_THREADS}"
                );
                Some(DEFAULT_TORCH_THREADS)
            }
        },
    }
}

/// Loads the model of a node: `model_config` (YAML), `weights` (empty: the seeded
/// untrained weights, with a warning), `device`. libtorch's intra-op threads: see
/// [`torch_threads_from_env`] (one per node unless `V2XPNP_TORCH_THREADS` says
/// otherwise).
///
/// # Errors
///
/// [`NodeError::Model`] naming the file or the device.
pub fn load_runtime(model_config: &str, weights: &str, device: &str) -> Result<Runtime> {
    if let Some(n) = torch_threads_from_env() {
        tch::set_num_threads(n);
    }
    let model = |context: String| move |source| NodeError::Model { context, source };
    let cfg = ModelConfig::load(Path::new(model_config))
        .map_err(model(format!("model_config {model_config}")))?;
    let device =
        v2xpnp_models::device::parse_device(device).map_err(model(format!("device {device}")))?;
    let weights_path = if weights.is_empty() {
        tracing::warn!(
            "no `weights` given: running the untrained (seeded) network; detections are \
             meaningless (train with `v2xpnp train` or pass weights:=FILE)"
        );
        None
    } else {
        Some(Path::new(weights))
    };
    Runtime::load(&cfg, weights_path, device, FusionMode::Attention)
        .map_err(model(format!("weights {weights:?} for {model_config}")))
}

/// A flag set by SIGINT or SIGTERM (a second one of either exits at once).
///
/// # Errors
///
/// [`NodeError::Signals`].
pub fn shutdown_flag() -> Result<Arc<AtomicBool>> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let flag = Arc::new(AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM] {
        // The second signal exits (130), the first sets the flag.
        signal_hook::flag::register_conditional_shutdown(sig, 130, Arc::clone(&flag))
            .map_err(NodeError::Signals)?;
        signal_hook::flag::register(sig, Arc::clone(&flag)).map_err(NodeError::Signals)?;
    }
    Ok(flag)
}

/// Takes every message waiting on `sub`, handing each to `f`; a sample that does
/// not decode is dropped through `on_bad` (the subscription goes on).
pub(crate) fn drain<T: v2xpnp_msgs::RosMessage>(
    sub: &mut TypedSubscriber<T>,
    mut f: impl FnMut(transport::Received<T>),
    mut on_bad: impl FnMut(&TransportError),
) {
    loop {
        match sub.try_recv() {
            Ok(Some(m)) => f(m),
            Ok(None) => return,
            Err(e @ TransportError::Decode { .. }) => on_bad(&e),
            Err(e) => {
                on_bad(&e);
                return;
            }
        }
    }
}
