//! A baseline in the real loop (bridge, two agent processes, recorder, trainer over DDS):
//! `macfn launch <file> --set method=maddpg` makes the trainer train MADDPG from the recorded
//! bags, deploy its actors to the agents, collect with their exploration noise and evaluate
//! them noise-free. Started again on its run directory it resumes from the baseline's
//! checkpoint (and refuses to resume it as another method).
//!
//! Budget: robot-navigation-sparse, 2 agents, 2 rounds of 8 episodes and 20 updates, 4 test
//! episodes per evaluation, then 1 more round after the restart; about 15 s.

use std::time::Duration;

use macfn_bags::{read_dataset, read_messages, Episode};
use macfn_baselines::{BaselineConfig, BaselinePolicy, Explore, Family, Method};
use macfn_msgs::{contract::Contract, payload::ActMode, UInt8MultiArray};
use macfn_tests::{bag_files, domain, launch_with, temp_dir};
use rand::SeedableRng;

/// The loop's launch file with `{method}` (default macfn) and `{rounds}` (default 2) placeholders.
fn launch_file(run_dir: &std::path::Path) -> String {
    let trainer =
        ["--method", "{method}", "--seed", "0", "--rounds", "{rounds}", "--episodes-per-round", "8", "--updates-per-round", "20", "--eval-episodes", "4"];
    let text = macfn_tests::loop_launch("baseline-loop-test", run_dir, macfn_tests::LoopTask::nav(1000), &[], &trainer);
    text.replacen("[[process]]", "[run.vars]\nmethod = \"macfn\"\nrounds = \"2\"\n[[process]]", 1)
}

/// Column `name` of a CSV file's data rows.
fn column(path: &std::path::Path, name: &str) -> anyhow::Result<Vec<f64>> {
    let text = std::fs::read_to_string(path)?;
    let header: Vec<&str> = text.lines().next().unwrap_or_default().split(',').collect();
    let col = header.iter().position(|h| *h == name).ok_or_else(|| anyhow::anyhow!("{} has no {name} column: {header:?}", path.display()))?;
    text.lines().skip(1).map(|l| l.split(',').nth(col).unwrap_or_default().parse::<f64>().map_err(|e| anyhow::anyhow!("{name} in {l:?}: {e}"))).collect()
}

/// The actor of a policy file's bytes (a MADDPG file holds one).
fn actor(bytes: &[u8]) -> anyhow::Result<macfn_baselines::ActorPolicy> {
    match BaselinePolicy::from_bytes(bytes)? {
        BaselinePolicy::Actor(a) => Ok(a),
        other => anyhow::bail!("a {} policy, not a deterministic actor", other.kind()),
    }
}

/// Per recorded step of `agent` in `episodes`: |recorded action - the actor's noise-free action|.
fn deviations(policy: &macfn_baselines::ActorPolicy, episodes: &[&Episode], agent: usize) -> anyhow::Result<Vec<f64>> {
    // (The actor's noise-free action does not draw from it.)
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut out = Vec::new();
    for e in episodes {
        for t in 0..e.steps() {
            let o: Vec<f32> = e.obs[agent][t].iter().map(|&v| v as f32).collect();
            let a = policy.act(&o, false, &mut rng)?;
            out.push(e.actions[agent][t].iter().zip(&a).map(|(r, a)| (r - f64::from(*a)).abs()).fold(0.0, f64::max));
        }
    }
    Ok(out)
}

