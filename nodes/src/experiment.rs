//! `macfn experiment`: the paper's comparison as grids of launches. The grid
//! files are `experiments/*.toml`; everything here is argument parsing and the environment,
//! read once: the work is the `macfn-experiment` crate (no ROS in it; every run is a
//! `macfn launch` child process).

use std::{
    path::{Path, PathBuf},
    sync::{
        atomic::{AtomicBool, Ordering},
        Arc,
    },
};

use anyhow::{bail, Context as _, Result};
use macfn_experiment::{
    export,
    grid::{Grid, RunSpec},
    paper::PaperNumbers,
    report::{self, ReportOptions},
    runner::{self, GridRun, Launcher},
};

/// `macfn experiment <command>`.
#[derive(Debug, clap::Subcommand)]
pub enum ExperimentCmd {
    /// Run a grid: one `macfn launch` per run (task x N x method x seed), one after another, each in
    /// its own run directory <runs-dir>/<grid>/<task>-n<N>/<method>/seed<s>, ROS domain and
    /// namespace, its output in <run>/experiment.log. Resumable: finished runs are skipped, an
    /// interrupted run continues from its checkpoint, a run that fails before finishing a round
    /// is tried once more at once; Ctrl-C stops the current run cleanly.
    /// Run it from the repository root. Exit code: 0 every selected run finished, 1 one failed
    /// (the others still ran; see its experiment.log), 130 interrupted (run it again to resume).
    Run(RunArgs),
    /// Write the grid as jobs for an existing scheduler: a GNU parallel command list (one line per
    /// run, each with its ROS_DOMAIN_ID) or a Slurm array script (the task id picks run and domain).
    Export(ExportArgs),
    /// Turn the run directories into <out>/README.md: tables of the final greedy test return and of
    /// the valid distinctive trajectories (mean ± std over seeds, best in bold) beside the paper's
    /// Tables 1 and 2, curves against environment steps with std bands (PNG), the raw CSV. No ROS.
    Report(ReportArgs),
    /// Check that runs made again reproduce the committed ones exactly: every round's greedy test
    /// return, distinctive trajectories and updates, and the run's final figures, of each selected
    /// run under --runs-dir against its copy in --results. Make them again first, at the commit to
    /// check, in a fresh directory:
    ///   macfn experiment run experiments/small.toml --only 'small/robot-navigation-sparse-n2/*/seed0' --runs-dir /tmp/again --results none
    ///   macfn experiment check experiments/small.toml --only 'small/robot-navigation-sparse-n2/*/seed0' --runs-dir /tmp/again
    /// Exit code: 0 every selected run is the same, 1 one differs or is missing (each is named).
    Check(CheckArgs),
}

#[derive(Debug, Clone, clap::Args)]
pub struct CheckArgs {
    #[command(flatten)]
    pub sel: Selection,
    /// The committed runs: the report's folder.
    #[arg(long, default_value = "results")]
    pub results: PathBuf,
}

/// Which runs of a grid, and where they live.
#[derive(Debug, Clone, clap::Args)]
pub struct Selection {
    /// The grid file (experiments/small.toml, agents.toml, paper.toml).
    pub grid: PathBuf,
    /// Directory of the run directories.
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Only the runs whose id matches this glob (repeatable), e.g. '*/macfn/*' or
    /// 'small/food-collection-sparse-n3/*/seed0'; ids: <grid runs>/<task>-n<N>/<method>/seed<s>.
    #[arg(long)]
    pub only: Vec<String>,
    /// First ROS domain of the grid's block (default: the grid file's `domains.base`).
    #[arg(long)]
    pub domain_base: Option<u16>,
    /// Domains in the block: run k gets base + k % count (default: the grid file's `domains.count`).
    #[arg(long)]
    pub domain_count: Option<u16>,
}

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub sel: Selection,
    /// List the runs, their state (to run, partial, finished) and launch commands; start nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Every run in this ROS domain instead of the grid's block (also: the caller's ROS_DOMAIN_ID).
    #[arg(long)]
    pub domain_id: Option<u16>,
    /// No progress bars (plain lines: for job schedulers and logs).
    #[arg(long)]
    pub no_progress: bool,
    /// The report's folder (`macfn experiment report --out`): a run with no directory under
    /// --runs-dir whose copy there is finished counts as finished and is skipped, so the committed
    /// results are not run again where the run directories are gone. "none": only --runs-dir counts
    /// (to rerun them here).
    #[arg(long, default_value = "results")]
    pub results: String,
}

#[derive(Debug, Clone, clap::Args)]
pub struct ExportArgs {
    #[command(flatten)]
    pub sel: Selection,
    /// parallel (a GNU parallel command list: `parallel -j 2 < jobs.txt`) or slurm (`sbatch job.sh`).
    #[arg(long, value_parser = ["parallel", "slurm"])]
    pub format: String,
    /// Write here instead of stdout.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The jobs' --results (as `macfn experiment run`'s): runs finished in this report folder are
    /// skipped; "none" to make them all again (a rerun at another commit).
    #[arg(long, default_value = "results")]
    pub results: String,
}

