//! The walking skeleton's end-to-end test: the real rclpy bridge, two real
//! Rust agent processes, the recorder and the trainer over real DDS on
//! loopback, real MCAP bags and real training, at a tiny budget.

use std::{collections::BTreeSet, path::Path, time::Duration};

use anyhow::Context;
use macfn_bags::{read_dataset, ReadOptions};
use macfn_flow::Policy;
use macfn_msgs::payload::ActMode;
use macfn_tests::{domain, launch, temp_dir};
use rand::SeedableRng;

/// Decodes the PNG at `path`; returns its size and how many distinct pixel values it has.
fn picture(path: &Path) -> anyhow::Result<((u32, u32), usize)> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut reader = png::Decoder::new(file).read_info().with_context(|| format!("{} is not a PNG", path.display()))?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).with_context(|| format!("decoding {}", path.display()))?;
    let samples = info.color_type.samples() * usize::from(info.bit_depth as u8).div_ceil(8);
    let colours: BTreeSet<&[u8]> = buf[..info.buffer_size()].chunks(samples).collect();
    Ok(((info.width, info.height), colours.len()))
}

#[test]
fn closed_loop_records_trains_and_deploys() -> anyhow::Result<()> {
    let dir = temp_dir("closed-loop")?;
    let run_dir = dir.join("run");
    let file = dir.join("loop.toml");
    let trainer = ["--rounds", "2", "--episodes-per-round", "8", "--updates-per-round", "150", "--eval-episodes", "4"];
    std::fs::write(&file, macfn_tests::loop_launch("closed-loop-test", &run_dir, macfn_tests::LoopTask::nav(200), &[], &trainer))?;
    let (code, output) = launch(&file, domain("closed_loop")?, Duration::from_secs(240))?;
    assert_eq!(code, 0, "macfn launch failed:\n{output}");

    // Summary printed and written.
    assert!(output.contains("greedy test return before training"), "{output}");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json"))?)?;
    assert_eq!(summary["updates"], 300);
    assert!(summary["greedy_return_after"].as_f64().is_some_and(f64::is_finite), "{summary}");

    // Every step of every episode in the bags has one action per agent with the
    // observation's stamp: the reader skips any episode where that fails.
    let bags = macfn_tests::bag_files(&run_dir.join("bags"))?;
    let data = read_dataset(&bags)?;
    assert_eq!(data.skipped_incomplete, 0, "incomplete episodes: {:?}", data.warnings);
    assert_eq!(data.skipped_aborted, 0);
    let sampled = data.episodes.iter().filter(|e| e.mode == ActMode::Sample).count();
    let greedy: Vec<_> = data.episodes.iter().filter(|e| e.mode == ActMode::Greedy).collect();
    // Greedy: 4 before training, 4 after round 1, 4 at the end.
    assert_eq!((sampled, greedy.len()), (16, 12), "episodes by mode");
    for e in &data.episodes {
        assert_eq!(e.steps(), 12);
        for i in 0..2 {
            assert_eq!(e.actions[i].len(), 12);
            assert!(e.actions[i].iter().all(|a| a.len() == 1 && (-1.0..=1.0).contains(&a[0])));
        }
    }
    let training = read_dataset_with_sample_only(&bags)?;
    assert_eq!(training, 16);

    // The loss is finite and decreases over the 300 updates.
    let csv = std::fs::read_to_string(run_dir.join("updates.csv"))?;
    let losses: Vec<f64> = csv.lines().skip(1).map(|l| l.split(',').nth(1).expect("loss column").parse().expect("number")).collect();
    assert_eq!(losses.len(), 300);
    assert!(losses.iter().all(|l| l.is_finite()));
    let head = losses[..30].iter().sum::<f64>() / 30.0;
    let tail = losses[270..].iter().sum::<f64>() / 30.0;
    assert!(tail < 0.7 * head, "loss did not decrease: first 30 mean {head}, last 30 mean {tail}");

    // The agents act with the new weights: in the greedy episodes after training,
    // each recorded action has a flow above the 90th percentile of the flows of
    // fresh uniform candidates under the final weights (the uniform initial policy
    // before training manages that only about 10% of the time).
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut frac = |episodes: &[&macfn_bags::Episode], agent: usize| {
        macfn_tests::top_decile_fraction(&run_dir.join(format!("weights/agent_{agent}.safetensors")), episodes, agent, &mut rng)
    };
    let last = greedy.iter().map(|e| e.command).max().expect("greedy episodes");
    let before: Vec<_> = greedy.iter().filter(|e| e.command == 1).copied().collect();
    let after: Vec<_> = greedy.iter().filter(|e| e.command == last).copied().collect();
    assert_eq!((before.len(), after.len()), (4, 4));
    for agent in 0..2 {
        let fb = frac(&before, agent)?;
        let fa = frac(&after, agent)?;
        assert!(fa > 0.9, "agent {agent}: only {fa:.2} of greedy actions after training are top-decile under the final weights");
        assert!(fb < 0.5, "agent {agent}: {fb:.2} of the initial policy's actions look greedy under the final weights");
    }

    // The same bags train offline, and `bag info` describes them.
    let bin = macfn_tests::macfn_bin()?;
    let offline = dir.join("offline");
    let out = std::process::Command::new(&bin)
        .args(["train", "--updates", "40", "--out"])
        .arg(&offline)
        .arg("--bags")
        .arg(format!("{}/bags/*.mcap", run_dir.display()))
        .output()?;
    assert!(out.status.success(), "offline training failed: {}", String::from_utf8_lossy(&out.stderr));
    let p = Policy::from_bytes(&std::fs::read(offline.join("weights/agent_1.safetensors"))?)?;
    assert_eq!((p.header().agent, p.header().version, p.header().task.as_str()), (1, 40, "robot-navigation-sparse"));
    // A time budget stops it first (a million updates would take hours here), with
    // weights and a checkpoint the next run resumes from.
    let timed = dir.join("timed");
    let start = std::time::Instant::now();
    let out = std::process::Command::new(&bin)
        .args(["train", "--updates", "1000000", "--max-duration", "1.5", "--out"])
        .arg(&timed)
        .arg("--bags")
        .arg(format!("{}/bags/*.mcap", run_dir.display()))
        .output()?;
    assert!(out.status.success(), "offline training with a time budget failed: {}", String::from_utf8_lossy(&out.stderr));
    assert!(start.elapsed() < Duration::from_secs(60), "--max-duration 1.5 ran {:?}", start.elapsed());
    let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(timed.join("trainer_state.json"))?)?;
    let done = state["total_updates"].as_u64().expect("total_updates");
    assert!((1..1_000_000).contains(&done), "{state}");
    let p = Policy::from_bytes(&std::fs::read(timed.join("weights/agent_0.safetensors"))?)?;
    assert_eq!(p.header().version, done);
    let bad = std::process::Command::new(&bin).args(["train", "--max-duration", "0", "--out"]).arg(&timed).args(["--bags", "x"]).output()?;
    assert_eq!(bad.status.code(), Some(2), "a zero time budget must be refused: {}", String::from_utf8_lossy(&bad.stderr));
    let info = std::process::Command::new(&bin).args(["bag", "info"]).arg(&bags[1]).output()?;
    let text = String::from_utf8_lossy(&info.stdout);
    assert!(info.status.success() && text.contains("Closed:    yes") && text.contains("8 complete"), "{text}");

    // `macfn eval` on the trained weights: the report's numbers are there and sane.
    let eval_dir = dir.join("eval");
    let out = std::process::Command::new(&bin)
        .args(["eval", "--task", "robot-navigation-sparse", "--episodes", "4", "--sampled", "20", "--target-episodes", "60", "--k", "200", "--uniform", "12"])
        .args(["--domain-id", &domain("closed_loop_eval")?.to_string(), "--weights"])
        .arg(run_dir.join("weights"))
        .arg("--out")
        .arg(&eval_dir)
        .env("MACFN_PYTHON", macfn_tests::python()?)
        .output()?;
    assert!(out.status.success(), "macfn eval failed: {}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(eval_dir.join("eval.json"))?)?;
    assert_eq!(report["greedy_episodes"], 4, "{report}");
    assert_eq!(report["sampled_episodes"], 20, "{report}");
    eprintln!("macfn eval: {report}");
    assert_eq!(report["target_episodes"], 60, "every target episode was collected: {report}");
    for k in ["greedy_return_mean", "sampled_return_mean"] {
        assert!(report[k].as_f64().is_some_and(f64::is_finite), "{k}: {report}");
    }
    // Flow sampling is stochastic: 20 sampled episodes are not all one trajectory (a
    // greedy or seed-less sampler would give 1 distinctive trajectory).
    let distinct = report["distinct_trajectories"].as_u64().expect("count");
    assert!((2..=20).contains(&distinct), "{report}");
    // The random policy's side, counted by the same rule.
    assert_eq!(report["uniform_episodes"], 12, "{report}");
    let uniform_distinct = report["uniform_distinct_trajectories"].as_u64().expect("count");
    assert!((2..=12).contains(&uniform_distinct) && report["uniform_valid_trajectories"].as_u64() >= Some(uniform_distinct), "{report}");
    // Both distributions overlap the reward-proportional target without matching it: TV 0
    // would mean a constant reward or empty histograms, TV 1 disjoint supports (no
    // terminal positions read, or the wrong entries).
    for k in ["terminal_tv", "terminal_tv_uniform_policy"] {
        let tv = report[k].as_f64().expect("tv");
        assert!(tv > 0.0 && tv < 1.0, "{k}: {report}");
    }
    // The pictures decode, have the plotting code's sizes and show something (a blank
    // canvas has one colour).
    let (size, colours) = picture(&eval_dir.join("terminal.png"))?;
    eprintln!("terminal.png: {size:?}, {colours} colours");
    assert_eq!(size, (3 * 460, 480), "terminal.png: three panels");
    assert!(colours > 20, "terminal.png has {colours} colours: no heat map drawn");
    for png in ["loss.png", "returns.png"] {
        let (size, colours) = picture(&run_dir.join(png))?;
        assert_eq!(size, (900, 480), "{png}");
        assert!(colours > 3, "{png} has {colours} colours: no curve drawn");
    }
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

fn read_dataset_with_sample_only(bags: &[std::path::PathBuf]) -> anyhow::Result<usize> {
    Ok(macfn_bags::read_dataset_with(bags, &ReadOptions::sample_only())?.episodes.len())
}
