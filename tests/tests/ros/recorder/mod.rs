//! The recorder (`macfn record`) as a black box over real DDS: the scenario player
//! (tests/py/player.py) plays every writer of a run on the contract's topics, the recorder
//! writes it, and the bags are read back with macfn_bags and with the Python `mcap` +
//! `mcap-ros2-support` readers (tests/py/recorder_dump.py). Every decoded message is
//! compared with what was published. Each test has its own domain (tests/domains.toml).
//!
//! `play` builds the runs, `check` reads the files back; `signals` stops the recorder in
//! three ways, `split` splits its files by size and duration.

mod check;
mod play;
mod signals;
mod split;

use std::{
    collections::BTreeMap,
    path::{Path, PathBuf},
};

use anyhow::{bail, Result};
use macfn_bags::{bag_info, read_dataset, Error as BagError};
use macfn_tests::{domain, Report, Run, Scenario};
use serde_json::{json, Value};

use check::{bag_files, check_file, check_python_agrees, check_split_events, check_split_files, file, python_dump, wall_ns};
use play::{blob, task, value, Play, U8};

/// The recorder of one test in its own domain, and the player that plays the run.
pub struct Recording {
    pub run: Run,
    pub domain: u16,
}

impl Recording {
    pub fn new(name: &str, domain_name: &str) -> Result<Self> {
        Ok(Self { run: Run::new(name)?, domain: domain(domain_name)? })
    }

    pub fn dir(&self) -> &Path {
        self.run.dir()
    }

    pub fn bags(&self) -> PathBuf {
        self.run.dir().join("bags")
    }

    /// Starts `macfn record --out <dir>/bags <extra>`.
    pub fn record(&mut self, extra: &[&str]) -> Result<()> {
        let out = self.bags().display().to_string();
        let args: Vec<&str> = ["record", "--out", out.as_str()].into_iter().chain(extra.iter().copied()).collect();
        self.run.macfn("recorder", self.domain, &args)
    }

    pub fn log(&self) -> String {
        self.run.log("recorder")
    }

    /// Sends SIG`sig` to the recorder; returns its exit code.
    pub fn stop(&mut self, sig: &str) -> Result<i32> {
        self.run.stop("recorder", sig)
    }

    /// Plays `ops` as every writer of a 2-agent run.
    pub fn play(&mut self, ops: &[Value], on_signal: impl FnMut(&mut Run, &str) -> Result<()>) -> Result<Report> {
        let mut s = Scenario::run_side(self.domain, 2);
        s.ops = ops.to_vec();
        self.run.play(&s, on_signal)
    }

    pub fn no_signal(_: &mut Run, label: &str) -> Result<()> {
        bail!("unexpected signal {label}")
    }
}

