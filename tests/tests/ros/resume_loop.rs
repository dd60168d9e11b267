//! Resuming in the real loop (bridge, two agent processes, recorder, trainer over DDS):
//! a trainer started again on the same run directory resumes from its checkpoint. It
//! deploys the checkpoint's policies before it collects or evaluates, and continues the
//! same update and round curves (updates.csv, rounds.csv, summary.json). The recorder
//! splits its files by size, so the trainer must also read a command's split files.
//!
//! Budget: robot-navigation-sparse, 2 agents, K = 1000, rounds of 32 flow-sampled
//! episodes and 1000 updates (2 rounds, then 1 more after the restart), about 35 s.
//!
//! That the greedy return rises by a margin is asserted in `transport.rs` (and in process in `sims/tests/learning.rs`).

use std::time::Duration;

use macfn_bags::read_dataset;
use macfn_msgs::payload::ActMode;
use macfn_tests::{bag_files, launch, temp_dir, top_decile_fraction};
use rand::SeedableRng;

fn launch_file(run_dir: &std::path::Path, rounds: usize) -> String {
    let rounds = rounds.to_string();
    let trainer =
        ["--seed", "0", "--rounds", &rounds, "--episodes-per-round", "32", "--updates-per-round", "1000", "--eval-episodes", "8", "--eval-every", "0"];
    macfn_tests::loop_launch("resume-loop-test", run_dir, macfn_tests::LoopTask::nav(1000), &["--max-bag-size", "100KiB"], &trainer)
}

fn summary(run_dir: &std::path::Path) -> anyhow::Result<serde_json::Value> {
    Ok(serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json"))?)?)
}

/// Column `col` of a CSV file's data rows.
fn column(path: &std::path::Path, col: usize) -> anyhow::Result<Vec<f64>> {
    let text = std::fs::read_to_string(path)?;
    Ok(text.lines().skip(1).map(|l| l.split(',').nth(col).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN)).collect())
}

#[test]
fn loop_trainer_resumes_from_its_checkpoint_and_continues_the_curve() -> anyhow::Result<()> {
    let domain = macfn_tests::domain("resume_loop")?;
    let dir = temp_dir("resume-loop")?;
    let run_dir = dir.join("run");

    // Two rounds.
    let file = dir.join("first.toml");
    std::fs::write(&file, launch_file(&run_dir, 2))?;
    let (code, output) = launch(&file, domain, Duration::from_secs(600))?;
    assert_eq!(code, 0, "first macfn launch failed:\n{output}");
    let first = summary(&run_dir)?;
    assert_eq!((first["updates"].as_u64(), first["resumed"].as_bool()), (Some(2000), Some(false)), "{first}");
    // The recorder splits by size (100 KiB: several files per collecting command); the
    // trainer trained on every collected episode, in whichever file it landed.
    assert_eq!(first["episodes_seen"].as_u64(), Some(64), "{first}");
    let uniform = first["greedy_return_before"].as_f64().expect("before");
    // (Uniform agents average 0.48 on this task, with a standard deviation of 0.42 per episode.)
    assert!((0.2..1.0).contains(&uniform), "the uniform initial policy's return {uniform} is off the task's range");

    // The weights the checkpoint holds (version 2000) and the bags so far.
    let kept = dir.join("weights-2000");
    std::fs::create_dir_all(&kept)?;
    for i in 0..2 {
        std::fs::copy(run_dir.join(format!("weights/agent_{i}.safetensors")), kept.join(format!("agent_{i}.safetensors")))?;
    }
    let first_bags = bag_files(&run_dir.join("bags"))?;
    assert!(first_bags.len() > 6, "no size splits: {first_bags:?}");
    let first_data = read_dataset(&first_bags)?;

    // The trainer again on the same directory, one more round: it resumes.
    let file = dir.join("second.toml");
    std::fs::write(&file, launch_file(&run_dir, 1))?;
    let (code, output) = launch(&file, domain, Duration::from_secs(600))?;
    assert_eq!(code, 0, "second macfn launch failed:\n{output}");
    assert!(output.contains("every agent runs the resumed policy"), "the resumed policies were not deployed first:\n{output}");
    let second = summary(&run_dir)?;
    assert_eq!((second["updates"].as_u64(), second["resumed"].as_bool(), second["first_round"].as_u64()), (Some(3000), Some(true), Some(3)), "{second}");
    assert_eq!(second["episodes_seen"].as_u64(), Some(96), "{second}");
    // Before training stays the untrained (uniform) networks' return; the resumed policies' own
    // evaluation is reported beside it.
    assert_eq!(second["greedy_return_before"], first["greedy_return_before"], "the resumed run lost the untrained figure: {second}");
    assert!(second["greedy_return_at_resume"].as_f64().is_some_and(f64::is_finite), "{second}");

    // The second run's recorder added files and left the first run's alone (the resumed
    // trainer's replay data are those files).
    let all_bags = bag_files(&run_dir.join("bags"))?;
    assert_eq!(&all_bags[..first_bags.len()], &first_bags[..], "bag files renamed or lost");
    let again = read_dataset(&first_bags)?;
    let digest = |d: &macfn_bags::Dataset| d.episodes.iter().map(|e| (e.command, e.seed, e.ret)).collect::<Vec<_>>();
    assert!(
        again.episodes == first_data.episodes,
        "the first run's bags changed: (command, seed, return) {:?} became {:?}",
        digest(&first_data),
        digest(&again)
    );
    let new_bags = &all_bags[first_bags.len()..];
    let second_data = read_dataset(new_bags)?;
    let count = |d: &macfn_bags::Dataset, m: ActMode| d.episodes.iter().filter(|e| e.mode == m).count();
    assert_eq!((count(&first_data, ActMode::Sample), count(&first_data, ActMode::Greedy)), (64, 16));
    assert_eq!((count(&second_data, ActMode::Sample), count(&second_data, ActMode::Greedy)), (32, 16));

    // Its first evaluation ran the resumed policies (version 2000), not uniform ones:
    // the agents' actions are the greedy ones under those weights.
    let first_cmd = second_data.episodes.iter().map(|e| e.command).min().expect("episodes");
    let before: Vec<&macfn_bags::Episode> = second_data.episodes.iter().filter(|e| e.command == first_cmd).collect();
    assert!(before.iter().all(|e| e.mode == ActMode::Greedy) && before.len() == 8);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    for agent in 0..2 {
        let f = top_decile_fraction(&kept.join(format!("agent_{agent}.safetensors")), &before, agent, &mut rng)?;
        assert!(f > 0.9, "agent {agent}: only {f:.2} of the resumed run's first greedy actions are top-decile under the checkpoint's weights");
    }

    // One curve: updates 1..=3000 once each, rounds 1, 2, 3 at versions 1000, 2000, 3000.
    let updates = column(&run_dir.join("updates.csv"), 0)?;
    assert_eq!(updates, (1..=3000).map(f64::from).collect::<Vec<_>>(), "updates.csv is not one continuous curve");
    let rounds = column(&run_dir.join("rounds.csv"), 0)?;
    let versions = column(&run_dir.join("rounds.csv"), 1)?;
    assert_eq!((rounds, versions), (vec![1.0, 2.0, 3.0], vec![1000.0, 2000.0, 3000.0]));
    let greedy_rounds = column(&run_dir.join("rounds.csv"), 5)?;
    let after = second["greedy_return_after"].as_f64().expect("after");
    // (serde_json parses floats to within an ulp, hence the tolerance.)
    assert!((greedy_rounds[2] - after).abs() < 1e-9, "rounds.csv's last greedy return {} is not the summary's {after}", greedy_rounds[2]);

    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}
