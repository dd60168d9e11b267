//! Runs `check_with_python_mcap.py` on a synthetic bag with a python that has the `mcap` and
//! `mcap-ros2-support` packages: `MACFN_PYTHON`, else the workspace's `.venv/bin/python`.
//! Without either the test fails, unless the skip is asked for with `MACFN_SKIP_PYTHON=1`.

use std::path::PathBuf;

use macfn_bags::testing::{write_synthetic_run, Fate, SyntheticEpisode as E};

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
    let path = dir.path().join("cross.mcap");
    write_synthetic_run(&path, 2, &[E::complete(3), E::with(2, Fate::Aborted), E::complete(1)]).unwrap();
    let info = macfn_bags::bag_info(&path).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/check_with_python_mcap.py");
    let out = std::process::Command::new(&python).arg(script).arg(&path).output().expect("run python");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "python check failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let counts: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    eprintln!("python counts: {counts}");
    let topics = counts.as_object().map(|o| o.len()).unwrap_or(0);
    assert_eq!(topics, info.topics.iter().filter(|t| t.message_count > 0).count(), "topics with messages: {counts} vs {info}");
    for t in &info.topics {
        if t.message_count > 0 {
            assert_eq!(counts[&t.topic].as_u64(), Some(t.message_count), "topic {}", t.topic);
        }
    }
}