#[derive(Debug, Clone, clap::Args)]
pub struct ReportArgs {
    /// Grid files; default: every grid in experiments/ that has runs under --runs-dir or --out.
    pub grids: Vec<PathBuf>,
    /// Directory of the run directories.
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Output directory: README.md, one folder per grid (PNGs, rounds.csv), and a copy of every
    /// finished run's small files (spec, attempts, summary, rounds.csv, configs; not the bags or
    /// weights) under <out>/<grid runs>/<task>-n<N>/<method>/seed<s>/. A run whose directory is
    /// not under --runs-dir is read from that copy, so committed results regenerate anywhere.
    #[arg(long, default_value = "results")]
    pub out: PathBuf,
    /// The paper's numbers, shown beside our tables ("none" for no paper tables).
    #[arg(long, default_value = "experiments/paper_numbers.toml")]
    pub paper: String,
}

/// The selected runs of `sel`'s grid.
fn select(sel: &Selection) -> Result<(Grid, Vec<RunSpec>)> {
    let grid = Grid::load(&sel.grid)?;
    let base = sel.domain_base.unwrap_or(grid.domain_base);
    let count = sel.domain_count.unwrap_or(grid.domain_count);
    if count == 0 || u32::from(base) + u32::from(count) - 1 > u32::from(macfn_experiment::grid::MAX_DOMAIN) {
        bail!("--domain-base {base} --domain-count {count}: the block must be non-empty and within the ROS domains 0..={}", macfn_experiment::grid::MAX_DOMAIN);
    }
    let all = grid.expand_with(base, count);
    if sel.only.is_empty() {
        return Ok((grid, all));
    }
    let mut patterns = Vec::new();
    for p in &sel.only {
        let pat = glob::Pattern::new(p).with_context(|| format!("--only {p:?} is not a glob pattern"))?;
        if !all.iter().any(|r| pat.matches(&r.id)) {
            bail!("--only {p:?} matches no run of {} (ids look like {})", sel.grid.display(), all[0].id);
        }
        patterns.push(pat);
    }
    let picked = all.into_iter().filter(|r| patterns.iter().any(|p| p.matches(&r.id))).collect();
    Ok((grid, picked))
}

/// Environment every launch gets where the caller has not set it (what scripts/env.sh sets).
fn child_env(root: &Path) -> Vec<(String, String)> {
    let mut env = Vec::new();
    for (var, rel) in [("MACFN_PYTHON", ".venv/bin/python"), ("MACFN_TOPICS", "msgs/topics.toml")] {
        let path = root.join(rel);
        if std::env::var_os(var).is_none() && path.exists() {
            env.push((var.to_owned(), path.display().to_string()));
        }
    }
    env
}

pub fn run(cmd: ExperimentCmd) -> Result<i32> {
    let root = std::env::current_dir().context("cannot read the current directory")?;
    match cmd {
        ExperimentCmd::Run(a) => run_grid(a, &root),
        ExperimentCmd::Export(a) => export_grid(a, &root),
        ExperimentCmd::Report(a) => report_grids(a, &root),
        ExperimentCmd::Check(a) => check_runs(a),
    }
}

fn check_runs(a: CheckArgs) -> Result<i32> {
    let (grid, runs) = select(&a.sel)?;
    let mut failed = 0;
    for c in macfn_experiment::reproduce::compare(&runs, &a.sel.runs_dir, &a.results)? {
        match c.verdict {
            macfn_experiment::reproduce::Verdict::Same => println!("{}: the same", c.id),
            macfn_experiment::reproduce::Verdict::Differs(d) => {
                failed += 1;
                println!("{}: DIFFERS\n    {}", c.id, d.join("\n    "));
            }
            macfn_experiment::reproduce::Verdict::Missing(why) => {
                failed += 1;
                println!("{}: MISSING: {why}", c.id);
            }
        }
    }
    println!("{} of {} runs of {} reproduce the committed ones in {}", runs.len() - failed, runs.len(), grid.path.display(), a.results.display());
    Ok(i32::from(failed > 0))
}

