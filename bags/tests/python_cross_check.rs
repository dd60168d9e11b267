//! Runs `check_with_python_mcap.py` on a synthetic bag when `MACFN_PYTHON` names a python
//! with the `mcap` and `mcap-ros2-support` packages; otherwise prints a note and passes.

use macfn_bags::testing::{write_synthetic_run, Fate, SyntheticEpisode as E};

#[test]
fn python_mcap_reads_our_bag() {
    let Some(python) = std::env::var_os("MACFN_PYTHON") else {
        eprintln!("note: MACFN_PYTHON not set; skipping the Python mcap cross-check");
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cross.mcap");
    write_synthetic_run(&path, 2, &[E::complete(3), E::with(2, Fate::Aborted), E::complete(1)]).unwrap();
    let info = macfn_bags::bag_info(&path).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/check_with_python_mcap.py");
    let out = std::process::Command::new(python).arg(script).arg(&path).output().expect("run python");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "python check failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let counts: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    eprintln!("python counts: {counts}");
    for t in &info.topics {
        assert_eq!(counts[&t.topic].as_u64(), Some(t.message_count), "topic {}", t.topic);
    }
}
