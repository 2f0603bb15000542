//! `v2xpnp record --out BAG [--topics ...] [--transport iceoryx2|dds]`: subscribes to
//! topics and writes what arrives into an MCAP bag in the rosbag2 layout (readable
//! by rosbags, `ros2 bag`, Foxglove).
//!
//! A topic's type comes from `--topics /a:pkg/msg/Type`, or for a bare `/a` from the
//! table of our well-known topics (`v2xpnp_ros::topics`: `/clock`,
//! `/tf`, `/tf_static`, `/map/vector`, `/v2x/...`, `/<agent>/lidar/points`, ...).
//! Without `--topics` it records every topic the transport discovers (the iceoryx2
//! service list, DDS discovery), checking for new ones twice a second; the first
//! samples of a volatile topic that appears late are missed, as with `ros2 bag
//! record -a`.
//!
//! Each message's log time is its receive time, its publish time the publisher's
//! clock when the transport carries it. Ctrl-C (or SIGTERM, or `--duration-secs`)
//! stops it; it then takes what is still queued and finishes the bag.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};
use clap::Args;
use v2xpnp_msgs::{type_info, TypeInfo};
use v2xpnp_nodes::transport::{self, Subscriber, Transport, TransportKind};
use v2xpnp_ros::topics;
use v2xpnp_ros::{Qos, Reliability};
use v2xpnp_rosbag::{BagWriter, WriterOptions};

/// `v2xpnp record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// The bag to write: a rosbag2 folder (with metadata.yaml), or a bare MCAP file
    /// when the name ends in `.mcap`. It must not exist.
    #[arg(long)]
    pub out: PathBuf,
    /// Topics to record: `/name` (a well-known topic) or `/name:pkg/msg/Type`.
    /// Without any, every discovered topic.
    #[arg(long, num_args = 1..)]
    pub topics: Vec<String>,
    /// `iceoryx2` (shared memory on this host) or `dds` (ROS 2).
    #[arg(long, default_value = "iceoryx2")]
    pub transport: TransportKind,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration_secs: Option<f64>,
    /// Subscribe reliably to every topic, also where the topic's QoS is best effort
    /// (DDS: then only reliable publishers match).
    #[arg(long)]
    pub reliable: bool,
    /// Keep-last depth of every subscription (at least the topic's own; iceoryx2 caps
    /// it at its service buffer).
    #[arg(long, default_value_t = 100)]
    pub queue_depth: u32,
}

/// A `--topics` entry: the topic and its type, if given.
pub fn parse_topic_spec(spec: &str) -> anyhow::Result<(String, TypeInfo, Qos)> {
    let (topic, type_name) = match spec.split_once(':') {
        Some((topic, ty)) => (topic, Some(ty)),
        None => (spec, None),
    };
    transport::validate_topic(topic)?;
    match type_name {
        Some(ty) => {
            let info = type_info(ty).with_context(|| {
                format!("{spec}: unknown message type {ty:?} (v2xpnp_msgs knows its own, the standard and the Autoware types)")
            })?;
            Ok((topic.to_string(), info, topics::default_qos(topic)))
        }
        None => {
            let (info, qos) = topics::lookup(topic).with_context(|| {
                format!("{spec}: not a well-known topic; give its type as {topic}:pkg/msg/Type")
            })?;
            Ok((topic.to_string(), info, qos))
        }
    }
}

/// A flag set on the first Ctrl-C or SIGTERM; a second one exits at once (130).
/// Handlers are installed before this returns.
pub fn shutdown_flag() -> anyhow::Result<Arc<AtomicBool>> {
    use tokio::signal::unix::{signal, SignalKind};
    let flag = Arc::new(AtomicBool::new(false));
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the signal runtime")?;
    let (mut interrupt, mut terminate) = {
        let _guard = runtime.enter();
        (
            signal(SignalKind::interrupt()).context("cannot handle SIGINT")?,
            signal(SignalKind::terminate()).context("cannot handle SIGTERM")?,
        )
    };
    let set = flag.clone();
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            runtime.block_on(async move {
                loop {
                    tokio::select! {
                        _ = interrupt.recv() => {}
                        _ = terminate.recv() => {}
                    }
                    if set.swap(true, Ordering::SeqCst) {
                        std::process::exit(130);
                    }
                    tracing::info!("stopping (again to quit at once)");
                }
            });
        })
        .context("cannot start the signal thread")?;
    Ok(flag)
}

struct Recorded {
    sub: Box<dyn Subscriber>,
    count: u64,
}

/// Runs `record`.
pub fn run(args: RecordArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let stop = shutdown_flag()?;
    let options = transport::TransportOptions::from_env("v2xpnp_record")?;
    let transport = transport::open(args.transport, &options)
        .with_context(|| format!("cannot open the {} transport", args.transport))?;
    record(&args, &*transport, &stop, out)
}