/// Round trip: a run of two commands (a complete and an aborted episode, then one more
/// complete episode, a policy and a status update in between) recorded over DDS into three
/// files (rotation after each command_done, SIGINT at the end); every message of every file
/// decoded by macfn_bags and by the Python readers equals what was published.
#[test]
fn round_trip_every_message_over_dds_and_python_agrees() -> Result<()> {
    let mut p = Recording::new("recorder-roundtrip", "recorder_roundtrip")?;
    let t0 = wall_ns();
    p.record(&["--chunk-size", "8192"])?;
    let mut play = Play::default();
    play.prologue();
    play.string("/macfn/command", &json!({"op": "run", "command": 1, "episodes": 2, "mode": "sample"}));
    let r1 = play.episode(1, 1, 1, 8, None);
    play.episode(1, 2, 2, 8, Some(3));
    play.command_done(1, 2, 1, vec![r1]);
    play.op(json!({"op": "wait_closed", "command": 1}));
    play.rotate();
    play.put("/agent_0/policy", U8, json!({"hex": blob(9, 2500)}));
    play.string("/agent_0/status", &json!({"agent": 0, "received_version": 2, "running_version": 2, "rejected": 0}));
    play.string("/macfn/command", &json!({"op": "run", "command": 2, "episodes": 1, "mode": "greedy"}));
    let r3 = play.episode(2, 3, 3, 5, None);
    play.command_done(2, 1, 0, vec![r3]);
    play.op(json!({"op": "wait_closed", "command": 2}));
    play.rotate();
    let report = p.play(&play.ops, Recording::no_signal)?;
    let code = p.stop("INT")?;
    let log = p.log();
    assert_eq!(code, 0, "recorder exit code:\n{log}");
    assert!(log.contains("drop report: no messages missed"), "{log}");
    let window = (t0, wall_ns());

    let files: Vec<PathBuf> = (0..3).map(|f| file(&p.bags(), f)).collect();
    let mut listed: Vec<String> = std::fs::read_dir(p.bags())?.map(|e| Ok(e?.file_name().to_string_lossy().into_owned())).collect::<Result<_>>()?;
    listed.sort();
    assert_eq!(listed, ["metadata.yaml", "run_000.mcap", "run_001.mcap", "run_002.mcap", "run_drops.json"]);
    assert_eq!(macfn_bags::bag_files(&p.bags())?, files, "metadata.yaml lists the three files");
    let drops: Value = serde_json::from_slice(&std::fs::read(p.bags().join("run_drops.json"))?)?;
    assert_eq!(drops["missing"], 0, "{drops}");
    // Each published message received once (the re-written latched ones are not received again).
    let sent = play.ops.iter().filter(|o| o["op"] == "pub").count() as u64;
    assert_eq!(drops["received"].as_u64(), Some(sent), "{drops}");

    let py = python_dump(&files)?;
    let mut counts = Vec::new();
    for (f, path) in files.iter().enumerate() {
        let expected = play.expected(f);
        let ours = check_file(path, &expected, window, false)?;
        check_python_agrees(&py, path, &ours)?;
        let info = bag_info(path)?;
        assert!(info.closed_properly, "{info}");
        let info_counts: BTreeMap<String, u64> = info.topics.iter().map(|t| (t.topic.clone(), t.message_count)).collect();
        let want_counts: BTreeMap<String, u64> = expected.iter().map(|(t, v)| (t.clone(), v.len() as u64)).collect();
        // Channels exist for every contract topic; those without messages count 0.
        assert_eq!(info_counts.into_iter().filter(|(_, n)| *n > 0).collect::<BTreeMap<_, _>>(), want_counts, "{info}");
        counts.push(ours.len() as u64);
        let eps = [(1, 1, 0), (1, 0, 0), (0, 0, 0)][f];
        assert_eq!((info.episodes_complete, info.episodes_aborted, info.episodes_incomplete), eps, "{info}");
    }
    // BagEvents: ready for the first file, closed for the first two with their message counts.
    let ev = report.bag_events(p.domain);
    let s = |f: usize| file(&p.bags(), f).display().to_string();
    assert_eq!(ev.first(), Some(&json!({"event": "ready", "file": s(0)})), "{ev:?}");
    assert!(ev.contains(&json!({"event": "closed", "path": s(0), "closed_by": "command", "command": 1, "messages": counts[0]})), "{ev:?}");
    assert!(ev.contains(&json!({"event": "closed", "path": s(1), "closed_by": "command", "command": 2, "messages": counts[1]})), "{ev:?}");

    // The episode reader over the files: episodes 1 and 3 with the published values.
    let ds = read_dataset(&files)?;
    assert_eq!(ds.episodes.iter().map(|e| e.episode).collect::<Vec<_>>(), [1, 3], "{:?}", ds.warnings);
    assert_eq!(ds.skipped_aborted, 1);
    for e in &ds.episodes {
        assert_eq!(e.states[2], (0..4).map(|k| value(e.episode, 2, 0, k, 0)).collect::<Vec<_>>());
        assert_eq!(e.actions[1][1], (0..2).map(|k| value(e.episode, 1, 1, k, 2)).collect::<Vec<_>>());
    }
    Ok(())
}

