//! Times [`BagReader`] on a bag (BENCHMARKS.md): a read of every message, a read of one
//! topic, a 2-second window of every topic, the topic's log times, a read of each topic
//! in turn on one reader (as `v2xpnp-data` opens a scene), and, for each message of the
//! topic, a read of the topic within 5 ms of its log time (how `v2xpnp-data` fetches
//! clouds):
//! `cargo run --release -p v2xpnp-rosbag --example read_speed -- FILE [TOPIC] [RUNS]`
//! (TOPIC defaults to `/cav1/lidar/points`, RUNS to 3; the best and the median run are
//! shown). Each run opens the bag afresh, so nothing a reader keeps between reads (the
//! chunks whose CRC it found good) carries over from one run to the next.
use std::time::{Duration, Instant};

use v2xpnp_rosbag::{BagReader, ReadOptions};

/// Messages, bytes and chunks opened by a run.
type Counts = (u64, u64, usize);

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let path = args.next().ok_or("usage: read_speed FILE [TOPIC] [RUNS]")?;
    let topic = args
        .next()
        .unwrap_or_else(|| "/cav1/lidar/points".to_string());
    let runs: usize = args.next().map_or(Ok(3), |r| r.parse())?;

    let t = Instant::now();
    let bag = BagReader::open(&path)?;
    let open = t.elapsed();
    let (start, end) = bag.time_bounds().ok_or("empty bag")?;
    println!(
        "{path}: {} messages, {} topics, {:.1} s, open {:.2} ms",
        bag.message_count(),
        bag.topics().len(),
        (end - start) as f64 * 1e-9,
        open.as_secs_f64() * 1e3
    );
    let t = Instant::now();
    let stamps = bag.log_times(&topic)?;
    println!(
        "     log_times: {} stamps from the message indexes in {:.2} ms",
        stamps.len(),
        t.elapsed().as_secs_f64() * 1e3
    );
    // A 2-second window in the middle of the bag.
    let mid = start + (end - start) / 2;
    let cases = [
        ("all messages", ReadOptions::new()),
        ("one topic", ReadOptions::new().topics([topic.clone()])),
        (
            "2 s window",
            ReadOptions::new().start_ns(mid).end_ns(mid + 2_000_000_000),
        ),
    ];
    for (name, options) in &cases {
        time(name, runs, || {
            let bag = BagReader::open(&path)?;
            read(&bag, options)
        })?;
    }
    time("topics in turn", runs, || {
        let bag = BagReader::open(&path)?;
        let mut total = (0, 0, 0);
        for t in bag.topics() {
            let (count, bytes, chunks) = read(&bag, &ReadOptions::new().topics([&t.name]))?;
            total = (total.0 + count, total.1 + bytes, total.2 + chunks);
        }
        Ok(total)
    })?;
    time("per-frame 5 ms", runs, || {
        let bag = BagReader::open(&path)?;
        let mut total = (0, 0, 0);
        for &stamp in &stamps {
            let options = ReadOptions::new()
                .topics([topic.clone()])
                .start_ns(stamp.saturating_sub(5_000_000))
                .end_ns(stamp + 5_000_001);
            let (count, bytes, chunks) = read(&bag, &options)?;
            total = (total.0 + count, total.1 + bytes, total.2 + chunks);
        }
        Ok(total)
    })?;
    Ok(())
}

fn read(bag: &BagReader, options: &ReadOptions) -> Result<Counts, v2xpnp_rosbag::BagError> {
    let (mut count, mut bytes) = (0, 0);
    let mut read = bag.read(options)?;
    for message in read.by_ref() {
        count += 1;
        bytes += message?.data.len() as u64;
    }
    Ok((count, bytes, read.blocks_opened()))
}

fn time(
    name: &str,
    runs: usize,
    mut run: impl FnMut() -> Result<Counts, v2xpnp_rosbag::BagError>,
) -> Result<(), v2xpnp_rosbag::BagError> {
    let mut times: Vec<Duration> = Vec::new();
    let mut counts = (0, 0, 0);
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        counts = run()?;
        times.push(t.elapsed());
    }
    times.sort();
    let (count, bytes, chunks) = counts;
    let best = times[0].as_secs_f64();
    let median = times[times.len() / 2].as_secs_f64();
    println!(
        "{name:>14}: {count} messages, {:.1} MB, {chunks} chunks opened: best {best:.3} s \
         ({:.0} MB/s), median {median:.3} s",
        bytes as f64 * 1e-6,
        bytes as f64 * 1e-6 / best,
    );
    Ok(())
}
