//! The ROS 2 parameter services of a node over DDS: `~/list_parameters`,
//! `~/get_parameters`, `~/get_parameter_types`, `~/describe_parameters`,
//! `~/set_parameters` and `~/set_parameters_atomically` (rcl_interfaces/srv), served
//! from a [`LiveParams`] by a thread of their own, so `ros2 param list|get|describe|
//! set` reach a running `agent_node` or `fusion_node`.
//!
//! - Wire: ros2-client's [`Server`] with rmw_cyclonedds_cpp's request/reply mapping
//!   ([`DdsTransport::server`]) and ros2-client's `rcl_interfaces` types
//!   ([`ros2_client::rcl_interfaces`], [`ros2_client::parameters::raw`]). Topics
//!   `rq/<node>/<service>Request` and `rr/<node>/<service>Reply`, types
//!   `rcl_interfaces::srv::dds_::<Srv>_Request_` / `_Response_`, QoS rclcpp's
//!   services default (reliable, keep last 10, volatile).
//! - Written here rather than taken from ros2-client's `Node` (its
//!   `start_parameter_services`): that one always uses the Enhanced mapping (which
//!   rmw_cyclonedds_cpp does not speak), needs an async executor running its
//!   `Spinner`, and describes every parameter as writable without a description; the
//!   node's parameters and their rules are [`LiveParams`].
//! - As rmw_cyclonedds_cpp's service does, a reply waits (up to
//!   [`CLIENT_MATCH_WAIT`]) until the requesting client's reply reader has been
//!   discovered: a volatile reply sent before that would be lost.
//! - Answers are rclcpp's: unknown names get `PARAMETER_NOT_SET` values and types,
//!   a refused set a `SetParametersResult` with `successful: false` and the reason.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ros2_client::parameters::raw;
use ros2_client::rcl_interfaces::{
    DescribeParametersRequest, DescribeParametersResponse, GetParameterTypesRequest,
    GetParameterTypesResponse, GetParametersRequest, GetParametersResponse, ListParametersRequest,
    ListParametersResponse, ListParametersResult, SetParametersAtomicallyResponse,
    SetParametersRequest, SetParametersResponse,
};
use ros2_client::service::Server;
use ros2_client::{ParameterValue as WireValue, RmwRequestId};
use rustdds::mio1::{Events, Interest, Poll, Token};
use rustdds::DomainParticipant;
use v2xpnp_ros::params::ParamValue;
use v2xpnp_ros::{topics, Qos};

use crate::parameters::{LiveParams, NodeParams};
use crate::transport::dds::DdsTransport;
use crate::transport::{Result, TransportError};

/// Longest wait, per reply, for the client's reply reader to be discovered.
pub const CLIENT_MATCH_WAIT: Duration = Duration::from_secs(2);

/// How often the serving thread looks at its stop flag.
const STOP_POLL: Duration = Duration::from_millis(100);

struct Servers {
    list: Server<ListParametersRequest, ListParametersResponse>,
    get: Server<GetParametersRequest, GetParametersResponse>,
    types: Server<GetParameterTypesRequest, GetParameterTypesResponse>,
    describe: Server<DescribeParametersRequest, DescribeParametersResponse>,
    set: Server<SetParametersRequest, SetParametersResponse>,
    set_atomically: Server<SetParametersRequest, SetParametersAtomicallyResponse>,
}

