//! What both nodes share: their error type, start-up (parameters, tracing, the
//! model), the shutdown flag and the receive loop helpers.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use v2xpnp_models::config::ModelConfig;
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::Runtime;

use v2xpnp_ros::params::{self, NodeConfig, ParamsError};
use v2xpnp_vocab::AgentType;

use crate::param_services::ParameterServices;
use crate::parameters::{LiveParams, NodeParams};
use crate::rosout::{self, Rosout, RosoutLayer};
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
    /// The trust store (`trust_store`).
    #[error(transparent)]
    Trust(#[from] crate::trust::TrustError),
    /// A signing key (`signing_key`).
    #[error(transparent)]
    Key(#[from] v2xpnp_msgs::auth::AuthError),
}

/// The `tracing` target of the nodes' per-step timing lines (debug level):
/// `RUST_LOG=info,v2xpnp_timing=debug` shows them.
pub const TIMING_TARGET: &str = "v2xpnp_timing";

/// `Result` of the nodes.
pub type Result<T, E = NodeError> = std::result::Result<T, E>;

/// Checks one condition of a node's parameters.
pub(crate) fn check(
    ok: bool,
    node: &str,
    reason: impl FnOnce() -> String,
) -> Result<(), ParamsError> {
    if ok {
        Ok(())
    } else {
        Err(ParamsError::Invalid {
            node: node.to_owned(),
            reason: reason(),
        })
    }
}

/// Checks an agent's id, type and V2X-Real index.
pub(crate) fn check_agent(
    node: &str,
    id: &str,
    agent_type: AgentType,
    index: i64,
) -> Result<(), ParamsError> {
    check(!id.is_empty(), node, || {
        "`agent_id` must be set (`cav1`)".into()
    })?;
    check(
        id.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'),
        node,
        || format!("`agent_id` `{id}` may hold letters, digits and `_` only"),
    )?;
    check(agent_type.fits_index(index), node, || {
        format!(
            "`agent_index` {index} does not fit `agent_type` {agent_type} (V2X-Real: >= 0 \
             CAV, < 0 RSU)"
        )
    })
}

/// Refuses the in-process transport for a node process (it reaches no other
/// process).
pub(crate) fn check_transport(node: &str, t: TransportKind) -> Result<(), ParamsError> {
    check(t != TransportKind::Inproc, node, || {
        "`transport` must be iceoryx2 or dds".into()
    })
}

/// Sets up `tracing` for a node executable: `RUST_LOG` if set, else `info` (or the
/// `--log-level` of the command line), with the DDS log noise filtered; the lines
/// go to stderr and, once [`ros_interfaces`] starts it over DDS, to `/rosout`
/// ([`crate::rosout`]).
pub fn init_tracing(cfg: &NodeConfig) {
    use tracing_subscriber::prelude::*;
    use tracing_subscriber::EnvFilter;
    let level = cfg
        .log_level()
        .and_then(|l| l.as_tracing_directive())
        .unwrap_or("info");
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        EnvFilter::new(format!("{level},{}", transport::dds::QUIET_LOG_DIRECTIVES))
    });
    use std::io::IsTerminal;
    let terminal = tracing_subscriber::fmt::layer()
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr);
    let (rosout, queue) = RosoutLayer::new();
    let installed = tracing_subscriber::registry()
        .with(filter)
        .with(terminal)
        .with(rosout)
        .try_init();
    if installed.is_ok() {
        rosout::set_global(queue);
    }
}

/// The transport settings of the node `cfg` from the environment, its DDS node
/// named as the node (`/cav1/agent_node` in the ROS graph, the name its parameter
/// services live under).
///
/// # Errors
///
/// As [`transport::TransportOptions::from_env`].
pub fn transport_options(cfg: &NodeConfig) -> Result<transport::TransportOptions> {
    let mut options = transport::TransportOptions::from_env(cfg.name())?;
    options.dds.node_namespace = cfg.namespace().to_owned();
    Ok(options)
}

/// What a node process offers ROS 2 tools over DDS besides its topics: the
/// parameter services ([`crate::param_services`]) and `/rosout`
/// ([`crate::rosout`]). Dropping it stops both (the last log lines are flushed).
#[derive(Debug, Default)]
pub struct RosInterfaces {
    services: Option<ParameterServices>,
    rosout: Option<Rosout>,
}

impl RosInterfaces {
    /// Whether the parameter services run.
    pub fn has_parameter_services(&self) -> bool {
        self.services.is_some()
    }

    /// Whether `/rosout` is published.
    pub fn has_rosout(&self) -> bool {
        self.rosout.is_some()
    }
}

