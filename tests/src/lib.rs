//! The one cross-process harness of the tests and benches (tests/README.md): the domain
//! table ([`domain`]), the processes of a test ([`Run`]: spawn with a domain, wait by sync
//! points, stop, kill and clean up on drop), scenarios for the Python scenario player
//! ([`Scenario`], [`op`], [`Report`]), launch files of the loop, and where the `macfn`
//! binary and the venv's python are.

pub mod domains;
pub mod player;
pub mod procs;

pub use domains::{domain, domain_at};
pub use player::{op, Act, Report, Scenario};
pub use procs::{wait_until, Run};

use std::{
    path::{Path, PathBuf},
    time::Duration,
};

use anyhow::{bail, Context, Result};

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ is inside the workspace").to_owned()
}

/// The `macfn` binary: `$MACFN_BIN`, else `target/release/macfn` (built by scripts/setup.sh).
pub fn macfn_bin() -> Result<PathBuf> {
    let p = std::env::var_os("MACFN_BIN").map(PathBuf::from).unwrap_or_else(|| root().join("target/release/macfn"));
    if !p.exists() {
        bail!("{} is missing: run scripts/setup.sh (or scripts/test.sh), which builds it", p.display());
    }
    Ok(p)
}

/// The venv's python with rclpy and the bridge: `$MACFN_PYTHON`, else `.venv/bin/python`.
pub fn python() -> Result<PathBuf> {
    let p = std::env::var_os("MACFN_PYTHON").map(PathBuf::from).unwrap_or_else(|| root().join(".venv/bin/python"));
    if !p.exists() {
        bail!("{} is missing: run scripts/setup.sh, which creates the venv", p.display());
    }
    Ok(p)
}

/// A fresh temporary directory under target/ (kept on failure for inspection).
pub fn temp_dir(name: &str) -> Result<PathBuf> {
    let d = root().join("target/test-runs").join(format!("{name}-{}", std::process::id()));
    if d.exists() {
        std::fs::remove_dir_all(&d).with_context(|| format!("cannot clear {}", d.display()))?;
    }
    std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
    Ok(d)
}

/// Runs `macfn launch <file>` in `domain` until it exits, stopping it (and so its children)
/// after `limit`; returns the exit code and output. The log stays beside the file.
pub fn launch(file: &Path, domain: u16, limit: Duration) -> Result<(i32, String)> {
    launch_with(file, domain, limit, &[])
}

/// [`launch`] with more launcher arguments (`--set method=maddpg`, ...).
pub fn launch_with(file: &Path, domain: u16, limit: Duration, extra: &[&str]) -> Result<(i32, String)> {
    let name = file.file_stem().map_or("launch".into(), |s| s.to_string_lossy().into_owned());
    let dir = file.parent().context("a launch file in a directory")?;
    let mut run = Run::in_dir(dir);
    run.launch_with(&name, file, domain, limit, extra)
}

/// The lines a child prints on `stdout`, delivered on a channel by a reader thread
/// (so a test can wait for a line with a deadline).
pub fn stdout_lines(stdout: std::process::ChildStdout) -> std::sync::mpsc::Receiver<String> {
    use std::io::BufRead;
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// Fraction of the recorded actions of `agent` in `episodes` whose flow under the weights
/// in `weights` is at or above the 90th percentile of the flows of 500 fresh uniform
/// candidates in [-1, 1] at the same observation (1-D actions). A policy acting greedily
/// with those weights scores near 1; a uniform policy about 0.1.
pub fn top_decile_fraction(weights: &Path, episodes: &[&macfn_bags::Episode], agent: usize, rng: &mut impl rand::Rng) -> Result<f64> {
    let policy = macfn_flow::Policy::from_bytes(&std::fs::read(weights).with_context(|| format!("reading {}", weights.display()))?)?;
    let (mut high, mut total) = (0usize, 0usize);
    for e in episodes {
        for t in 0..e.steps() {
            let o: Vec<f32> = e.obs[agent][t].iter().map(|&v| v as f32).collect();
            let a = e.actions[agent][t][0] as f32;
            let mut acts: Vec<f32> = (0..500).map(|_| rng.gen_range(-1.0f32..=1.0)).collect();
            acts.push(a);
            let obs: Vec<f32> = acts.iter().flat_map(|_| o.iter().copied()).collect();
            let lf = policy.net().log_flow(&obs, &acts)?;
            let mut sorted = lf[..500].to_vec();
            sorted.sort_by(f32::total_cmp);
            high += usize::from(lf[500] >= sorted[450]);
            total += 1;
        }
    }
    Ok(high as f64 / total.max(1) as f64)
}

/// The `.mcap` files in `dir`, sorted by name.
pub fn bag_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut bags: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    bags.sort();
    Ok(bags)
}

/// What a loop launch file runs: `task` with `agents` agents, `macfn agent --k <agent_k>`.
#[derive(Debug, Clone, Copy)]
pub struct LoopTask<'a> {
    pub task: &'a str,
    pub agents: usize,
    pub agent_k: usize,
    /// Extra arguments of the bridge (e.g. `--stamp-origin-ns N`).
    pub bridge_args: &'a [&'a str],
}

impl LoopTask<'_> {
    /// robot-navigation-sparse with 2 agents.
    pub fn nav(agent_k: usize) -> Self {
        LoopTask { task: "robot-navigation-sparse", agents: 2, agent_k, bridge_args: &[] }
    }
}

/// A launch file for the loop: the bridge on `t.task` with `t.agents` agents, one
/// `macfn agent --k <t.agent_k>` per agent, `macfn record --out {run_dir}/bags
/// <recorder_args>` and the main process `macfn train --out {run_dir} <trainer_args>`.
pub fn loop_launch(name: &str, run_dir: &Path, t: LoopTask<'_>, recorder_args: &[&str], trainer_args: &[&str]) -> String {
    let list = |args: &[&str]| args.iter().map(|a| format!(", {a:?}")).collect::<String>();
    format!(
        r#"
[run]
name = "{name}"
run_dir = "{run}"
[[process]]
name = "bridge"
role = "bridge"
command = ["{{python}}", "-m", "macfn_bridge", "--task", "{task}", "--agents", "{agents}", "--action-timeout", "10"{bridge}]
[[process]]
name = "agent_{{i}}"
role = "agents"
count = {agents}
command = ["{{macfn}}", "agent", "--id", "{{i}}", "--k", "{agent_k}"]
[[process]]
name = "recorder"
role = "recorder"
command = ["{{macfn}}", "record", "--out", "{{run_dir}}/bags"{rec}]
[[process]]
name = "trainer"
role = "trainer"
main = true
command = ["{{macfn}}", "train", "--out", "{{run_dir}}"{train}]
"#,
        run = run_dir.display(),
        task = t.task,
        agents = t.agents,
        agent_k = t.agent_k,
        bridge = list(t.bridge_args),
        rec = list(recorder_args),
        train = list(trainer_args),
    )
}
