//! Size and duration splits: each file reads alone, with whole episodes, and the files hold
//! every published message once.

use std::{collections::BTreeMap, time::Duration};

use anyhow::Result;
use macfn_bags::bag_info;
use serde_json::{json, Value};

use crate::recorder::{
    check::{bag_files, check_drops, check_split_events, check_split_files, wait_on_disk, wall_ns},
    play::{blob, task, Play, U8},
    Recording,
};

/// `--max-bag-size`: one command of 9 episodes (one aborted) recorded into several files,
/// each split at the first episode end after the size passed the limit: each file reads
/// alone with whole episodes only, and the files hold every episode (and message) once.
#[test]
fn size_limit_splits_at_episode_ends_and_loses_nothing() -> Result<()> {
    let limit: u64 = 24 * 1024;
    let mut p = Recording::new("recorder-split-size", "recorder_split_size")?;
    let t0 = wall_ns();
    p.record(&["--max-bag-size", "24KiB", "--compression", "none", "--chunk-size", "4096"])?;
    let mut play = Play { late_terminal: true, early_next: true, ..Play::default() };
    play.prologue();
    play.string("/macfn/command", &json!({"op": "run", "command": 1, "episodes": 9, "mode": "sample"}));
    let mut returns = Vec::new();
    for e in 1..=9u64 {
        let abort = (e == 5).then_some(4);
        let r = play.episode(1, e, e as i64, 10, abort);
        if abort.is_none() {
            returns.push(r);
        }
        if e == 6 {
            // A policy update between episodes: from the next file on it is the prologue's.
            play.put("/agent_1/policy", U8, json!({"hex": blob(5, 900)}));
        }
    }
    play.command_done(1, 9, 1, returns);
    play.op(json!({"op": "wait_closed", "command": 1}));
    let report = p.play(&play.ops, Recording::no_signal)?;
    assert_eq!(p.stop("INT")?, 0, "{}", p.log());
    let window = (t0, wall_ns());

    let files = bag_files(&p.bags())?;
    assert!(files.len() >= 4, "a 16 KiB limit should split ~8 KiB episodes several times: {files:?}\n{}", p.log());
    let checks = check_split_files(&files, &play, window)?;
    check_drops(&p.bags(), &play, &files)?;
    let by_split = check_split_events(&report.bag_events(p.domain), &files, &checks, 1)?;
    let mut all: Vec<u64> = Vec::new();
    for ((path, c), split) in files.iter().zip(&checks).zip(&by_split) {
        let size = std::fs::metadata(path)?.len();
        if *split {
            assert!(size >= limit, "{}: split at {size} B, before the limit {limit}", path.display());
            assert!(!c.episodes.is_empty() || c.aborted > 0, "{}: a split file without an episode", path.display());
        }
        all.extend(&c.episodes);
    }
    assert_eq!(all, [1, 2, 3, 4, 6, 7, 8, 9], "every complete episode once, in order: {checks:?}");
    assert_eq!(checks.iter().map(|c| c.aborted).sum::<usize>(), 1);
    Ok(())
}

/// `--max-bag-duration`: the same with a 0.4 s limit on a run of about 2 s.
#[test]
fn duration_limit_splits_at_episode_ends_and_loses_nothing() -> Result<()> {
    let limit = Duration::from_millis(400);
    let mut p = Recording::new("recorder-split-duration", "recorder_split_duration")?;
    let t0 = wall_ns();
    p.record(&["--max-bag-duration", "0.4"])?;
    let mut play = Play { late_terminal: true, ..Play::default() };
    play.prologue();
    let mut returns = Vec::new();
    for e in 1..=10u64 {
        returns.push(play.episode(1, e, e as i64, 10, None));
        play.op(json!({"op": "sleep", "s": 0.1}));
    }
    play.command_done(1, 10, 0, returns);
    play.op(json!({"op": "wait_closed", "command": 1}));
    let report = p.play(&play.ops, Recording::no_signal)?;
    assert_eq!(p.stop("TERM")?, 0, "{}", p.log());
    let window = (t0, wall_ns());

    let files = bag_files(&p.bags())?;
    assert!(files.len() >= 4, "a 0.4 s limit should split a 2 s run several times: {files:?}\n{}", p.log());
    let checks = check_split_files(&files, &play, window)?;
    check_drops(&p.bags(), &play, &files)?;
    let by_split = check_split_events(&report.bag_events(p.domain), &files, &checks, 1)?;
    for ((path, c), split) in files.iter().zip(&checks).zip(&by_split) {
        if *split {
            let info = bag_info(path)?;
            assert!(Duration::from_nanos(info.duration_ns()) >= limit.mul_f64(0.9), "{}: split after {} ns: {info}", path.display(), info.duration_ns());
            assert!(!c.episodes.is_empty(), "{}: a split file without an episode", path.display());
        }
    }
    let all: Vec<u64> = checks.iter().flat_map(|c| c.episodes.clone()).collect();
    assert_eq!(all, (1..=10).collect::<Vec<u64>>(), "every episode once, in order: {checks:?}");
    Ok(())
}

/// With no bridge (no episode events), a size split happens at the limit itself: 40
/// messages of ~400 B on a 3 KiB limit give several files, each starting with the task.
#[test]
fn size_limit_without_episodes_splits_at_the_limit() -> Result<()> {
    let limit: u64 = 3 * 1024;
    let mut p = Recording::new("recorder-split-noepisodes", "recorder_split_noepisodes")?;
    let t0 = wall_ns();
    p.record(&["--max-bag-size", "3KiB", "--compression", "none"])?;
    let mut play = Play::default();
    play.string("/macfn/task", &task());
    play.op(json!({"op": "wait_ready"}));
    for k in 0..40 {
        play.string("/macfn/command", &json!({"op": "note", "k": k, "pad": "x".repeat(400)}));
        play.op(json!({"op": "sleep", "s": 0.005}));
    }
    let report = p.play(&play.ops, Recording::no_signal)?;
    // Sync point: every note is on disk (the idle flush finishes the last chunk).
    wait_on_disk(&p.bags(), &BTreeMap::from([("/macfn/command".to_owned(), 40)]), Duration::from_secs(20))?;
    assert_eq!(p.stop("INT")?, 0, "{}", p.log());
    let files = bag_files(&p.bags())?;
    // 40 * ~450 B = 18 KB over 3 KiB files.
    assert!(files.len() >= 5, "{files:?}\n{}", p.log());
    let checks = check_split_files(&files, &play, (t0, wall_ns()))?;
    check_drops(&p.bags(), &play, &files)?;
    let ev: Vec<Value> = report.bag_events(p.domain);
    let closed: Vec<&Value> = ev.iter().filter(|e| e["event"] == "closed").collect();
    assert_eq!(closed.len(), files.len() - 1, "{ev:?}");
    for (f, path) in files[..files.len() - 1].iter().enumerate() {
        let size = std::fs::metadata(path)?.len();
        assert!(size >= limit, "{}: split at {size} B, before the limit {limit}", path.display());
        assert_eq!(closed[f], &json!({"event": "closed", "path": path.display().to_string(), "closed_by": "split", "messages": checks[f].messages}));
        // Split at the limit, not later: at most limit / 400 B messages (and at least one).
        assert!((1..=limit / 400 + 1).contains(&(checks[f].own as u64)), "{}: {size} B, {} messages", path.display(), checks[f].own);
    }
    Ok(())
}
