//! The reader never panics: random bytes, every truncation and byte flips of a small
//! valid bag go through bag_info and read_dataset and come back as Ok or Err.

use std::path::Path;

use crate::testing::{Fate, SyntheticEpisode as E, SyntheticRun};
use crate::{bag_info_bytes, read_bag_bytes, Compression, ReadOptions, WriterOptions};

/// xorshift64*, enough for test noise.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
}

/// Runs both readers on `bytes` (in memory: the file readers only add `std::fs::read`);
/// returns (info ok, dataset episodes if ok).
fn probe(path: &Path, bytes: &[u8]) -> (bool, Option<usize>) {
    let info = bag_info_bytes(path, bytes);
    if let Err(e) = &info {
        assert!(e.to_string().contains("probe.mcap"), "error does not name the file: {e}");
    }
    let ds = read_bag_bytes(path, bytes, &ReadOptions::default());
    (info.is_ok(), ds.ok().map(|d| d.episodes.len()))
}

fn small_bag(dir: &Path, compression: Compression) -> Vec<u8> {
    let path = dir.join(format!("small_{compression:?}.mcap"));
    let mut run = SyntheticRun::new(1, vec![E::complete(2), E::with(1, Fate::Aborted), E::complete(1)]);
    run.writer = WriterOptions { compression, chunk_size: 300 };
    run.write(&path).unwrap();
    std::fs::read(&path).unwrap()
}

#[test]
fn every_truncation_of_a_small_bag() {
    let dir = tempfile::tempdir().unwrap();
    let probe_path = dir.path().join("probe.mcap");
    for compression in [Compression::Zstd, Compression::None] {
        let bag = small_bag(dir.path(), compression);
        assert_eq!(probe(&probe_path, &bag), (true, Some(2)));
        // Every prefix of the uncompressed bag, every other one of the zstd bag (time).
        let stride = if compression == Compression::None { 1 } else { 2 };
        let mut readable = 0;
        for len in (0..bag.len()).step_by(stride) {
            let (_, eps) = probe(&probe_path, &bag[..len]);
            if let Some(n) = eps {
                assert!(n <= 2);
                readable += 1;
            }
        }
        // Prefixes that end after the chunk holding the task still give a dataset.
        assert!(readable > bag.len() / stride / 4, "{compression:?}: only {readable} of {} prefixes readable", bag.len());
    }
}

#[test]
fn byte_flips_and_random_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let probe_path = dir.path().join("probe.mcap");
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    for compression in [Compression::Zstd, Compression::None] {
        let bag = small_bag(dir.path(), compression);
        for pos in (0..bag.len()).step_by(3) {
            let mut b = bag.clone();
            b[pos] ^= (rng.next() as u8) | 1;
            probe(&probe_path, &b);
        }
    }
    for round in 0..300 {
        let len = (rng.next() % 2048) as usize;
        let mut b: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
        if round % 2 == 0 {
            // Valid magic, garbage after it, to get past the first check.
            let n = b.len().min(8);
            b[..n].copy_from_slice(&mcap::MAGIC[..n]);
        }
        assert_eq!(probe(&probe_path, &b), (false, None));
    }
}

/// Set in the child process that reads the fuzz input under the address-space limit.
const LIMITED: &str = "MACFN_BAGS_TEST_UNDER_RLIMIT_AS";
/// The child's address-space limit (RLIMIT_AS, `ulimit -v`, in KiB). The test binary runs
/// in well under 100 MiB; the bug asked for about 4 GiB in one allocation.
const LIMIT_KIB: u64 = 512 * 1024;

/// Regression (found by fuzz/read_bag): a corrupt string length inside a summary record made
/// mcap's `Summary::read` allocate about 4 GiB. Reading it must fail or succeed with bounded
/// memory: this test runs itself again in a child process under RLIMIT_AS, where such an
/// allocation fails and aborts the child.
#[test]
fn fuzz_oom_string_length_in_summary_is_bounded() {
    let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/fuzz_oom_string_length_in_summary.mcap"));
    if std::env::var_os(LIMITED).is_some() {
        let bytes = std::fs::read(path).unwrap();
        let _ = crate::bag_info_bytes(path, &bytes);
        let _ = crate::read_bag_bytes(path, &bytes, &crate::ReadOptions::default());
        let _ = crate::read_messages_bytes(path, &bytes);
        println!("read the fuzz input under RLIMIT_AS");
        return;
    }
    // This test's name in the crate's test binary (its module path without the crate).
    let module = module_path!().split_once("::").map_or("", |(_, m)| m);
    let name = format!("{module}::fuzz_oom_string_length_in_summary_is_bounded");
    let out = std::process::Command::new("sh")
        .arg("-c")
        .arg(format!("ulimit -v {LIMIT_KIB} && exec \"$0\" \"$@\""))
        .arg(std::env::current_exe().unwrap())
        .args(["--exact", &name, "--test-threads", "1", "--nocapture"])
        .env(LIMITED, "1")
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "reading the fuzz input under a {LIMIT_KIB} KiB address-space limit failed ({}):\n{stdout}\n{stderr}", out.status);
    assert!(stdout.contains("read the fuzz input under RLIMIT_AS") && stdout.contains("1 passed"), "the child did not run the test:\n{stdout}\n{stderr}");
}

/// A malformed message some participant published on a topic the recorder writes (text that is
/// no JSON, JSON that is no payload, a task that does not validate, bytes that are no CDR) is in
/// the bag as it came: the reader skips and counts each one and builds the same episodes from
/// the well-formed messages; `bag info` says the same.
#[test]
fn malformed_messages_in_a_bag_are_skipped_counted_and_lose_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("strangers.mcap");
    let run = SyntheticRun::new(2, vec![E::complete(5), E::with(4, Fate::Aborted), E::complete(3)]);
    let (expected, strangers) = run.write_with_strangers(&path).unwrap();
    assert!(strangers > 20, "{strangers}");
    let ds = crate::read_dataset(std::slice::from_ref(&path)).unwrap();
    assert_eq!(ds.episodes, expected, "the same episodes as without the strangers");
    assert_eq!((ds.skipped_aborted, ds.skipped_incomplete), (1, 0));
    assert_eq!(ds.skipped_undecodable, strangers);
    assert!(ds.warnings.iter().any(|w| w.contains("/macfn/episode") && w.contains("did not decode and were skipped")), "{:?}", ds.warnings);
    let info = crate::bag_info(&path).unwrap();
    assert_eq!((info.episodes_complete, info.episodes_aborted, info.episodes_incomplete), (2, 1, 0));
    assert!(info.warnings.iter().any(|w| w.contains("/macfn/task")), "{:?}", info.warnings);
}
