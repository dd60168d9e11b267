//! The wire fixtures shared with the Python bridge (`msgs/tests/data/`, README there):
//! every `<kind>_<case>.json` parses with its `payload` type and re-encodes to the same
//! JSON value (to the same bytes for the payloads Rust sends); every `bad_<kind>_*.json`
//! is refused. `sim_bridge/tests/test_payload.py` reads the same files.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::payload::{self, ActMode, AgentStatus, Arena, BagEvent, ClosedBy, Command, Diversity, EpisodeEvent, EpisodeStatus, TaskInfo};
use crate::Task;
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::Value;

/// Fields the bridge adds to `command_done` that `EpisodeEvent` ignores (and so drops).
const BRIDGE_ONLY_COMMAND_DONE: [&str; 4] = ["rejected", "stale", "duplicate", "timing"];

/// The fixtures that must exist (a missing file fails here, not silently).
const REQUIRED: [&str; 16] = [
    "task_point-robot.json",
    "task_robot-navigation-sparse.json",
    "task_food-collection-sparse.json",
    "task_reacher-2x1-sparse.json",
    "command_run_sample.json",
    "command_run_greedy.json",
    "command_shutdown.json",
    "episode_start.json",
    "episode_end_complete.json",
    "episode_end_aborted.json",
    "episode_command_done.json",
    "bag_ready.json",
    "bag_closed_by_command.json",
    "bag_closed_by_command_without_splits.json",
    "bag_closed_by_split.json",
    "status_agent.json",
];

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data")
}

/// Every `.json` file of the data directory: name -> text.
fn fixtures() -> BTreeMap<String, String> {
    let dir = data_dir();
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display())) {
        let path = entry.expect("directory entry").path();
        let name = path.file_name().and_then(|n| n.to_str()).expect("UTF-8 file name").to_owned();
        if name.ends_with(".json") {
            let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
            out.insert(name, text);
        }
    }
    out
}

fn kind(name: &str) -> &str {
    name.trim_start_matches("bad_").split('_').next().unwrap_or("")
}

/// Parses `text` as a `T` and re-encodes it.
fn round_trip<T: DeserializeOwned + Serialize>(name: &str, text: &str) -> Result<String, String> {
    payload::parse::<T>(name, "fixture", text).map(|v| payload::to_json(&v)).map_err(|e| e.to_string())
}

fn round_trip_kind(name: &str, text: &str) -> Result<String, String> {
    match kind(name) {
        // The validated Task (TaskInfo with its optional arena and diversity).
        "task" => round_trip::<Task>(name, text),
        "command" => round_trip::<Command>(name, text),
        "episode" => round_trip::<EpisodeEvent>(name, text),
        "bag" => round_trip::<BagEvent>(name, text),
        "status" => round_trip::<AgentStatus>(name, text),
        k => panic!("{name}: unknown fixture kind {k:?} (task, command, episode, bag, status)"),
    }
}

fn value(name: &str, text: &str) -> Value {
    serde_json::from_str(text).unwrap_or_else(|e| panic!("{name} is not JSON: {e}"))
}

#[test]
fn every_fixture_parses_and_re_encodes_to_the_same_json() {
    let all = fixtures();
    for name in REQUIRED {
        assert!(all.contains_key(name), "{name} is missing from {}", data_dir().display());
    }
    let mut checked = 0;
    for (name, text) in all.iter().filter(|(n, _)| !n.starts_with("bad_")) {
        let line = text.strip_suffix('\n').unwrap_or_else(|| panic!("{name}: the file ends with one newline after the payload"));
        let again = round_trip_kind(name, line).unwrap_or_else(|e| panic!("{name} was refused: {e}"));
        let mut expected = value(name, line);
        if expected.get("event").and_then(Value::as_str) == Some("command_done") {
            let obj = expected.as_object_mut().expect("an object");
            for k in BRIDGE_ONLY_COMMAND_DONE {
                assert!(obj.remove(k).is_some(), "{name}: the bridge always sends {k}");
            }
        }
        assert_eq!(value(name, &again), expected, "{name}: re-encoded as {again}");
        if matches!(kind(name), "command" | "bag" | "status") {
            assert_eq!(again, line, "{name}: Rust sends these; the file is serde_json's text byte for byte");
        }
        checked += 1;
    }
    assert!(checked >= REQUIRED.len());
}

#[test]
fn every_bad_fixture_is_refused() {
    let bad: Vec<_> = fixtures().into_iter().filter(|(n, _)| n.starts_with("bad_")).collect();
    assert!(bad.len() >= 20, "only {} bad fixtures", bad.len());
    for kind_name in ["task", "command", "episode", "bag", "status"] {
        assert!(bad.iter().any(|(n, _)| kind(n) == kind_name), "no bad fixture of kind {kind_name}");
    }
    for (name, text) in &bad {
        let line = text.trim_end_matches('\n');
        if let Ok(json) = round_trip_kind(name, line) {
            panic!("{name} was accepted, as {json}");
        }
    }
}

fn read<T: DeserializeOwned>(name: &str) -> T {
    let text = fixtures().remove(name).unwrap_or_else(|| panic!("{name} is missing"));
    payload::parse(name, "fixture", &text).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn the_fixtures_mean_what_their_names_say() {
    // Point robots carry their field (x and y are observation entries 0 and 1); the others do not.
    let field = Some(Arena { position: [0, 1], bounds: [-1.0, 13.0], proportional_target: true });
    for task in ["point-robot", "robot-navigation-sparse"] {
        let info: TaskInfo = read(&format!("task_{task}.json"));
        assert_eq!((info.task.as_str(), &info.arena), (task, &field));
        assert!(info.obs_labels.iter().all(|l| l[0] == "x" && l[1] == "y"), "{task}: {:?}", info.obs_labels);
    }
    for task in ["food-collection-sparse", "reacher-2x1-sparse"] {
        assert_eq!(read::<TaskInfo>(&format!("task_{task}.json")).arena, None, "{task}");
    }
    // The MPE tasks carry their distinctive-trajectory rule (sim_bridge/README.md); the others do not.
    let diversity = |task: &str| read::<Task>(&format!("task_{task}.json")).diversity().copied();
    assert_eq!(diversity("food-collection-sparse"), Some(Diversity { valid_return: 2.0, distance: 2.0 }));
    for task in ["point-robot", "robot-navigation-sparse", "reacher-2x1-sparse"] {
        assert_eq!(diversity(task), None, "{task}");
    }
    assert_eq!(read::<Command>("command_run_greedy.json"), Command::Run { command: 4, episodes: 8, mode: ActMode::Greedy });
    assert_eq!(read::<Command>("command_shutdown.json"), Command::Shutdown { command: 5 });
    match read::<EpisodeEvent>("episode_end_aborted.json") {
        EpisodeEvent::End { status: EpisodeStatus::Aborted, steps: 3, reason, .. } => assert!(reason.contains("agent(s) 1 at step 3"), "{reason}"),
        e => panic!("not an aborted end: {e:?}"),
    }
    match read::<BagEvent>("bag_closed_by_split.json") {
        BagEvent::Closed { closed_by: ClosedBy::Split, command: None, split_files, .. } => assert!(split_files.is_empty()),
        e => panic!("not a split close: {e:?}"),
    }
    match read::<BagEvent>("bag_closed_by_command.json") {
        BagEvent::Closed { closed_by: ClosedBy::Command, command: Some(2), split_files, .. } => assert_eq!(split_files.len(), 2),
        e => panic!("not a command close with splits: {e:?}"),
    }
}