fn run_grid(a: RunArgs, root: &Path) -> Result<i32> {
    let (grid, runs) = select(&a.sel)?;
    grid.check_launch_files(root)?;
    let pinned = match a.domain_id {
        Some(d) => Some(d),
        None => crate::ros::domain_id_in_env()?,
    };
    let macfn = std::env::current_exe().context("cannot locate the macfn binary")?;
    let archive = (a.results != "none").then(|| PathBuf::from(&a.results));
    if a.dry_run {
        let mut counts = std::collections::BTreeMap::<&str, usize>::new();
        for r in &runs {
            let dir = r.dir(&a.sel.runs_dir);
            let (kind, state, done) = match runner::locate(root, r, &a.sel.runs_dir, archive.as_deref()) {
                Ok((s, from)) => {
                    let done = match &s {
                        runner::RunState::Partial { rounds_done } => *rounds_done,
                        _ => 0,
                    };
                    let copy = if from == dir { String::new() } else { format!(" (the report's copy in {})", from.display()) };
                    (s.kind(), format!("{}{copy}", s.label(r)), done)
                }
                Err(e) => ("cannot run", format!("CANNOT RUN: {e}"), 0),
            };
            *counts.entry(kind).or_default() += 1;
            let args = runner::launch_args(r, &dir, done, pinned.unwrap_or(r.domain), macfn_experiment::grid::takes_method(root, r)?);
            println!("{:<60} {state}\n    {} {}", r.id, macfn.display(), args.join(" "));
        }
        let shown: Vec<String> = counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
        println!("{} runs of {} ({})", runs.len(), grid.path.display(), shown.join(", "));
        return Ok(0);
    }
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)).context("cannot install the Ctrl-C handler")?;
    let launcher = Launcher { macfn, root: root.to_owned(), env: child_env(root) };
    let opts = GridRun { runs_dir: a.sel.runs_dir.clone(), domain: pinned, progress: !a.no_progress, archive };
    let out = runner::run_grid(&launcher, &runs, &opts, &stop)?;
    eprintln!(
        "[experiment] {}: {} finished now, {} already finished, {} failed{}",
        grid.path.display(),
        out.finished.len(),
        out.skipped.len(),
        out.failed.len(),
        out.interrupted.as_ref().map_or(String::new(), |r| format!(", interrupted at {r} (run the same command again to resume)"))
    );
    for (id, why) in &out.failed {
        eprintln!("[experiment] failed: {id}: {why}");
    }
    Ok(if out.interrupted.is_some() {
        130
    } else if out.failed.is_empty() {
        0
    } else {
        1
    })
}

fn export_grid(a: ExportArgs, root: &Path) -> Result<i32> {
    let (grid, runs) = select(&a.sel)?;
    grid.check_launch_files(root)?;
    let jobs = export::Jobs {
        root: root.to_owned(),
        macfn: std::env::current_exe().context("cannot locate the macfn binary")?,
        grid: a.sel.grid.clone(),
        runs_dir: a.sel.runs_dir.clone(),
        results: a.results.clone(),
    };
    let text = match a.format.as_str() {
        "parallel" => export::parallel(&jobs, &runs),
        _ => export::slurm(&jobs, &runs, &format!("macfn-{}", grid.name)),
    };
    match &a.out {
        Some(p) => {
            std::fs::write(p, &text).with_context(|| format!("cannot write {}", p.display()))?;
            eprintln!("[experiment] {} jobs of {} -> {}", runs.len(), grid.path.display(), p.display());
        }
        None => print!("{text}"),
    }
    Ok(0)
}

fn report_grids(a: ReportArgs, root: &Path) -> Result<i32> {
    let mut grids = Vec::new();
    if a.grids.is_empty() {
        let dir = root.join("experiments");
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .with_context(|| format!("cannot list {} (or name the grid files)", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml") && p.file_name().is_some_and(|n| n != "paper_numbers.toml"))
            // Named as from the repository root (experiments/small.toml), as the report prints them.
            .map(|p| p.strip_prefix(root).map(Path::to_path_buf).unwrap_or(p))
            .collect();
        files.sort();
        for f in files {
            let g = Grid::load(&f)?;
            if a.runs_dir.join(&g.runs).is_dir() || a.out.join(&g.runs).is_dir() {
                grids.push(g);
            }
        }
        if grids.is_empty() {
            bail!(
                "no grid in {} has run directories under {} or {}: run one first, or name the grid files",
                dir.display(),
                a.runs_dir.display(),
                a.out.display()
            );
        }
    } else {
        for f in &a.grids {
            grids.push(Grid::load(f)?);
        }
    }
    let paper = match a.paper.as_str() {
        "none" => None,
        p => Some(PaperNumbers::load(Path::new(p))?),
    };
    let command = format!(
        "macfn experiment report {} --runs-dir {} --out {}",
        grids.iter().map(|g| g.path.display().to_string()).collect::<Vec<_>>().join(" "),
        a.runs_dir.display(),
        a.out.display()
    );
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let written = report::write_report(&grids, &ReportOptions { root: root.to_owned(), runs_dir: a.runs_dir.clone(), out: a.out.clone(), paper, command })?;
    let counts: Vec<String> = written.counts.iter().map(|(k, v)| format!("{v} {k}")).collect();
    println!(
        "report: {} ({} pictures, {} CSV files); runs: {}; {} finished runs copied to {}",
        written.readme.display(),
        written.pictures.len(),
        written.csvs.len(),
        counts.join(", "),
        written.archived,
        a.out.display()
    );
    Ok(0)
}
