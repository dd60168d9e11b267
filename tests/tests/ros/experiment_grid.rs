//! `macfn experiment` over real DDS: a tiny grid (robot-navigation-sparse, 2 agents, MACFN and
//! MADDPG, 1 seed) run with `macfn experiment run`, each run a `macfn launch` of
//! launch/demo.toml in its own run directory; run again it skips both (finished); then
//! `macfn experiment report` turns the run directories into a README with both methods' rows,
//! and again, from its own copies of the runs, once the run directories are gone; and
//! `macfn experiment run` skips the runs finished in those copies.
//!
//! Budget: 2 rounds of 4 episodes and 10 updates, 2 test episodes per evaluation, per run;
//! about 30 s for both runs.

use std::time::Duration;

use macfn_tests::{domain, macfn_bin, python, Run};

const GRID: &str = r#"
name = "tiny"
description = "The experiment_grid test's grid."
methods = ["macfn", "maddpg"]
seeds = [0]
domains = { base = 60, count = 2 }
budget = { rounds = 2, episodes_per_round = 4, updates_per_round = 10, eval_episodes = 2 }
[[task]]
task = "robot-navigation-sparse"
launch = "launch/demo.toml"
agents = [2]
"#;

const IDS: [&str; 2] = ["tiny/robot-navigation-sparse-n2/macfn/seed0", "tiny/robot-navigation-sparse-n2/maddpg/seed0"];

/// Runs `macfn <args>` as `name` (from the repository root) until it exits; its exit code and output.
fn macfn(run: &mut Run, name: &str, args: &[&str], limit: Duration) -> anyhow::Result<(i32, String)> {
    let env = [("MACFN_PYTHON", python()?.display().to_string())];
    run.spawn(name, &macfn_bin()?, args, &env)?;
    let status = run.wait_exit(name, limit)?;
    Ok((status.code().unwrap_or(-1), run.log(name)))
}

fn attempts(dir: &std::path::Path) -> anyhow::Result<Vec<serde_json::Value>> {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("experiment_attempts.json"))?)?;
    Ok(v.as_array().cloned().unwrap_or_default())
}

