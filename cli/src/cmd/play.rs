//! `v2xpnp play BAG [--rate R] [--loop] [--topics ...] [--start-offset S]
//! [--transport iceoryx2|dds]`: publishes a bag's messages, as stored (the CDR bytes
//! pass through unchanged), with the bag's timing.
//!
//! - Timing: a message goes out when the wall time since the start reaches its log
//!   time since the start of play (the bag's first log time plus `--start-offset`)
//!   divided by `--rate`.
//! - QoS: each topic is offered with the first QoS profile the bag recorded for it,
//!   else the well-known topic's (`v2xpnp_ros::topics`), else the
//!   rclcpp default; `/map/vector` and `/tf_static` are always transient-local, so
//!   nodes that start later still get them. `--reliable` makes every topic reliable.
//! - `/clock` (rosgraph_msgs/Clock): the bag's own clock messages when it has them;
//!   otherwise the bag's time synthesized at `--clock-hz` (100 Hz), from the start of
//!   play to the last message. `--no-clock` publishes none.
//! - `--wait-for-subscribers-secs S` waits up to S seconds until every topic has a
//!   subscriber (for DDS discovery); `--delay-secs` waits before the first message.
//!
//! Ctrl-C (or SIGTERM) stops it between two messages.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context as _};
use clap::Args;
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::rosgraph_msgs::Clock;
use v2xpnp_msgs::{cdr, type_info, TypeInfo};
use v2xpnp_nodes::transport::{self, Publisher, Transport, TransportKind};
use v2xpnp_ros::topics;
use v2xpnp_ros::{Durability, Qos, Reliability};
use v2xpnp_rosbag::{BagReader, ReadOptions};

/// The clock topic.
/// Topics that are always latched (transient-local).
pub const LATCHED_TOPICS: [&str; 2] = [topics::MAP, topics::TF_STATIC];

/// `v2xpnp play`.
#[derive(Debug, Args)]
pub struct PlayArgs {
    /// A `.mcap` file or a rosbag2 folder.
    pub bag: PathBuf,
    /// Speed factor (2 plays twice as fast).
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Play again from the start when the end is reached, until Ctrl-C.
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Only these topics (default: all); `/clock` is published anyway.
    #[arg(long, num_args = 1..)]
    pub topics: Vec<String>,
    /// Start this many seconds after the bag's first message.
    #[arg(long, default_value_t = 0.0)]
    pub start_offset: f64,
    /// `iceoryx2` (shared memory on this host) or `dds` (ROS 2).
    #[arg(long, default_value = "iceoryx2")]
    pub transport: TransportKind,
    /// Rate of the synthesized `/clock` when the bag has none.
    #[arg(long, default_value_t = 100.0)]
    pub clock_hz: f64,
    /// Publish no `/clock`.
    #[arg(long)]
    pub no_clock: bool,
    /// Offer every topic reliably, also where the bag says best effort.
    #[arg(long)]
    pub reliable: bool,
    /// Wait up to this long until every topic has a subscriber.
    #[arg(long, default_value_t = 0.0)]
    pub wait_for_subscribers_secs: f64,
    /// Wait this long before the first message.
    #[arg(long, default_value_t = 0.0)]
    pub delay_secs: f64,
}

/// The QoS a topic of the bag is offered with.
pub fn topic_qos(topic: &str, recorded: &[Qos], force_reliable: bool) -> Qos {
    let mut qos = recorded
        .first()
        .copied()
        .unwrap_or_else(|| topics::default_qos(topic));
    if LATCHED_TOPICS.contains(&topic) {
        qos.durability = Durability::TransientLocal;
    }
    if force_reliable {
        qos.reliability = Reliability::Reliable;
    }
    qos
}

/// A type the bag names: ours, or (for a type v2xpnp_msgs does not know) a type
/// info with the name only, enough to move its bytes.
fn bag_type(type_name: &str) -> TypeInfo {
    type_info(type_name).unwrap_or_else(|| {
        let dds = match type_name.split('/').collect::<Vec<_>>().as_slice() {
            [pkg, "msg", ty] | [pkg, ty] => format!("{pkg}::msg::dds_::{ty}_"),
            _ => type_name.to_string(),
        };
        // Leaked once per unknown topic type of a bag: a handful of strings.
        TypeInfo {
            type_name: Box::leak(type_name.to_string().into_boxed_str()),
            dds_type_name: Box::leak(dds.into_boxed_str()),
            definition: "",
        }
    })
}