#[test]
fn maddpg_trains_in_the_loop_and_the_agents_run_its_actors() -> anyhow::Result<()> {
    let dir = temp_dir("baseline-loop")?;
    let run_dir = dir.join("run");
    let file = dir.join("loop.toml");
    std::fs::write(&file, launch_file(&run_dir))?;
    let (code, output) = launch_with(&file, domain("baseline_loop")?, Duration::from_secs(300), &["--set", "method=maddpg"])?;
    assert_eq!(code, 0, "macfn launch failed:\n{output}");

    // The method's config file is in the run directory, as the flows' train config is.
    assert_eq!(std::fs::read_to_string(run_dir.join("baseline_config.toml"))?, BaselineConfig::reference_file(Family::Mpe, Method::Maddpg).1);
    assert!(!run_dir.join("train_config.json").exists(), "a baseline run wrote the flows' config");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json"))?)?;
    assert_eq!((summary["method"].as_str(), summary["updates"].as_u64(), summary["env_steps"].as_u64()), (Some("maddpg"), Some(40), Some(192)), "{summary}");

    // Two rounds, environment steps growing by one round's 8 x 12.
    let rounds = run_dir.join("rounds.csv");
    assert_eq!((column(&rounds, "env_steps")?, column(&rounds, "version")?), (vec![96.0, 192.0], vec![20.0, 40.0]));
    let updates = std::fs::read_to_string(run_dir.join("updates.csv"))?;
    assert!(updates.starts_with("update,critic_loss,actor_loss,"), "{updates}");
    assert_eq!(updates.lines().count(), 1 + 40);

    // The deployed files are MADDPG actors of the last version.
    let finals: Vec<_> = (0..2).map(|i| std::fs::read(run_dir.join(format!("weights/agent_{i}.safetensors")))).collect::<Result<_, _>>()?;
    for (i, bytes) in finals.iter().enumerate() {
        let a = actor(bytes)?;
        assert_eq!((a.meta.header.agent, a.meta.header.version, a.meta.method), (i, 40, Method::Maddpg));
        assert_eq!(a.meta.explore, Explore::Gaussian { std: 0.1 }, "the reference's act_noise");
    }

    // What the agents did: round 1 collected with no policy yet (uniform), round 2 with the
    // version-20 actors plus noise, and the last evaluation with the version-40 actors, noise-free.
    let bags = bag_files(&run_dir.join("bags"))?;
    let data = read_dataset(&bags)?;
    assert_eq!((data.skipped_incomplete, data.skipped_aborted), (0, 0), "{:?}", data.warnings);
    let of = |mode: ActMode| data.episodes.iter().filter(move |e| e.mode == mode);
    let last_sample = of(ActMode::Sample).map(|e| e.command).max().expect("collected episodes");
    let last_greedy = of(ActMode::Greedy).map(|e| e.command).max().expect("test episodes");
    let round2: Vec<&Episode> = of(ActMode::Sample).filter(|e| e.command == last_sample).collect();
    let tested: Vec<&Episode> = of(ActMode::Greedy).filter(|e| e.command == last_greedy).collect();
    assert_eq!((round2.len(), tested.len()), (8, 4));
    let c = Contract::default();
    for agent in 0..2 {
        let after = actor(&finals[agent])?;
        let d = deviations(&after, &tested, agent)?;
        let worst = d.iter().copied().fold(0.0, f64::max);
        assert!(worst < 1e-5, "agent {agent}: the last test episodes are not the final actor's noise-free actions (off by up to {worst})");

        // The policy the round-2 bag holds (latched at its start) is the version-20 actor; the
        // recorded actions are it plus noise of std 0.1 (clipped to the box): mean |noise| is
        // 0.1 * sqrt(2 / pi) = 0.08 unclipped.
        let raw = read_messages(&round2[0].file)?;
        let policy = raw.messages.iter().rfind(|m| m.topic == c.policy(agent)).expect("the bag holds the agent's policy");
        let msg: UInt8MultiArray = macfn_msgs::cdr::decode(&policy.data)?;
        let before = actor(&msg.data)?;
        assert_eq!(before.meta.header.version, 20);
        let d = deviations(&before, &round2, agent)?;
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        assert!((0.03..0.15).contains(&mean), "agent {agent}: mean |action - actor| {mean:.4} while collecting is not exploration noise of std 0.1");
        assert!(d.iter().filter(|&&x| x > 1e-6).count() > d.len() / 2, "agent {agent}: collected without noise");
    }

    // Started again on the same directory: it resumes, deploys the checkpoint's actors first
    // (the first test episodes are theirs), and continues the curves.
    let (code, output) = launch_with(&file, domain("baseline_loop")?, Duration::from_secs(300), &["--set", "method=maddpg", "--set", "rounds=1"])?;
    assert_eq!(code, 0, "the resumed macfn launch failed:\n{output}");
    assert!(output.contains("every agent runs the resumed policy"), "{output}");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json"))?)?;
    let got = (summary["resumed"].as_bool(), summary["first_round"].as_u64(), summary["updates"].as_u64(), summary["env_steps"].as_u64());
    assert_eq!(got, (Some(true), Some(3), Some(60), Some(288)), "{summary}");
    assert_eq!((column(&rounds, "env_steps")?, column(&rounds, "round")?), (vec![96.0, 192.0, 288.0], vec![1.0, 2.0, 3.0]));
    assert_eq!(column(&run_dir.join("updates.csv"), "update")?, (1..=60).map(f64::from).collect::<Vec<_>>(), "updates.csv is not one curve");
    let new_bags: Vec<_> = bag_files(&run_dir.join("bags"))?.into_iter().filter(|b| !bags.contains(b)).collect();
    let resumed = read_dataset(&new_bags)?;
    let first_cmd = resumed.episodes.iter().map(|e| e.command).min().expect("episodes after the restart");
    let first_test: Vec<&Episode> = resumed.episodes.iter().filter(|e| e.command == first_cmd).collect();
    assert!(
        first_test.len() == 4 && first_test.iter().all(|e| e.mode == ActMode::Greedy),
        "the first command after the restart is not the 4-episode greedy evaluation"
    );
    for agent in 0..2 {
        let worst = deviations(&actor(&finals[agent])?, &first_test, agent)?.into_iter().fold(0.0, f64::max);
        assert!(worst < 1e-5, "agent {agent}: the resumed run's first test episodes are not the checkpoint's actor (off by {worst})");
    }

    // The directory of a MADDPG run does not resume as COMIX.
    let (code, output) = launch_with(&file, domain("baseline_loop")?, Duration::from_secs(300), &["--set", "method=comix", "--set", "rounds=1"])?;
    assert_ne!(code, 0, "a MADDPG run resumed as COMIX:\n{output}");
    assert!(output.contains("a maddpg run; cannot resume it as comix"), "{output}");
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}
