//! `v2xpnp bag ...`: inspect bags.

use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::{Args, Subcommand};
use v2xpnp_rosbag::{BagInfo, BagReader};

/// `v2xpnp bag`.
#[derive(Debug, Args)]
pub struct BagArgs {
    /// What to do with the bag.
    #[command(subcommand)]
    pub command: BagCommand,
}

/// The `bag` subcommands.
#[derive(Debug, Subcommand)]
pub enum BagCommand {
    /// Print a bag's files, duration, times, topics and metadata records, like
    /// `ros2 bag info`.
    Info(InfoArgs),
}

/// `v2xpnp bag info`.
#[derive(Debug, Args)]
pub struct InfoArgs {
    /// A `.mcap` file or a rosbag2 folder (with metadata.yaml).
    pub path: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Runs a `bag` subcommand.
pub fn run(args: BagArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    match args.command {
        BagCommand::Info(args) => info(&args.path, args.json, out),
    }
}

/// `bag info PATH [--json]`.
pub fn info(path: &Path, json: bool, out: &mut dyn Write) -> anyhow::Result<()> {
    let _span = tracing::info_span!("bag_info", path = %path.display()).entered();
    let info = BagReader::open(path)
        .and_then(|bag| bag.info())
        .with_context(|| format!("cannot read the bag {}", path.display()))?;
    let text = if json {
        let mut text = serde_json::to_string_pretty(&info_json(&info)?)?;
        text.push('\n');
        text
    } else {
        info_text(&info)
    };
    out.write_all(text.as_bytes())
        .context("cannot write to stdout")?;
    Ok(())
}

/// The JSON of `bag info --json`: [`BagInfo`] plus, for convenience, ISO-8601 times and
/// each topic's frequency.
pub fn info_json(info: &BagInfo) -> anyhow::Result<serde_json::Value> {
    let mut value = serde_json::to_value(info)?;
    let iso = |ns: Option<u64>| ns.map(iso8601_utc);
    value["start_iso"] = iso(info.start_ns).into();
    value["end_iso"] = iso(info.end_ns).into();
    value["duration_s"] = (info.duration_ns as f64 * 1e-9).into();
    if let Some(topics) = value["topics"].as_array_mut() {
        for (topic, stats) in topics.iter_mut().zip(&info.topics) {
            topic["frequency_hz"] = stats.frequency_hz().into();
        }
    }
    Ok(value)
}

/// The text of `bag info`, laid out like `ros2 bag info`.
pub fn info_text(info: &BagInfo) -> String {
    const W: usize = 19;
    let mut s = String::new();
    let mut line = |label: &str, value: &str| {
        let label = if label.is_empty() {
            String::new()
        } else {
            format!("{label}:")
        };
        let _ = writeln!(s, "{label:<W$}{value}");
    };
    let base = info.path.as_path();
    for (i, file) in info.files.iter().enumerate() {
        // Folder bags list their files relative to the folder; a bare file by name.
        let name = match file.path.strip_prefix(base) {
            Ok(rel) if !rel.as_os_str().is_empty() => rel,
            _ => file.path.file_name().map_or(file.path.as_path(), Path::new),
        };
        let value = format!("{} ({})", name.display(), human_size(file.size_bytes));
        line(if i == 0 { "Files" } else { "" }, &value);
    }
    line("Bag size", &human_size(info.size_bytes));
    line("Storage id", &info.storage_identifier);
    if let Some(distro) = &info.ros_distro {
        line("ROS distro", distro);
    }
    let compression = if info.compression.is_empty() {
        "-".to_string()
    } else {
        info.compression.join(", ")
    };
    line("Chunk compression", &compression);
    line("Duration", &format!("{}s", seconds(info.duration_ns)));
    let time = |ns: Option<u64>| match ns {
        Some(ns) => format!("{} ({})", iso8601_utc(ns), seconds(ns)),
        None => "-".to_string(),
    };
    line("Start", &time(info.start_ns));
    line("End", &time(info.end_ns));
    line("Messages", &info.message_count.to_string());
    let name_w = info
        .topics
        .iter()
        .map(|t| t.topic.name.len())
        .max()
        .unwrap_or(0);
    let type_w = info
        .topics
        .iter()
        .map(|t| t.topic.type_name.len())
        .max()
        .unwrap_or(0);
    let count_w = info
        .topics
        .iter()
        .map(|t| t.topic.message_count.to_string().len())
        .max()
        .unwrap_or(0);
    if info.topics.is_empty() {
        line("Topic information", "-");
    }
    for (i, t) in info.topics.iter().enumerate() {
        let hz = t
            .frequency_hz()
            .map_or("-".to_string(), |hz| format!("{hz:.3} Hz"));
        let value = format!(
            "Topic: {:<name_w$} | Type: {:<type_w$} | Count: {:>count_w$} | Frequency: {hz:>12} | \
             Serialization Format: {}",
            t.topic.name, t.topic.type_name, t.topic.message_count, t.topic.serialization_format
        );
        line(if i == 0 { "Topic information" } else { "" }, &value);
    }
    if info.metadata.is_empty() {
        line("Metadata", "-");
    }
    for (i, m) in info.metadata.iter().enumerate() {
        let entries: Vec<String> = m
            .entries
            .iter()
            .map(|(k, v)| format!("{k}={}", shorten(v, 60)))
            .collect();
        line(
            if i == 0 { "Metadata" } else { "" },
            &format!("{}: {}", m.name, entries.join(", ")),
        );
    }
    s
}

/// `1700000000.100000000`: seconds with nanosecond digits.
fn seconds(ns: u64) -> String {
    format!("{}.{:09}", ns / 1_000_000_000, ns % 1_000_000_000)
}

/// `2023-11-14T22:13:20.100000000Z`.
pub fn iso8601_utc(ns: u64) -> String {
    let (secs, nanos) = (ns / 1_000_000_000, (ns % 1_000_000_000) as u32);
    // Every u64 of nanoseconds (up to the year 2554) is within chrono's range.
    chrono::DateTime::from_timestamp(secs as i64, nanos).map_or_else(
        || format!("{ns} ns"),
        |t| t.to_rfc3339_opts(chrono::SecondsFormat::Nanos, true),
    )
}

/// `512 B`, `1.5 KiB`, `3.0 GiB` (binary units, one decimal).
fn human_size(bytes: u64) -> String {
    bytesize::ByteSize(bytes).display().iec().to_string()
}

fn shorten(text: &str, max_chars: usize) -> String {
    let one_line = text.replace('\n', "\\n");
    if one_line.chars().count() <= max_chars {
        return one_line;
    }
    let head: String = one_line.chars().take(max_chars).collect();
    format!("{head}... ({} bytes)", text.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iso_dates() {
        assert_eq!(iso8601_utc(0), "1970-01-01T00:00:00.000000000Z");
        assert_eq!(
            iso8601_utc(1_700_000_000_100_000_001),
            "2023-11-14T22:13:20.100000001Z"
        );
        assert_eq!(
            iso8601_utc(951_782_400_000_000_000),
            "2000-02-29T00:00:00.000000000Z"
        );
        assert_eq!(
            iso8601_utc(4_102_444_799_000_000_000),
            "2099-12-31T23:59:59.000000000Z"
        );
    }

    #[test]
    fn sizes_and_shortening() {
        assert_eq!(human_size(512), "512 B");
        assert_eq!(human_size(1536), "1.5 KiB");
        assert_eq!(human_size(3 << 30), "3.0 GiB");
        assert_eq!(shorten("a\nb", 10), "a\\nb");
        assert_eq!(
            shorten(&"x".repeat(70), 60),
            format!("{}... (70 bytes)", "x".repeat(60))
        );
    }
}
