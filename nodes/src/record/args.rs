//! The options of `macfn record` (clap) and how they map onto the recorder core's
//! [`RecordOptions`]: sizes with units, durations in seconds, 0 for "no limit".

use std::{path::PathBuf, time::Duration};

use macfn_bags::{record::RecordOptions, Compression, WriterOptions};
use macfn_msgs::contract::Contract;

/// Options of `macfn record`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    /// Directory for the MCAP files (created if missing): one rosbag2 bag directory, its
    /// `metadata.yaml` listing the closed files (`ros2 bag info DIR`, rosbags `Reader(DIR)`).
    #[arg(long, default_value = "bags")]
    pub out: PathBuf,
    /// File name prefix; files are `<prefix>_<NNN>.mcap`, the drop report `<prefix>_drops.json`
    /// (`<prefix>_drops_<NNN>.json` when this recorder's first file NNN follows earlier ones).
    /// Numbering starts after the highest `<prefix>_<NNN>.mcap` already in --out, so a
    /// recorder started again on the same directory adds files and overwrites none.
    #[arg(long, default_value = "run")]
    pub prefix: String,
    /// Chunk compression.
    #[arg(long, value_enum, default_value_t = CompressionArg::Zstd)]
    pub compression: CompressionArg,
    /// Chunk size in bytes (a chunk is the unit that survives a hard kill).
    #[arg(long, default_value_t = 256 * 1024)]
    pub chunk_size: u64,
    /// Finish the open chunk when no message arrived for this many ms (0: only by size and
    /// at episode ends).
    #[arg(long, default_value_t = 1000)]
    pub flush_idle_ms: u64,
    /// Start a new file once the open one holds this many bytes (rosbag2's option name).
    /// Plain bytes or with a unit: `64MiB`, `512KiB`, `1GiB` (powers of 1024), `500kB`, `20MB`,
    /// `1GB` (powers of 1000). 0: no limit.
    ///
    /// The size is the file's size on disk plus the uncompressed bytes of its open chunk (the
    /// summary and index written at close come on top). With
    /// a bridge running (episode events seen), the file is split at the first episode end
    /// after the limit is passed, so no episode is cut across two files (a replay-buffer reader
    /// reads complete episodes per file): a file exceeds the limit by up to one episode. With
    /// no episodes (no bridge), it is split at the limit itself, right after the message that
    /// passed it. The next
    /// file gets the next index, starts again with the newest latched messages (task,
    /// policies, statuses), and the closed one is announced on /macfn/bag as
    /// `closed {path, closed_by: "split", messages}` (not at the end of a command; a
    /// command's last file is announced with `closed_by: "command"` and its number).
    #[arg(long, value_name = "BYTES", value_parser = parse_size, default_value = "0")]
    pub max_bag_size: u64,
    /// Start a new file once the open one has been recorded for this many seconds, wall
    /// clock (log time; decimals allowed; rosbag2's option name). 0: no limit.
    ///
    /// Split at the first episode end after the limit is passed, or with no episodes at the
    /// first message after it; as for --max-bag-size.
    #[arg(long, value_name = "SECONDS", value_parser = parse_seconds, default_value = "0")]
    pub max_bag_duration: f64,
    /// Record only these topics (comma-separated), instead of every topic of the contract:
    /// contract topics by name (`/agent_0/observation`), extra topics as `NAME:TYPE` with
    /// TYPE one of std_msgs/msg/String, sensor_msgs/msg/JointState, rosgraph_msgs/msg/Clock,
    /// std_msgs/msg/UInt8MultiArray. The task and episode topics are always read (rotation
    /// needs them) but written only if listed.
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum CompressionArg {
    Zstd,
    None,
}