/// Runs `play`.
pub fn run(args: PlayArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let stop = super::record::shutdown_flag()?;
    let options = transport::TransportOptions::from_env("v2xpnp_play")?;
    let transport = transport::open(args.transport, &options)
        .with_context(|| format!("cannot open the {} transport", args.transport))?;
    play(&args, &*transport, &stop, out)
}

/// Sleeps until `until`, in slices, returning early (false) when `stop` is set.
fn sleep_until(until: Instant, stop: &AtomicBool) -> bool {
    loop {
        if stop.load(Ordering::SeqCst) {
            return false;
        }
        let now = Instant::now();
        if now >= until {
            return true;
        }
        std::thread::sleep((until - now).min(Duration::from_millis(20)));
    }
}

/// Plays `args.bag` on `transport` until its end (or, with `--loop`, `stop`).
pub fn play(
    args: &PlayArgs,
    transport: &dyn Transport,
    stop: &AtomicBool,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let _span = tracing::info_span!("play", bag = %args.bag.display()).entered();
    if !(args.rate > 0.0 && args.rate.is_finite()) {
        bail!("--rate must be positive, not {}", args.rate);
    }
    if !(args.clock_hz > 0.0 && args.clock_hz.is_finite()) {
        bail!("--clock-hz must be positive, not {}", args.clock_hz);
    }
    let bag = BagReader::open(&args.bag)
        .with_context(|| format!("cannot open the bag {}", args.bag.display()))?;
    for wanted in &args.topics {
        if bag.topic(wanted).is_none() {
            bail!("the bag has no topic {wanted}");
        }
    }
    let has_clock = bag.topic(topics::CLOCK).is_some();
    let selected: Vec<_> = bag
        .topics()
        .iter()
        .filter(|t| {
            args.topics.is_empty()
                || args.topics.contains(&t.name)
                || (t.name == topics::CLOCK && !args.no_clock)
        })
        .filter(|t| !(t.name == topics::CLOCK && args.no_clock))
        .collect();
    let mut publishers: BTreeMap<String, Box<dyn Publisher>> = BTreeMap::new();
    for topic in &selected {
        let info = bag_type(&topic.type_name);
        let qos = topic_qos(&topic.name, &topic.offered_qos_profiles, args.reliable);
        let publisher = transport
            .publisher_raw(&topic.name, info, &qos)
            .with_context(|| format!("cannot publish {}", topic.name))?;
        publishers.insert(topic.name.clone(), publisher);
    }
    let synth_clock = if !has_clock && !args.no_clock {
        let qos = topic_qos(topics::CLOCK, &[], args.reliable);
        Some(
            transport
                .publisher_raw(topics::CLOCK, TypeInfo::of::<Clock>(), &qos)
                .context("cannot publish /clock")?,
        )
    } else {
        None
    };

    if args.wait_for_subscribers_secs > 0.0 {
        let deadline = Instant::now() + Duration::from_secs_f64(args.wait_for_subscribers_secs);
        let all: Vec<&dyn Publisher> = publishers
            .values()
            .map(|p| &**p)
            .chain(synth_clock.as_deref())
            .collect();
        while Instant::now() < deadline
            && !all.iter().all(|p| p.matched_subscribers() > 0)
            && !stop.load(Ordering::SeqCst)
        {
            std::thread::sleep(Duration::from_millis(20));
        }
        let missing: Vec<&str> = all
            .iter()
            .filter(|p| p.matched_subscribers() == 0)
            .map(|p| p.topic())
            .collect();
        if !missing.is_empty() {
            tracing::warn!(?missing, "topics without a subscriber");
        }
    }
    if args.delay_secs > 0.0
        && !sleep_until(
            Instant::now() + Duration::from_secs_f64(args.delay_secs),
            stop,
        )
    {
        return Ok(());
    }

    let Some((first_ns, last_ns)) = bag.time_bounds() else {
        writeln!(out, "the bag has no messages")?;
        return Ok(());
    };
    let start_ns = first_ns.saturating_add((args.start_offset.max(0.0) * 1e9) as u64);
    let names: Vec<String> = publishers.keys().cloned().collect();
    let clock_step_ns = (1e9 / args.clock_hz).max(1.0) as u64;
    let started = Instant::now();
    let mut count = 0u64;
    let mut errors = 0u64;
    let mut rounds = 0u32;
    writeln!(
        out,
        "playing {} topics of {} over {} at rate {}",
        publishers.len() + usize::from(synth_clock.is_some()),
        args.bag.display(),
        transport.kind(),
        args.rate
    )?;
    out.flush()?;
    'rounds: loop {
        rounds += 1;
        let round_start = Instant::now();
        let wall_of = |log_ns: u64| {
            round_start
                + Duration::from_secs_f64(
                    (log_ns.saturating_sub(start_ns)) as f64 * 1e-9 / args.rate,
                )
        };
        let mut next_clock_ns = start_ns;
        let mut publish_clocks_until = |until_ns: u64, stop: &AtomicBool| -> anyhow::Result<bool> {
            if let Some(clock) = &synth_clock {
                while next_clock_ns <= until_ns {
                    if !sleep_until(wall_of(next_clock_ns), stop) {
                        return Ok(false);
                    }
                    let msg = Clock {
                        clock: Time::from_nanos(next_clock_ns as i64),
                    };
                    clock.publish_raw(&cdr::encode(&msg)?)?;
                    next_clock_ns += clock_step_ns;
                }
            }
            Ok(true)
        };
        let messages = bag.read(
            &ReadOptions::new()
                .topics(names.iter().cloned())
                .start_ns(start_ns),
        )?;
        for message in messages {
            let message = message?;
            if !publish_clocks_until(message.log_time_ns, stop)?
                || !sleep_until(wall_of(message.log_time_ns), stop)
            {
                break 'rounds;
            }
            let Some(publisher) = publishers.get(&*message.topic) else {
                continue;
            };
            match publisher.publish_raw(&message.data) {
                Ok(()) => count += 1,
                Err(e) => {
                    errors += 1;
                    tracing::warn!(topic = %message.topic, "cannot publish a message: {e}");
                }
            }
        }
        if !publish_clocks_until(last_ns, stop)? || !args.repeat || stop.load(Ordering::SeqCst) {
            break;
        }
    }
    // Reliable DDS writers still resend what was not acknowledged: let them finish
    // before the process (and its writers) goes.
    for publisher in publishers
        .values()
        .map(|p| &**p)
        .chain(synth_clock.as_deref())
    {
        match publisher.flush(Duration::from_secs(2)) {
            Ok(true) => {}
            Ok(false) => tracing::warn!(
                topic = publisher.topic(),
                "not every subscriber acknowledged the last messages"
            ),
            Err(e) => tracing::warn!("{e}"),
        }
    }
    if transport.kind() == TransportKind::Dds {
        // An acknowledged sample can still be lost when its writer goes before the
        // reader took it (RustDDS drops a departed writer's samples): linger a little.
        std::thread::sleep(Duration::from_millis(500));
    }
    writeln!(
        out,
        "played {count} messages in {:.1} s ({rounds} round{}){}",
        started.elapsed().as_secs_f64(),
        if rounds == 1 { "" } else { "s" },
        if errors > 0 {
            format!(", {errors} failed")
        } else {
            String::new()
        }
    )?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn qos_rules() {
        assert_eq!(topic_qos("/map/vector", &[], false), Qos::transient_local());
        let volatile = Qos::reliable(1);
        assert_eq!(
            topic_qos("/tf_static", &[volatile], false).durability,
            Durability::TransientLocal
        );
        assert_eq!(
            topic_qos("/cav1/lidar/points", &[], false),
            Qos::sensor_data()
        );
        assert_eq!(
            topic_qos("/cav1/lidar/points", &[], true).reliability,
            Reliability::Reliable
        );
        assert_eq!(topic_qos("/other", &[], false), Qos::default());
        assert_eq!(
            bag_type("a_pkg/msg/Thing").dds_type_name,
            "a_pkg::msg::dds_::Thing_"
        );
        assert_eq!(bag_type("rosgraph_msgs/msg/Clock"), TypeInfo::of::<Clock>());
    }
}