/// Starts the [`RosInterfaces`] of the node `live.fqn()` when `transport` is DDS
/// (nothing otherwise: no ROS 2 tool reaches the other transports). `/rosout`
/// needs [`init_tracing`] first.
///
/// # Errors
///
/// When a service, the `/rosout` publisher or their threads cannot be created.
pub fn ros_interfaces<T: NodeParams>(
    transport: &dyn transport::Transport,
    live: &Arc<LiveParams<T>>,
) -> Result<RosInterfaces> {
    let Some(dds) = transport.as_dds() else {
        return Ok(RosInterfaces::default());
    };
    let rosout = match rosout::global() {
        Some(queue) => Some(Rosout::start(
            queue,
            transport,
            &rosout::logger_name(live.fqn()),
        )?),
        None => None,
    };
    let services = ParameterServices::start(dds, Arc::clone(live))?;
    Ok(RosInterfaces {
        services: Some(services),
        rosout,
    })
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
/// untrained weights, with a warning), `device` (`cuda` without a GPU, or in a
/// CPU-only build, fails with the reason: never a silent fall-back to the CPU).
/// Relative `model_config` and `weights` paths are taken from the working directory,
/// else from the shipped files ([`v2xpnp_ros::share::resolve_user_path`]: the source
/// tree, or `PREFIX/share/v2xpnp` of an installed release). libtorch's intra-op
/// threads: see [`torch_threads_from_env`] (one per node unless
/// `V2XPNP_TORCH_THREADS` says otherwise).
///
/// # Errors
///
/// [`NodeError::Model`] naming the file or the device.
pub fn load_runtime(model_config: &str, weights: &str, device: &str) -> Result<Runtime> {
    if let Some(n) = torch_threads_from_env() {
        tch::set_num_threads(n);
    }
    let model = |context: String| move |source| NodeError::Model { context, source };
    let device = v2xpnp_models::device::parse_device(device)
        .map_err(model("parameter `device`".to_owned()))?;
    let config_path = v2xpnp_ros::share::resolve_user_path(model_config);
    let cfg = ModelConfig::load(&config_path)
        .map_err(model(format!("model_config {}", config_path.display())))?;
    let weights_file = v2xpnp_ros::share::resolve_user_path(weights);
    let weights = weights_file.to_string_lossy();
    let weights_path = if weights.is_empty() {
        tracing::warn!(
            "no `weights` given: running the untrained (seeded) network; detections are \
             meaningless (train with `v2xpnp train` or pass weights:=FILE)"
        );
        None
    } else {
        Some(weights_file.as_path())
    };
    Runtime::load(&cfg, weights_path, device, FusionMode::Attention).map_err(model(format!(
        "weights {weights:?} for {}",
        config_path.display()
    )))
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
/// not decode or is too large is dropped through `on_bad` (the subscription goes on).
pub(crate) fn drain<T: v2xpnp_msgs::RosMessage>(
    sub: &mut TypedSubscriber<T>,
    mut f: impl FnMut(transport::Received<T>),
    mut on_bad: impl FnMut(&TransportError),
) {
    loop {
        match sub.try_recv() {
            Ok(Some(m)) => f(m),
            Ok(None) => return,
            Err(e @ (TransportError::Decode { .. } | TransportError::TooLarge { .. })) => {
                on_bad(&e)
            }
            Err(e) => {
                on_bad(&e);
                return;
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use v2xpnp_ros::params::{NodeConfig, ParamsError};
    use v2xpnp_vocab::{AgentType, CollaborationMode};

    use crate::agent::{AgentNodeParams, CloudQos};
    use crate::fusion::FusionNodeParams;
    use crate::transport::TransportKind;

    fn cfg(name: &str, ns: &str, args: &[&str]) -> NodeConfig {
        match NodeConfig::from_args(name, ns, args.iter().copied()) {
            Ok(c) => c,
            Err(e) => panic!("{e}"),
        }
    }

    /// rsu1's agent node (namespace `/rsu1`, id, type, index) with `params` as more
    /// `-p name:=value` arguments.
    pub(crate) fn rsu1_agent(params: &[&str]) -> NodeConfig {
        let mut args = vec![
            "--ros-args",
            "-p",
            "agent_id:=rsu1",
            "-p",
            "agent_type:=rsu",
            "-p",
            "agent_index:=-1",
        ];
        for p in params {
            args.extend(["-p", p]);
        }
        cfg("agent_node", "/rsu1", &args)
    }

    #[test]
    fn contract_defaults_and_validation() -> Result<(), ParamsError> {
        let c = rsu1_agent(&["points_qos:=sensor_data"]);
        let p = c.typed::<AgentNodeParams>()?.node;
        p.validate(&c.fqn())?;
        assert_eq!(p.points_qos, CloudQos::SensorData);
        assert_eq!(c.resolve_topic(&p.points_topic)?, "/rsu1/lidar/points");
        assert_eq!(c.resolve_topic(&p.features_topic)?, "/v2x/bev_features");
        let wrong = AgentNodeParams {
            agent_index: 2,
            ..p.clone()
        };
        assert!(wrong.validate("/rsu1/agent_node").is_err());
        assert!(
            AgentNodeParams::default().validate("/n").is_err(),
            "agent_id unset"
        );

        let f = FusionNodeParams {
            agent_id: "cav1".into(),
            agent_index: 1,
            ..FusionNodeParams::default()
        };
        f.validate("/cav1/fusion_node")?;
        let i2i_on_cav = FusionNodeParams {
            collaboration_mode: CollaborationMode::I2i,
            ..f.clone()
        };
        assert!(i2i_on_cav.validate("/cav1/fusion_node").is_err());
        assert!(CollaborationMode::V2v.accepts(AgentType::Cav));
        assert!(!CollaborationMode::V2v.accepts(AgentType::Rsu));
        assert!(CollaborationMode::I2i.accepts(AgentType::Rsu));
        assert!(CollaborationMode::Ic.accepts(AgentType::Cav));
        Ok(())
    }

    #[test]
    fn a_node_process_refuses_the_in_process_transport() {
        let p = AgentNodeParams {
            agent_id: "cav1".into(),
            agent_index: 1,
            transport: TransportKind::Inproc,
            ..AgentNodeParams::default()
        };
        let e = p.validate("/cav1/agent_node").err().map(|e| e.to_string());
        assert!(e.is_some_and(|e| e.contains("`transport`")));
        let c = cfg("agent_node", "/", &["--ros-args", "-p", "transport:=dds"]);
        assert_eq!(
            c.typed::<AgentNodeParams>().map(|p| p.node.transport).ok(),
            Some(TransportKind::Dds)
        );
    }
}