/// The running parameter services of one node; dropping it stops them.
#[derive(Debug)]
pub struct ParameterServices {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl ParameterServices {
    /// Creates the six services of the node `live.fqn()` on `dds` and serves them
    /// from `live` until dropped.
    ///
    /// # Errors
    ///
    /// When a server cannot be created.
    pub fn start<T: NodeParams>(dds: &DdsTransport, live: Arc<LiveParams<T>>) -> Result<Self> {
        let qos = Qos::reliable(10);
        let fqn = live.fqn().to_owned();
        let name = |srv: &str| format!("{fqn}/{srv}");
        let ty = |srv: &str| -> &'static str {
            topics::PARAMETER_SERVICES
                .iter()
                .find(|(s, _)| *s == srv)
                .map_or("", |(_, t)| *t)
        };
        macro_rules! server {
            ($srv:literal) => {
                dds.server(&name($srv), "rcl_interfaces", ty($srv), &qos)?
            };
        }
        let mut servers = Servers {
            list: server!("list_parameters"),
            get: server!("get_parameters"),
            types: server!("get_parameter_types"),
            describe: server!("describe_parameters"),
            set: server!("set_parameters"),
            set_atomically: server!("set_parameters_atomically"),
        };
        let poll = Poll::new().map_err(|e| backend(&fqn, "create a poll", e))?;
        {
            let r = poll.registry();
            let reg = |s: &mut dyn rustdds::mio1::event::Source, i| {
                r.register(s, Token(i), Interest::READABLE)
                    .map_err(|e| backend(&fqn, "register a service", e))
            };
            reg(&mut servers.list, 0)?;
            reg(&mut servers.get, 1)?;
            reg(&mut servers.types, 2)?;
            reg(&mut servers.describe, 3)?;
            reg(&mut servers.set, 4)?;
            reg(&mut servers.set_atomically, 5)?;
        }
        let stop = Arc::new(AtomicBool::new(false));
        let serving = Serving {
            servers,
            poll,
            live,
            participant: dds.participant().clone(),
            stop: Arc::clone(&stop),
        };
        let thread = std::thread::Builder::new()
            .name("parameter services".into())
            .spawn(move || serving.run())
            .map_err(|e| backend(&fqn, "start the parameter services thread", e))?;
        tracing::debug!("{fqn}: parameter services up");
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for ParameterServices {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn backend(fqn: &str, action: &'static str, e: impl std::fmt::Display) -> TransportError {
    TransportError::Backend {
        backend: "dds",
        topic: fqn.to_owned(),
        action,
        message: e.to_string(),
    }
}

struct Serving<T> {
    servers: Servers,
    poll: Poll,
    live: Arc<LiveParams<T>>,
    participant: DomainParticipant,
    stop: Arc<AtomicBool>,
}

/// Serves every request waiting on `$server` with `$answer`.
macro_rules! serve {
    ($self:ident, $server:ident, $srv:literal, |$req:ident| $answer:expr) => {
        loop {
            match $self.servers.$server.receive_request() {
                Ok(Some((id, $req))) => {
                    let reply = $answer;
                    $self.await_client(id, $srv);
                    if let Err(e) = $self.servers.$server.send_response(id, reply) {
                        tracing::warn!("{}/{}: cannot reply: {e:?}", $self.live.fqn(), $srv);
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(
                        "{}/{}: dropped a request that does not decode: {e:?}",
                        $self.live.fqn(),
                        $srv
                    );
                }
            }
        }
    };
}

impl<T: NodeParams> Serving<T> {
    fn run(mut self) {
        let mut events = Events::with_capacity(8);
        while !self.stop.load(Ordering::SeqCst) {
            match self.poll.poll(&mut events, Some(STOP_POLL)) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => {
                    tracing::error!("{}: parameter services stop: {e}", self.live.fqn());
                    return;
                }
            }
            self.serve_all();
        }
    }

    fn serve_all(&mut self) {
        let live = Arc::clone(&self.live);
        serve!(self, list, "list_parameters", |req| {
            let (names, prefixes) = live.list(&req.prefixes, req.depth);
            ListParametersResponse {
                result: ListParametersResult { names, prefixes },
            }
        });
        serve!(self, get, "get_parameters", |req| GetParametersResponse {
            values: req
                .names
                .iter()
                .map(|n| to_wire(live.get(n).as_ref()).into())
                .collect(),
        });
        serve!(self, types, "get_parameter_types", |req| {
            GetParameterTypesResponse {
                values: req
                    .names
                    .iter()
                    .map(|n| live.describe(n).type_code)
                    .collect(),
            }
        });
        serve!(self, describe, "describe_parameters", |req| {
            DescribeParametersResponse {
                values: req.names.iter().map(|n| descriptor(&live, n)).collect(),
            }
        });
        serve!(self, set, "set_parameters", |req| SetParametersResponse {
            results: req
                .parameter
                .into_iter()
                .map(|p| {
                    let outcome =
                        from_wire(&p.name, p.value.into()).and_then(|v| live.set(&p.name, v));
                    log_refusal(&live, &p.name, &outcome);
                    result(outcome)
                })
                .collect(),
        });
        serve!(self, set_atomically, "set_parameters_atomically", |req| {
            let outcome = req
                .parameter
                .into_iter()
                .map(|p| from_wire(&p.name, p.value.into()).map(|v| (p.name, v)))
                .collect::<std::result::Result<Vec<_>, String>>()
                .and_then(|changes| live.set_atomically(&changes));
            log_refusal(&live, "(atomically)", &outcome);
            SetParametersAtomicallyResponse {
                result: result(outcome),
            }
        });
    }

    /// Waits until a reader of `srv`'s replies in the participant of the client
    /// `id` is known (its GUID's first 8 bytes are the client id's).
    fn await_client(&self, id: RmwRequestId, srv: &str) {
        let topic = format!("rr{}/{srv}Reply", self.live.fqn());
        let client = id.writer_gid.to_bytes16();
        let deadline = Instant::now() + CLIENT_MATCH_WAIT;
        loop {
            let known = self.participant.discovered_readers().iter().any(|r| {
                r.subscription_topic_data.topic_name == topic
                    && r.reader_proxy.remote_reader_guid.to_bytes()[..8] == client[..8]
            });
            if known {
                return;
            }
            if Instant::now() >= deadline {
                tracing::warn!(
                    "{}/{srv}: the client's reply reader is not discovered after {:?}; \
                     replying anyway",
                    self.live.fqn(),
                    CLIENT_MATCH_WAIT
                );
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

fn log_refusal(live: &LiveParams<impl NodeParams>, name: &str, outcome: &Result<(), String>) {
    if let Err(reason) = outcome {
        tracing::info!("{}: refused to set {name}: {reason}", live.fqn());
    }
}

fn result(outcome: std::result::Result<(), String>) -> raw::SetParametersResult {
    match outcome {
        Ok(()) => raw::SetParametersResult {
            successful: true,
            reason: String::new(),
        },
        Err(reason) => raw::SetParametersResult {
            successful: false,
            reason,
        },
    }
}

fn descriptor(live: &LiveParams<impl NodeParams>, name: &str) -> raw::ParameterDescriptor {
    let d = live.describe(name);
    raw::ParameterDescriptor {
        name: d.name,
        r#type: d.type_code,
        description: d.description,
        additional_constraints: d.additional_constraints,
        read_only: d.read_only,
        dynamic_typing: false,
        floating_point_range: Vec::new(),
        integer_range: Vec::new(),
    }
}

/// Our value as ros2-client's (`None`: `PARAMETER_NOT_SET`).
fn to_wire(v: Option<&ParamValue>) -> WireValue {
    match v {
        None => WireValue::NotSet,
        Some(ParamValue::Bool(b)) => WireValue::Boolean(*b),
        Some(ParamValue::Integer(i)) => WireValue::Integer(*i),
        Some(ParamValue::Double(d)) => WireValue::Double(*d),
        Some(ParamValue::String(s)) => WireValue::String(s.clone()),
        Some(ParamValue::BoolArray(a)) => WireValue::BooleanArray(a.clone()),
        Some(ParamValue::IntegerArray(a)) => WireValue::IntegerArray(a.clone()),
        Some(ParamValue::DoubleArray(a)) => WireValue::DoubleArray(a.clone()),
        Some(ParamValue::StringArray(a)) => WireValue::StringArray(a.clone()),
    }
}

/// A requested value as ours (`None`: `PARAMETER_NOT_SET`, asking to unset).
fn from_wire(name: &str, v: WireValue) -> std::result::Result<Option<ParamValue>, String> {
    Ok(Some(match v {
        WireValue::NotSet => return Ok(None),
        WireValue::Boolean(b) => ParamValue::Bool(b),
        WireValue::Integer(i) => ParamValue::Integer(i),
        WireValue::Double(d) => ParamValue::Double(d),
        WireValue::String(s) => ParamValue::String(s),
        WireValue::ByteArray(_) => {
            return Err(format!(
                "parameter '{name}': byte arrays are not parameters of this node"
            ))
        }
        WireValue::BooleanArray(a) => ParamValue::BoolArray(a),
        WireValue::IntegerArray(a) => ParamValue::IntegerArray(a),
        WireValue::DoubleArray(a) => ParamValue::DoubleArray(a),
        WireValue::StringArray(a) => ParamValue::StringArray(a),
    }))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn values_cross_the_wire_both_ways() {
        let values = [
            ParamValue::Bool(true),
            ParamValue::Integer(-3),
            ParamValue::Double(2.5),
            ParamValue::String("vc".into()),
            ParamValue::BoolArray(vec![true, false]),
            ParamValue::IntegerArray(vec![1, 2]),
            ParamValue::DoubleArray(vec![0.5]),
            ParamValue::StringArray(vec!["a".into()]),
        ];
        for v in values {
            let raw: raw::ParameterValue = to_wire(Some(&v)).into();
            assert_eq!(raw.ptype, crate::parameters::parameter_type::of(&v), "{v}");
            assert_eq!(from_wire("p", raw.into()).unwrap(), Some(v));
        }
        let not_set: raw::ParameterValue = to_wire(None).into();
        assert_eq!(not_set.ptype, crate::parameters::parameter_type::NOT_SET);
        assert_eq!(from_wire("p", not_set.into()).unwrap(), None);
        assert!(from_wire("p", WireValue::ByteArray(vec![1])).is_err());
    }
}