impl RecordArgs {
    /// The recording's options: these arguments with the contract's QoS depth and step.
    pub fn options(&self, c: &Contract) -> RecordOptions {
        RecordOptions {
            out: self.out.clone(),
            prefix: self.prefix.clone(),
            writer: WriterOptions {
                compression: match self.compression {
                    CompressionArg::Zstd => Compression::Zstd,
                    CompressionArg::None => Compression::None,
                },
                chunk_size: self.chunk_size,
            },
            max_bytes: (self.max_bag_size > 0).then_some(self.max_bag_size),
            max_duration: (self.max_bag_duration > 0.0).then(|| Duration::from_secs_f64(self.max_bag_duration)),
            flush_idle: (self.flush_idle_ms > 0).then(|| Duration::from_millis(self.flush_idle_ms)),
            depth: u32::try_from(c.qos.depth).unwrap_or(u32::MAX),
            step_ns: i64::from(c.time.step_ns),
        }
    }
}

/// Parses `--max-bag-size`: bytes, or a number with a unit `B`, `kB`/`KB`, `MB`, `GB`, `TB`
/// (powers of 1000), `KiB`, `MiB`, `GiB`, `TiB` (powers of 1024); unit letters in any case.
pub fn parse_size(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let split = t.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(t.len());
    let (num, unit) = (&t[..split], t[split..].trim());
    let bad = || format!("{s:?}: not a size (a number of bytes, optionally with a unit: 64MiB, 500kB)");
    if num.is_empty() {
        return Err(bad());
    }
    let factor: u64 = match unit.to_ascii_lowercase().as_str() {
        "" | "b" => 1,
        "kb" => 1_000,
        "mb" => 1_000_000,
        "gb" => 1_000_000_000,
        "tb" => 1_000_000_000_000,
        "kib" => 1 << 10,
        "mib" => 1 << 20,
        "gib" => 1 << 30,
        "tib" => 1 << 40,
        _ => return Err(format!("{s:?}: unknown unit {unit:?} (use bytes, kB, MB, GB, KiB, MiB or GiB)")),
    };
    if let Ok(n) = num.parse::<u64>() {
        return n.checked_mul(factor).ok_or_else(|| format!("{s:?}: too large"));
    }
    let x: f64 = num.parse().map_err(|_| bad())?;
    let bytes = (x * factor as f64).round();
    if !bytes.is_finite() || bytes >= u64::MAX as f64 {
        return Err(format!("{s:?}: too large"));
    }
    Ok(bytes as u64)
}

/// Parses `--max-bag-duration`: non-negative seconds, decimals allowed.
pub fn parse_seconds(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if (0.0..1e12).contains(&x) => Ok(x),
        _ => Err(format!("{s:?}: not a duration in seconds (a number >= 0, e.g. 600 or 0.5)")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_si_and_iec_units() {
        assert_eq!(parse_size("0"), Ok(0));
        assert_eq!(parse_size("4096"), Ok(4096));
        assert_eq!(parse_size("64MiB"), Ok(64 << 20));
        assert_eq!(parse_size("64 mib"), Ok(64 << 20));
        assert_eq!(parse_size("512KiB"), Ok(512 << 10));
        assert_eq!(parse_size("1GiB"), Ok(1 << 30));
        assert_eq!(parse_size("500kB"), Ok(500_000));
        assert_eq!(parse_size("20MB"), Ok(20_000_000));
        assert_eq!(parse_size("1.5GB"), Ok(1_500_000_000));
        assert_eq!(parse_size("1.5KiB"), Ok(1536));
        assert_eq!(parse_size("10B"), Ok(10));
        assert!(parse_size("64XB").unwrap_err().contains("unknown unit"));
        assert!(parse_size("MiB").unwrap_err().contains("not a size"));
        assert!(parse_size("-5").unwrap_err().contains("not a size"));
        assert!(parse_size("1.2.3MB").unwrap_err().contains("not a size"));
        assert!(parse_size("20000000TiB").unwrap_err().contains("too large"));
        assert!(parse_size("99999999999999999999").unwrap_err().contains("too large"));
    }

    #[test]
    fn durations_parse_as_seconds() {
        assert_eq!(parse_seconds("600"), Ok(600.0));
        assert_eq!(parse_seconds("0.5"), Ok(0.5));
        assert_eq!(parse_seconds("0"), Ok(0.0));
        assert!(parse_seconds("-1").is_err());
        assert!(parse_seconds("inf").is_err());
        assert!(parse_seconds("10s").is_err());
    }
}
