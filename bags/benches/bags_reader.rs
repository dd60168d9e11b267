//! Reader throughput: writes a synthetic run (`--episodes` x `--steps`, `--agents` agents)
//! through [`BagWriter`] like the recorder, then times [`read_dataset`] on it (best of
//! `--repeat`) and prints one JSON line. Driven by `benches/bags_reader.py`, which also times
//! the Python `mcap` reader on the same file.
//!
//! `cargo bench -p macfn-bags --bench bags_reader -- --out F.mcap [--episodes 4000]
//! [--steps 25] [--agents 2] [--repeat 3] [--compression zstd|none]`

use std::path::PathBuf;
use std::time::Instant;

use macfn_bags::testing::{SyntheticEpisode, SyntheticRun};
use macfn_bags::{read_dataset, Compression, WriterOptions};

fn main() {
    let mut out = PathBuf::from("target/bags_reader_bench.mcap");
    let (mut episodes, mut steps, mut agents, mut repeat) = (4000usize, 25usize, 2usize, 3usize);
    let mut compression = Compression::Zstd;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--out" => out = PathBuf::from(val()),
            "--episodes" => episodes = val().parse().expect("--episodes N"),
            "--steps" => steps = val().parse().expect("--steps N"),
            "--agents" => agents = val().parse().expect("--agents N"),
            "--repeat" => repeat = val().parse().expect("--repeat N"),
            "--compression" => {
                compression = match val().as_str() {
                    "none" => Compression::None,
                    _ => Compression::Zstd,
                }
            }
            "--bench" => {}
            other => panic!("unknown argument {other}"),
        }
    }
    let mut run = SyntheticRun::new(agents, vec![SyntheticEpisode::complete(steps); episodes]);
    run.task.episode_len = steps;
    run.writer = WriterOptions { compression, ..WriterOptions::default() };
    let t = Instant::now();
    run.write(&out).expect("write the synthetic bag");
    let write_s = t.elapsed().as_secs_f64();
    let bytes = std::fs::metadata(&out).expect("bag written").len();
    let mut best = f64::INFINITY;
    let mut messages = 0u64;
    for _ in 0..repeat.max(1) {
        let t = Instant::now();
        let ds = read_dataset(std::slice::from_ref(&out)).expect("read the bag");
        best = best.min(t.elapsed().as_secs_f64());
        assert_eq!(ds.episodes.len(), episodes, "every episode complete: {:?}", ds.warnings.first());
        messages = macfn_bags::bag_info(&out).expect("info").message_count;
    }
    let transitions = (episodes * steps) as f64;
    println!(
        "{}",
        serde_json::json!({
            "file": out.display().to_string(), "bytes": bytes, "episodes": episodes, "steps": steps,
            "agents": agents, "messages": messages, "transitions": episodes * steps, "write_s": write_s,
            "read_s": best, "episodes_per_s": episodes as f64 / best, "transitions_per_s": transitions / best,
            "messages_per_s": messages as f64 / best, "bytes_per_transition": bytes as f64 / transitions,
        })
    );
}