/// Records from `transport` until `stop` is set or the duration passed.
pub fn record(
    args: &RecordArgs,
    transport: &dyn Transport,
    stop: &AtomicBool,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let _span = tracing::info_span!("record", out = %args.out.display()).entered();
    let specs = args
        .topics
        .iter()
        .map(|s| parse_topic_spec(s))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let is_file = args.out.extension().is_some_and(|e| e == "mcap");
    let mut bag = if is_file {
        BagWriter::create_file(&args.out, WriterOptions::default())
    } else {
        BagWriter::create_folder(&args.out, WriterOptions::default())
    }
    .with_context(|| format!("cannot create the bag {}", args.out.display()))?;

    let mut recorded: BTreeMap<String, Recorded> = BTreeMap::new();
    let subscribe = |bag: &mut BagWriter,
                     recorded: &mut BTreeMap<String, Recorded>,
                     topic: &str,
                     info: TypeInfo,
                     qos: Qos|
     -> anyhow::Result<()> {
        let mut sub_qos = Qos {
            depth: qos.depth.max(args.queue_depth),
            ..qos
        };
        if args.reliable {
            sub_qos.reliability = Reliability::Reliable;
        }
        let sub = transport
            .subscriber_raw(topic, info, &sub_qos)
            .with_context(|| format!("cannot subscribe to {topic}"))?;
        // The bag offers what the topic offers (transient-local stays latched).
        bag.add_topic_of(topic, info, &qos)?;
        recorded.insert(topic.to_string(), Recorded { sub, count: 0 });
        Ok(())
    };
    for (topic, info, qos) in &specs {
        subscribe(&mut bag, &mut recorded, topic, *info, *qos)?;
    }
    let discover = specs.is_empty();
    writeln!(
        out,
        "recording {} to {} over {}{}",
        if discover {
            "every discovered topic".to_string()
        } else {
            format!("{} topics", recorded.len())
        },
        args.out.display(),
        transport.kind(),
        args.duration_secs
            .map(|s| format!(" for {s} s"))
            .unwrap_or_default()
    )?;
    out.flush()?;

    let start = Instant::now();
    let end = args
        .duration_secs
        .map(|s| start + Duration::from_secs_f64(s.max(0.0)));
    let mut next_discovery = start;
    let mut idle = Duration::from_micros(50);
    loop {
        let stopping = stop.load(Ordering::SeqCst) || end.is_some_and(|e| Instant::now() >= e);
        if discover && Instant::now() >= next_discovery && !stopping {
            next_discovery = Instant::now() + Duration::from_millis(500);
            for found in transport.discover_topics()? {
                if recorded.contains_key(&found.topic) {
                    continue;
                }
                let Some(info) = type_info(&found.type_name) else {
                    tracing::warn!(topic = %found.topic, type_name = %found.type_name, "skipping a topic of an unknown type");
                    continue;
                };
                let qos = topics::default_qos(&found.topic);
                subscribe(&mut bag, &mut recorded, &found.topic, info, qos)?;
                tracing::info!(topic = %found.topic, type_name = %found.type_name, "recording a discovered topic");
            }
        }
        let mut got = 0usize;
        for (topic, r) in recorded.iter_mut() {
            while let Some(sample) = r.sub.try_recv_raw()? {
                let publish = sample
                    .info
                    .source_time_ns
                    .unwrap_or(sample.info.receive_time_ns);
                bag.write_raw_with_publish_time(
                    topic,
                    sample.info.receive_time_ns,
                    publish,
                    &sample.data,
                )
                .with_context(|| format!("cannot write a message of {topic}"))?;
                r.count += 1;
                got += 1;
            }
        }
        if stopping {
            // One more round after the stop took whatever was still queued.
            if got == 0 {
                break;
            }
            continue;
        }
        if got == 0 {
            std::thread::sleep(idle);
            idle = (idle * 2).min(Duration::from_millis(1));
        } else {
            idle = Duration::from_micros(50);
        }
    }
    let total: u64 = recorded.values().map(|r| r.count).sum();
    let written = bag.finish().context("cannot finish the bag")?;
    writeln!(
        out,
        "recorded {total} messages on {} topics to {} in {:.1} s",
        recorded.len(),
        written.path.display(),
        start.elapsed().as_secs_f64()
    )?;
    for (topic, r) in &recorded {
        writeln!(out, "  {topic}: {}", r.count)?;
    }
    if total == 0 && !discover && !recorded.is_empty() {
        tracing::warn!("no message arrived");
    }
    if recorded.is_empty() && !discover {
        bail!("no topics to record");
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn topic_specs() {
        let (t, info, qos) = parse_topic_spec("/map/vector").unwrap();
        assert_eq!(t, "/map/vector");
        assert_eq!(info.type_name, "v2xpnp_msgs/msg/VectorMap");
        assert_eq!(qos, Qos::transient_local());
        let (_, info, _) = parse_topic_spec("/x/y:nav_msgs/msg/Odometry").unwrap();
        assert_eq!(info.type_name, "nav_msgs/msg/Odometry");
        let (_, info, _) = parse_topic_spec("/x:geometry_msgs/Point").unwrap();
        assert_eq!(info.type_name, "geometry_msgs/msg/Point");
        assert!(parse_topic_spec("/unknown").is_err());
        assert!(parse_topic_spec("/x:no_pkg/msg/Nothing").is_err());
        assert!(parse_topic_spec("nope").is_err());
    }
}
