//! Map files: a vector map read from a Lanelet2 `.osm` file or from a bag, and written
//! as a map bag (`v2xpnp map import`): an MCAP file with one `/map/vector` message,
//! transient-local, at log time 0, which `v2xpnp play`, the map node (`map_node`) and
//! [`load`] read like a scenario bag's map.

use std::path::Path;

use anyhow::{bail, Context as _};
use v2xpnp_msgs::v2xpnp_msgs::VectorMap;
use v2xpnp_ros::{topics, Qos};
use v2xpnp_rosbag::{BagReader, BagWriter, WriterOptions};

use crate::lanelet2;

/// Whether `path` names a Lanelet2 file (extension `.osm`, any case).
pub fn is_lanelet2(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("osm"))
}

/// The map id of an imported file: its stem (`town.osm` -> `town`).
pub fn default_map_id(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "lanelet2".into())
}

/// The vector map of `path`: a Lanelet2 `.osm` file (imported, map id its stem), else
/// a bag (`.mcap` or rosbag2 folder) with a `/map/vector` message (its first).
///
/// # Errors
///
/// Naming the file: it cannot be read or parsed, or the bag has no map.
pub fn load(path: &Path) -> anyhow::Result<VectorMap> {
    if is_lanelet2(path) {
        return Ok(lanelet2::import(path, &default_map_id(path))?);
    }
    let reader = BagReader::open(path).with_context(|| {
        format!(
            "{}: not a Lanelet2 .osm file nor a readable bag",
            path.display()
        )
    })?;
    match crate::read::vector_map(&reader, None)
        .with_context(|| format!("{}: cannot read {}", path.display(), topics::MAP))?
    {
        Some(map) => Ok(map),
        None => bail!("{}: the bag has no {} message", path.display(), topics::MAP),
    }
}

/// Writes `map` as a map bag at `out` (an `.mcap` file, which must not exist): one
/// `/map/vector` message, transient-local, logged at the map's stamp.
///
/// # Errors
///
/// Naming `out`.
pub fn write_bag(out: &Path, map: &VectorMap) -> anyhow::Result<()> {
    let ctx = || format!("cannot write the map bag {}", out.display());
    let mut w = BagWriter::create_file(out, WriterOptions::default()).with_context(ctx)?;
    w.add_topic::<VectorMap>(topics::MAP, &Qos::transient_local())
        .with_context(ctx)?;
    let t = u64::try_from(map.header.stamp.sec).unwrap_or(0) * 1_000_000_000
        + u64::from(map.header.stamp.nanosec);
    w.write(topics::MAP, t, map).with_context(ctx)?;
    w.finish().with_context(ctx)?;
    Ok(())
}
