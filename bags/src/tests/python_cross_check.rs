//! Runs `check_with_python_mcap.py` on a synthetic rosbag2 bag directory (two files and the
//! `metadata.yaml` the recorder writes) with a python that has `mcap`, `mcap-ros2-support`,
//! `rosbags` and rclpy: `MACFN_PYTHON`, else the workspace's `.venv/bin/python`. Both readers
//! decode every message, rosbags opens the directory, and the type hashes are rclpy's.
//! Without a python the test fails, unless the skip is asked for with `MACFN_SKIP_PYTHON=1`.

use std::path::PathBuf;

use crate::metadata::{read_metadata_yaml, write_metadata_yaml};
use crate::testing::{Fate, SyntheticEpisode as E, SyntheticRun};
use crate::BagMetadata;

/// The variable that lets a machine without the venv skip this check.
const SKIP_VAR: &str = "MACFN_SKIP_PYTHON";

fn python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("MACFN_PYTHON") {
        return Some(PathBuf::from(p));
    }
    let venv = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../.venv/bin/python"));
    venv.exists().then_some(venv)
}

#[test]
fn python_mcap_reads_our_bag() {
    let Some(python) = python() else {
        if std::env::var(SKIP_VAR).is_ok_and(|v| v == "1") {
            eprintln!("note: {SKIP_VAR}=1: skipping the Python mcap cross-check");
            return;
        }
        panic!("no python for the mcap cross-check: set MACFN_PYTHON (scripts/env.sh does), create .venv (scripts/setup.sh), or skip with {SKIP_VAR}=1");
    };
    assert!(python.exists(), "MACFN_PYTHON={} does not exist", python.display());
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bags");
    std::fs::create_dir(&bag).unwrap();
    let mut meta = BagMetadata::default();
    let first = SyntheticRun::new(2, vec![E::complete(3), E::with(2, Fate::Aborted), E::complete(1)]);
    let mut second = SyntheticRun::new(2, vec![E::complete(2)]);
    second.command = 2;
    second.first_episode = 3;
    for (k, run) in [first, second].iter().enumerate() {
        let (_, summary) = run.write_summarised(&bag.join(format!("run_{k:03}.mcap"))).unwrap();
        meta.add_file(&summary);
    }
    write_metadata_yaml(&bag, &meta).unwrap();
    assert_eq!(read_metadata_yaml(&bag).unwrap(), meta);
    let files = crate::bag_files(&bag).unwrap();
    assert_eq!(files, [bag.join("run_000.mcap"), bag.join("run_001.mcap")]);
    let infos: Vec<_> = files.iter().map(|f| crate::bag_info(f).unwrap()).collect();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/check_with_python_mcap.py");
    let out = std::process::Command::new(&python).arg(script).arg(&bag).args(macfn_msgs::schema::KNOWN_TYPES).output().expect("run python");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "python check failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    eprintln!("python: {v}");
    let mut ours = std::collections::BTreeMap::<String, u64>::new();
    for t in infos.iter().flat_map(|i| &i.topics) {
        *ours.entry(t.topic.clone()).or_default() += t.message_count;
    }
    ours.retain(|_, n| *n > 0);
    for reader in ["mcap", "rosbags"] {
        let theirs: std::collections::BTreeMap<String, u64> = serde_json::from_value(v[reader].clone()).unwrap();
        assert_eq!(theirs, ours, "{reader} per-topic counts");
    }
    // The hashes rclpy reports, for every type in the bag and every type we know, are ours.
    let hashes = v["hashes"].as_object().unwrap();
    assert_eq!(hashes.len(), macfn_msgs::schema::KNOWN_TYPES.len(), "{hashes:?}");
    for (t, h) in hashes {
        assert_eq!(h.as_str(), macfn_msgs::schema::type_hash_of(t), "{t}");
    }
    // Reading the directory is reading its files.
    let ds = crate::read_dataset(std::slice::from_ref(&bag)).unwrap();
    assert_eq!(ds.files, files);
    assert_eq!((ds.episodes.len(), ds.skipped_aborted), (3, 1));
}