/// Parallel bridges: two players in two ROS domains, each with its own recorder (one of
/// them splitting by size), publish the same task (seeds differ) with overlapping episode
/// numbers and stamps; `read_dataset` over all the files merges every episode of both, each
/// with its own player's values, and refuses a bag of another task.
#[test]
fn bags_of_parallel_bridges_merge_into_one_dataset() -> Result<()> {
    let mut a = Recording::new("recorder-merge-a", "recorder_merge_a")?;
    let mut b = Recording::new("recorder-merge-b", "recorder_merge_b")?;
    let t0 = wall_ns();
    a.record(&["--max-bag-size", "12KiB", "--compression", "none"])?;
    b.record(&[])?;
    let run = |offset: f64, seed: u64, episodes: u64| {
        let mut play = Play { late_terminal: true, offset, ..Play::default() };
        let mut t = task();
        t["seed"] = json!(seed);
        play.prologue_with(&t);
        let mut returns = Vec::new();
        for e in 0..episodes {
            returns.push(play.episode(0, e, 1 + e as i64, 8, None));
        }
        play.command_done(0, episodes as usize, 0, returns);
        play.op(json!({"op": "wait_closed", "command": 0}));
        play
    };
    let (play_a, play_b) = (run(0.0, 7, 4), run(1000.0, 8, 3));
    let (ra, rb) = std::thread::scope(|s| {
        let ha = s.spawn(|| a.play(&play_a.ops, Recording::no_signal));
        let hb = s.spawn(|| b.play(&play_b.ops, Recording::no_signal));
        (ha.join(), hb.join())
    });
    let (ra, rb) = (ra.map_err(|_| anyhow::anyhow!("player thread A panicked"))??, rb.map_err(|_| anyhow::anyhow!("player thread B panicked"))??);
    assert_eq!(a.stop("INT")?, 0, "{}", a.log());
    assert_eq!(b.stop("INT")?, 0, "{}", b.log());
    let window = (t0, wall_ns());
    let (fa, fb) = (bag_files(&a.bags())?, bag_files(&b.bags())?);
    assert!(fa.len() >= 3, "recorder A should have split: {fa:?}");
    assert_eq!(fb.len(), 2, "recorder B: the command's file and the empty next one: {fb:?}");
    let ca = check_split_files(&fa, &play_a, window)?;
    let cb = check_split_files(&fb, &play_b, window)?;
    check_split_events(&ra.bag_events(a.domain), &fa, &ca, 0)?;
    check_split_events(&rb.bag_events(b.domain), &fb, &cb, 0)?;

    let all: Vec<PathBuf> = fa.iter().chain(&fb).cloned().collect();
    let ds = read_dataset(&all)?;
    assert!(ds.warnings.is_empty(), "{:?}", ds.warnings);
    assert_eq!(ds.skipped_incomplete, 0);
    assert_eq!(ds.task.seed, 7, "the first file's task");
    let ids: Vec<(u64, bool)> = ds.episodes.iter().map(|e| (e.episode, fa.contains(&e.file))).collect();
    assert_eq!(ids, [(0, true), (1, true), (2, true), (3, true), (0, false), (1, false), (2, false)], "all episodes of both, A's files first");
    for e in &ds.episodes {
        let off = if fa.contains(&e.file) { 0.0 } else { 1000.0 };
        assert_eq!(e.steps(), 8);
        assert_eq!(e.states[3], (0..4).map(|k| value(e.episode, 3, 0, k, 0) + off).collect::<Vec<_>>(), "{}", e.file.display());
        assert_eq!(e.obs[1][8], (0..2).map(|k| value(e.episode, 8, 1, k, 1) + off).collect::<Vec<_>>());
        assert_eq!(e.actions[0][7], vec![value(e.episode, 7, 0, 0, 2) + off]);
        assert_eq!(e.rewards[2], value(e.episode, 2, 0, 0, 3) + off);
    }

    // A bag of another task does not merge: the error names the field and both files.
    let other = a.dir().join("other-task.mcap");
    macfn_bags::testing::write_synthetic_run(&other, 2, &[macfn_bags::testing::SyntheticEpisode::complete(4)])?;
    let mixed = [fa[0].clone(), other.clone()];
    match read_dataset(&mixed) {
        Err(BagError::TaskMismatch { field, first, other: o, .. }) => {
            assert_eq!((field, first, o), ("task", fa[0].clone(), other));
        }
        r => bail!("expected a TaskMismatch, got {:?}", r.map(|d| d.episodes.len())),
    }
    Ok(())
}

/// A recorder started again on the same directory (a resumed run) numbers its files on
/// after the earlier ones and leaves them byte for byte as they were.
#[test]
fn restarted_recorder_numbers_on_and_keeps_earlier_files() -> Result<()> {
    let mut p = Recording::new("recorder-restart", "recorder_restart")?;
    let one_run = |p: &mut Recording, e: u64| -> Result<Play> {
        p.record(&[])?;
        let mut play = Play::default();
        play.prologue();
        let r = play.episode(1, e, e as i64, 6, None);
        play.command_done(1, 1, 0, vec![r]);
        play.op(json!({"op": "wait_closed", "command": 1}));
        p.play(&play.ops, Recording::no_signal)?;
        assert_eq!(p.stop("INT")?, 0, "{}", p.log());
        Ok(play)
    };
    one_run(&mut p, 1)?;
    let first = bag_files(&p.bags())?;
    assert_eq!(first.len(), 2, "{first:?}");
    let report = p.bags().join("run_drops.json");
    let first_report = std::fs::read(&report)?;
    let before: Vec<Vec<u8>> = first.iter().map(std::fs::read).collect::<std::io::Result<_>>()?;
    one_run(&mut p, 2)?;
    let all = bag_files(&p.bags())?;
    assert_eq!(all.len(), 4, "{all:?}\n{}", p.log());
    for (path, bytes) in first.iter().zip(&before) {
        assert!(&std::fs::read(path)? == bytes, "{} was rewritten by the second recorder", path.display());
    }
    // The first recording's drop report stays; the second has its own, for its files.
    assert!(std::fs::read(&report)? == first_report, "the second recorder overwrote run_drops.json");
    let second: Value = serde_json::from_slice(&std::fs::read(p.bags().join("run_drops_002.json"))?)?;
    let names: Vec<String> = all[2..].iter().map(|f| f.display().to_string()).collect();
    assert_eq!(second["files"], json!(names), "{second}");
    assert_eq!(second["missing"], 0, "{second}");
    let ds = read_dataset(&all)?;
    assert_eq!(ds.episodes.iter().map(|e| (e.episode, e.file.clone())).collect::<Vec<_>>(), [(1, all[0].clone()), (2, all[2].clone())]);
    Ok(())
}
