//! Stopping the recorder: SIGINT and SIGTERM finish the file; SIGKILL leaves it readable up
//! to its last finished chunk. Each signal goes out at a sync point: once the recorder has
//! written (or, for the part that must be lost, acknowledged) what the test needs.

use std::{collections::BTreeMap, process::Command, time::Duration};

use anyhow::Result;
use macfn_bags::{bag_info, read_dataset};
use macfn_tests::{macfn_bin, op};

use crate::recorder::{
    check::{check_file, file, per_topic, wait_on_disk, wall_ns},
    play::Play,
    Recording,
};

/// SIGINT and SIGTERM: the recorder finishes the file (summary, footer), and it holds the run.
fn signal_finishes_the_file(sig: &str, domain: &str) -> Result<()> {
    let mut p = Recording::new(&format!("recorder-sig{sig}"), domain)?;
    let t0 = wall_ns();
    p.record(&[])?;
    let mut play = Play::default();
    play.prologue();
    play.episode(1, 1, 1, 6, None);
    p.play(&play.ops, Recording::no_signal)?;
    // Sync point: the episode's end finished a chunk holding every message of the run.
    let want = play.expected(0).into_iter().map(|(t, v)| (t, v.len())).collect();
    wait_on_disk(&p.bags(), &want, Duration::from_secs(20))?;
    let code = p.stop(sig)?;
    assert_eq!(code, 0, "exit code after SIG{sig}:\n{}", p.log());
    let path = file(&p.bags(), 0);
    check_file(&path, &play.expected(0), (t0, wall_ns()), false)?;
    let info = bag_info(&path)?;
    assert!(info.closed_properly, "{info}");
    assert_eq!(info.episodes_complete, 1, "{info}");
    Ok(())
}

#[test]
fn sigint_finishes_the_file() -> Result<()> {
    signal_finishes_the_file("INT", "recorder_sigint")
}

#[test]
fn sigterm_finishes_the_file() -> Result<()> {
    signal_finishes_the_file("TERM", "recorder_sigterm")
}

/// SIGKILL mid-episode: the file holds what was published up to its last complete chunk
/// (the recorder finishes a chunk at every episode end) and nothing of the half episode the
/// recorder had received, every complete episode before the kill reads back, and `macfn bag
/// info` says the file was not closed.
#[test]
fn sigkill_leaves_the_file_readable_up_to_the_last_chunk() -> Result<()> {
    let mut p = Recording::new("recorder-sigkill", "recorder_sigkill")?;
    let t0 = wall_ns();
    // No idle flush: the half episode stays in the open chunk and is lost with the process.
    p.record(&["--flush-idle-ms", "0"])?;
    let mut play = Play::default();
    play.prologue();
    for e in 1..=3 {
        play.episode(1, e, e as i64, 10, None);
    }
    let before_kill = play.published.len();
    let upto: BTreeMap<String, usize> = per_topic(play.published[..before_kill].iter().map(|(_, pb)| pb));
    // Episode 4: start and 5 steps, then the kill (no end event is ever published), once
    // the recorder acknowledged all of it (it is in the recorder's memory) ...
    play.episode_cut(1, 4, 4, 10, None, Some(5));
    play.op(op::acked());
    play.op(op::signal_wait("kill"));
    let bags = p.bags();
    let mut killed = false;
    p.play(&play.ops, |run, label| {
        assert_eq!(label, "kill");
        // ... and wrote episode 3's end.
        wait_on_disk(&bags, &upto, Duration::from_secs(20))?;
        run.kill("recorder")?; // SIGKILL
        killed = true;
        Ok(())
    })?;
    assert!(killed);
    let path = file(&p.bags(), 0);
    let expected = play.expected(0);
    let ours = check_file(&path, &expected, (t0, wall_ns()), true)?;
    // Everything up to episode 3's end event is there, the half episode is not.
    let mut have: BTreeMap<String, usize> = BTreeMap::new();
    for m in &ours {
        *have.entry(m.topic.clone()).or_default() += 1;
    }
    assert_eq!(have, upto, "the file holds exactly what was published up to episode 3's end");
    assert!(ours.len() < play.published.len(), "the unfinished chunk should be lost with the process");

    let out = Command::new(macfn_bin()?).args(["bag", "info"]).arg(&path).output()?;
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "macfn bag info failed: {}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("Closed:    NO (recorder did not finish the file)"), "{text}");
    assert!(text.contains("Episodes:  3 complete, 0 aborted"), "{text}");
    assert!(text.contains("warning:") && text.contains("not closed properly"), "{text}");
    let ds = read_dataset(std::slice::from_ref(&path))?;
    assert_eq!(ds.episodes.iter().map(|e| e.episode).collect::<Vec<_>>(), [1, 2, 3], "{:?}", ds.warnings);
    Ok(())
}