#[test]
fn a_tiny_grid_runs_every_run_skips_them_when_finished_and_reports_both_methods() -> anyhow::Result<()> {
    let mut run = Run::new("experiment-grid")?;
    let grid = run.write("tiny.toml", GRID.as_bytes())?;
    let runs_dir = run.dir().join("runs");
    let out = run.dir().join("results");
    let d = domain("experiment_grid")?.to_string();
    let (grid_s, runs_s, out_s) = (grid.display().to_string(), runs_dir.display().to_string(), out.display().to_string());
    let run_args = ["experiment", "run", grid_s.as_str(), "--runs-dir", runs_s.as_str(), "--domain-id", d.as_str(), "--no-progress"];

    let (code, log) = macfn(&mut run, "run1", &run_args, Duration::from_secs(240))?;
    assert_eq!(code, 0, "macfn experiment run failed:\n{log}");
    assert!(log.contains("2 finished now, 0 already finished, 0 failed"), "{log}");
    for (id, method) in IDS.iter().zip(["macfn", "maddpg"]) {
        let dir = runs_dir.join(id);
        let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json"))?)?;
        let got = (summary["method"].as_str(), summary["task"].as_str(), summary["agents"].as_u64(), summary["rounds"].as_u64());
        assert_eq!(got, (Some(method), Some("robot-navigation-sparse"), Some(2), Some(2)), "{id}: {summary}");
        // Two rounds of 4 episodes x 12 steps.
        assert_eq!(summary["env_steps"].as_u64(), Some(96), "{id}: {summary}");
        let rounds = std::fs::read_to_string(dir.join("rounds.csv"))?;
        assert_eq!(rounds.lines().count(), 3, "{id}: header and two rounds:\n{rounds}");
        let a = attempts(&dir)?;
        assert_eq!(a.len(), 1, "{id}: {a:?}");
        assert_eq!((a[0]["exit"].as_i64(), a[0]["domain"].as_u64(), a[0]["rounds_after"].as_u64()), (Some(0), d.parse().ok(), Some(2)), "{id}");
        let launch_log = std::fs::read_to_string(dir.join("experiment.log"))?;
        assert!(launch_log.contains(&format!("--set method={method}")), "{id}: the launch did not get its method:\n{launch_log}");
    }

    // Again: both are finished, nothing is launched.
    let (code, log) = macfn(&mut run, "run2", &run_args, Duration::from_secs(60))?;
    assert_eq!(code, 0, "the second macfn experiment run failed:\n{log}");
    assert!(log.contains("0 finished now, 2 already finished, 0 failed"), "{log}");
    for id in IDS {
        assert_eq!(attempts(&runs_dir.join(id))?.len(), 1, "{id} was launched again");
    }

    // Cut after its last round, before its summary (the summary is gone, the rounds and the
    // checkpoint are there): resumed with the 0 rounds it lacks, it evaluates the checkpoint
    // and writes the summary; nothing is trained again.
    let cut = runs_dir.join(IDS[1]);
    let old: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(cut.join("summary.json"))?)?;
    std::fs::remove_file(cut.join("summary.json"))?;
    let (code, log) = macfn(&mut run, "run3", &run_args, Duration::from_secs(120))?;
    assert_eq!(code, 0, "resuming the cut run failed:\n{log}");
    assert!(log.contains("1 finished now, 1 already finished, 0 failed"), "{log}");
    let a = attempts(&cut)?;
    assert_eq!(a.len(), 2, "{a:?}");
    assert_eq!((a[1]["rounds_before"].as_u64(), a[1]["rounds_after"].as_u64(), a[1]["exit"].as_i64()), (Some(2), Some(2), Some(0)), "{a:?}");
    assert!(std::fs::read_to_string(cut.join("experiment.log"))?.contains("--set rounds=0"));
    let new: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(cut.join("summary.json"))?)?;
    let keys = |v: &serde_json::Value| (v["updates"].as_u64(), v["distinct_trajectories"].as_u64(), v["env_steps"].as_u64());
    assert_eq!(keys(&new), keys(&old), "the same training and data: {new}");
    assert_eq!((new["rounds"].as_u64(), new["first_round"].as_u64()), (Some(0), Some(3)), "{new}");
    assert_eq!(std::fs::read_to_string(cut.join("rounds.csv"))?.lines().count(), 3, "no round added");

    let report_args = ["experiment", "report", grid_s.as_str(), "--runs-dir", runs_s.as_str(), "--out", out_s.as_str(), "--paper", "none"];
    let (code, log) = macfn(&mut run, "report", &report_args, Duration::from_secs(60))?;
    assert_eq!(code, 0, "macfn experiment report failed:\n{log}");
    let md = std::fs::read_to_string(out.join("README.md"))?;
    assert!(md.contains("Runs: 2 of 2; 2 finished."), "{md}");
    for m in ["MACFN", "MADDPG"] {
        let rows = md.lines().filter(|l| l.starts_with(&format!("| {m} | "))).count();
        // The protocol's three tables, the greedy table, the distinctive trajectories' and the time per run.
        assert_eq!(rows, 6, "{m}: {md}");
    }
    // Every attempt names the commit it ran (this checkout's), so no column is said to mix code.
    let commit = a[0]["commit"].as_str().unwrap_or_default();
    assert!(commit.len() == 40 && commit.chars().all(|c| c.is_ascii_hexdigit()), "{a:?}");
    assert!(!md.contains("**Code versions mixed or not recorded**"), "{md}");
    // The runs against the report's copies of them: the same, run by run.
    let check_args = ["experiment", "check", grid_s.as_str(), "--runs-dir", runs_s.as_str(), "--results", out_s.as_str()];
    let (code, log) = macfn(&mut run, "check", &check_args, Duration::from_secs(60))?;
    assert_eq!(code, 0, "macfn experiment check failed:\n{log}");
    assert!(log.contains("2 of 2 runs of") && log.matches(": the same").count() == 2, "{log}");
    assert!(std::fs::metadata(out.join("tiny/robot-navigation-sparse-n2.png"))?.len() > 1000);
    // MACFN's flow-sampled episodes, read back from its bags.
    assert!(md.contains("](tiny/robot-navigation-sparse-n2-trajectories.png)"), "{md}");
    assert!(std::fs::metadata(out.join("tiny/robot-navigation-sparse-n2-trajectories.png"))?.len() > 1000);
    let csv = std::fs::read_to_string(out.join("tiny/rounds.csv"))?;
    assert_eq!(csv.lines().count(), 1 + 2 * 2, "{csv}");
    // The report keeps each run's small files beside itself (the method's own config among
    // them), not its bags or weights, and reports from them once the run directories are gone.
    for (id, config) in IDS.iter().zip(["train_config.json", "baseline_config.toml"]) {
        let (live, copy) = (runs_dir.join(id), out.join(id));
        for name in ["experiment.json", "experiment_attempts.json", "summary.json", "rounds.csv", config] {
            assert_eq!(std::fs::read(copy.join(name))?, std::fs::read(live.join(name))?, "{id}: {name}");
        }
        assert!(!copy.join("bags").exists() && !copy.join("checkpoint.safetensors").exists(), "{id}");
    }
    std::fs::remove_dir_all(&runs_dir)?;
    let (code, log) = macfn(&mut run, "report2", &report_args, Duration::from_secs(60))?;
    assert_eq!(code, 0, "macfn experiment report without the run directories failed:\n{log}");
    let again = std::fs::read_to_string(out.join("README.md"))?;
    assert!(again.contains("Runs: 2 of 2; 2 finished (2 read from their copies in"), "{again}");
    let table = |md: &str| md.lines().filter(|l| l.starts_with("| MACFN | ") || l.starts_with("| MADDPG | ")).map(str::to_owned).collect::<Vec<_>>();
    assert_eq!(table(&again), table(&md));
    assert_eq!(std::fs::read_to_string(out.join("tiny/rounds.csv"))?, csv);
    // Nor does `experiment run` launch them again where only the report's copies are left,
    // unless told to ignore them.
    let with_copies = [&run_args[..], &["--results", out_s.as_str()]].concat();
    let (code, log) = macfn(&mut run, "run4", &with_copies, Duration::from_secs(60))?;
    assert_eq!(code, 0, "macfn experiment run over the copies failed:\n{log}");
    assert!(log.contains("0 finished now, 2 already finished, 0 failed"), "{log}");
    assert!(!runs_dir.exists(), "nothing was launched, so no run directory was made");
    let dry = [&run_args[..], &["--dry-run", "--results", "none"]].concat();
    let (code, log) = macfn(&mut run, "dry", &dry, Duration::from_secs(60))?;
    assert_eq!(code, 0, "{log}");
    assert!(log.contains("2 runs of") && log.contains("(2 to run)"), "with --results none both are to run again:\n{log}");
    Ok(())
}
