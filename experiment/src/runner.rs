//! Running a grid: one `macfn launch` per run, one after another, each in its own run
//! directory, ROS domain and namespace, its output in `<run>/experiment.log`.
//!
//! Resuming: before launching, the run directory is read against the run's spec
//! ([`classify`]): a run whose `summary.json` matches is skipped; a started one is launched
//! again in the same directory with the rounds it still lacks (the trainer resumes from
//! its `checkpoint.safetensors`, and its `--rounds` counts the rounds of that call); a
//! directory made by another spec, or with other settings than its trainer would be given
//! now ([`crate::settings`]: a config file changed since), is refused, never overwritten. A
//! run whose directory is gone but whose copy in the report's folder is finished is skipped
//! too ([`locate`]).
//! Ctrl-C (or SIGTERM) is passed to the running launch as SIGINT, which stops its processes
//! cleanly; the checkpoint stays, and the next `macfn experiment run` resumes that run.

use std::{
    collections::BTreeMap,
    io::Write as _,
    path::{Path, PathBuf},
    process::{Command, Stdio},
    sync::atomic::{AtomicBool, Ordering},
    time::{Duration, Instant, SystemTime},
};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use nix::{sys::signal, unistd::Pid};
use serde::{Deserialize, Serialize};

use crate::{
    grid::{takes_method, RunSpec},
    io_err, Error, Result,
};

/// `<run>/experiment.json`: the spec a run directory was made for.
pub const SPEC_FILE: &str = "experiment.json";
/// `<run>/experiment.log`: the launch's output, every attempt appended.
pub const LOG_FILE: &str = "experiment.log";
/// `<run>/experiment_attempts.json`: wall time and exit of every attempt.
pub const ATTEMPTS_FILE: &str = "experiment_attempts.json";
/// `<run>/experiment.lock`: held (an advisory `flock`) by the runner that is launching the
/// run, so that two runners over overlapping `--only` patterns never launch it twice; it
/// holds that runner's process id. The kernel drops the lock when the runner exits, however
/// it ends.
pub const LOCK_FILE: &str = "experiment.lock";
/// The trainer's checkpoint (a run with rounds done and without it cannot resume).
pub const CHECKPOINT: &str = "checkpoint.safetensors";
/// The trainer's state beside its checkpoint (a baseline's names its method).
pub const TRAINER_STATE: &str = "trainer_state.json";

/// What a run directory is made for; equal specs mean the same run.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpecFile {
    pub id: String,
    pub task: String,
    pub agents: usize,
    pub method: String,
    pub seed: u64,
    pub launch: String,
    pub rounds: usize,
    pub namespace: String,
    /// Every launch `--set` of the run (with `rounds` the whole run's).
    pub sets: BTreeMap<String, String>,
}

impl From<&RunSpec> for SpecFile {
    fn from(s: &RunSpec) -> Self {
        Self {
            id: s.id.clone(),
            task: s.task.clone(),
            agents: s.agents,
            method: s.method.clone(),
            seed: s.seed,
            launch: s.launch.display().to_string(),
            rounds: s.rounds,
            namespace: s.namespace.clone(),
            sets: s.sets.clone(),
        }
    }
}

impl SpecFile {
    /// The fields where `self` (on disk) and `want` differ, as "key: disk vs want".
    fn differences(&self, want: &SpecFile) -> Vec<String> {
        let mut d = Vec::new();
        let mut field = |k: &str, a: String, b: String| {
            if a != b {
                d.push(format!("{k} {a} there, {b} now"));
            }
        };
        field("id", self.id.clone(), want.id.clone());
        field("launch", self.launch.clone(), want.launch.clone());
        field("namespace", self.namespace.clone(), want.namespace.clone());
        let keys: std::collections::BTreeSet<&String> = self.sets.keys().chain(want.sets.keys()).collect();
        for k in keys {
            let show = |v: Option<&String>| v.map_or("(unset)".to_string(), |v| format!("{v:?}"));
            field(k, show(self.sets.get(k)), show(want.sets.get(k)));
        }
        d
    }
}

/// The method whose trainer made `dir` (its `trainer_state.json`: a baseline's names its
/// method, the flows' has no `method`); `None` before the trainer has saved a checkpoint.
pub fn trained_method(dir: &Path) -> Result<Option<String>> {
    let path = dir.join(TRAINER_STATE);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io_err(&path)(e)),
    };
    let v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| Error::Parse { path: path.display().to_string(), detail: format!("not a trainer state: {e}") })?;
    Ok(Some(match v.get("method") {
        None => "macfn".to_owned(),
        Some(serde_json::Value::String(m)) => m.clone(),
        Some(other) => return Err(Error::Parse { path: path.display().to_string(), detail: format!("method {other} is not a method name") }),
    }))
}

/// The fields of a finished run's `summary.json` (the trainer's `macfn_trainer::rounds::Summary`)
/// that the grid reads: what checks it against its spec, and what the report shows. A view
/// rather than the trainer's type, so that a run of which only the report's raw CSV is left
/// (rebuilt from it: `reconstructed` says from what) reads as well; such a run lacks the
/// fields the CSV does not hold, `greedy_return_before` among them.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct RunSummary {
    #[serde(default = "macfn_trainer::rounds::macfn_method")]
    pub method: String,
    pub task: String,
    pub agents: usize,
    /// Rounds of the trainer call that finished it, from `first_round`.
    pub rounds: usize,
    pub first_round: usize,
    pub distinct_trajectories: usize,
    pub distinct_threshold: f64,
    pub valid_return: Option<f64>,
    pub greedy_return_after: f64,
    #[serde(default)]
    pub greedy_return_before: Option<f64>,
    /// Set on a summary that the trainer did not write: where it was rebuilt from.
    #[serde(default)]
    pub reconstructed: Option<String>,
}

impl RunSummary {
    /// The last round of the run.
    pub fn last_round(&self) -> usize {
        macfn_trainer::rounds::last_round(self.first_round, self.rounds)
    }
}

/// Reads `<dir>/summary.json` as a [`RunSummary`] (`None` when there is none).
pub fn read_summary(dir: &Path) -> Result<Option<RunSummary>> {
    let path = dir.join("summary.json");
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
    serde_json::from_str(&text).map(Some).map_err(|e| Error::Parse { path: path.display().to_string(), detail: format!("not a trainer summary: {e}") })
}

/// What a run directory holds against its spec.
#[derive(Clone, Debug, PartialEq)]
pub enum RunState {
    /// No directory (or an empty one): the run starts from scratch.
    Fresh,
    /// `summary.json` matches the spec: skipped.
    Finished(Box<RunSummary>),
    /// Started, not finished: `rounds_done` rounds in `rounds.csv`; launched again for the rest.
    Partial { rounds_done: usize },
}

impl RunState {
    /// The state in a word or two, for counts: "to run", "finished", "partial".
    pub fn kind(&self) -> &'static str {
        match self {
            RunState::Fresh => "to run",
            RunState::Finished(_) => "finished",
            RunState::Partial { .. } => "partial",
        }
    }

    /// [`Self::kind`], with the rounds of a partial run, for listings.
    pub fn label(&self, spec: &RunSpec) -> String {
        match self {
            RunState::Partial { rounds_done } => format!("partial ({rounds_done}/{} rounds)", spec.rounds),
            other => other.kind().into(),
        }
    }
}

/// Where `spec` stands before a grid launches it: as its directory under `runs_dir` says
/// ([`classify`]), except that a run with no directory there (or an empty one) whose copy
/// under `archive` is finished counts as finished. `archive` is a report's folder
/// (`macfn experiment report --out`, which keeps each finished run's small files there:
/// [`crate::report::ARCHIVED`]), so results committed from another machine, or kept after
/// their run directories were lost, are not run again. A copy that does not match the spec
/// (another budget, say) is not a finished run: the run starts fresh, and the next report
/// replaces the copy with it. Also returns the directory the state was read from.
pub fn locate(root: &Path, spec: &RunSpec, runs_dir: &Path, archive: Option<&Path>) -> Result<(RunState, PathBuf)> {
    let dir = spec.dir(runs_dir);
    let state = classify(root, spec, &dir)?;
    if let (RunState::Fresh, Some(archive)) = (&state, archive) {
        let copy = spec.dir(archive);
        if let Ok(finished @ RunState::Finished(_)) = classify(root, spec, &copy) {
            return Ok((finished, copy));
        }
    }
    Ok((state, dir))
}

/// The columns of `rounds.csv` (`macfn_trainer::metrics::RoundRow`) the budget check reads.
#[derive(Deserialize)]
struct RoundSteps {
    round: usize,
    version: u64,
    updates: u64,
}

/// Whether a round of `<dir>/rounds.csv` trained more (or fewer) updates than its row says:
/// each row's `version` (updates so far) must step by its `updates` from the row before. A
/// resume from a checkpoint saved in the middle of a round (which this `macfn` never writes)
/// ran an interrupted round again on top of the part it had checkpointed: its row then counts
/// 500 updates where the version moved by more, and the round's episodes were collected twice.
fn overtrained(dir: &Path) -> Result<Option<String>> {
    let path = dir.join("rounds.csv");
    let mut before = 0;
    for r in csv::Reader::from_reader(complete_rows(dir)?.as_slice()).deserialize::<RoundSteps>() {
        let r = r.map_err(|e| Error::Parse { path: path.display().to_string(), detail: e.to_string() })?;
        if r.version != before + r.updates {
            return Ok(Some(format!(
                "rounds.csv's round {} moved the version from {before} to {} ({} updates) but counts {} updates",
                r.round,
                r.version,
                r.version.saturating_sub(before),
                r.updates
            )));
        }
        before = r.version;
    }
    Ok(None)
}

/// `<dir>/rounds.csv` up to its last newline (a crash may cut the last row short; empty when
/// there is no file).
fn complete_rows(dir: &Path) -> Result<Vec<u8>> {
    let path = dir.join("rounds.csv");
    match std::fs::read(&path) {
        Ok(mut bytes) => {
            bytes.truncate(bytes.iter().rposition(|&b| b == b'\n').map_or(0, |end| end + 1));
            Ok(bytes)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(io_err(&path)(e)),
    }
}

/// Complete rows of `<dir>/rounds.csv` (lines after the header ending in a newline).
pub fn rounds_done(dir: &Path) -> Result<usize> {
    Ok(complete_rows(dir)?.iter().filter(|&&b| b == b'\n').count().saturating_sub(1))
}

fn run_err(spec: &RunSpec, dir: &Path, detail: impl Into<String>) -> Error {
    Error::Run { run: spec.id.clone(), dir: dir.display().to_string(), detail: detail.into() }
}

/// Reads the run directory `dir` against `spec`: fresh, finished or partial; a directory
/// made for another spec, or with other settings than its trainer would be given now
/// ([`crate::settings::changed`]; `root`: the repository root, where the launch files and
/// configs are read), or one that cannot resume, is an error saying what to do.
pub fn classify(root: &Path, spec: &RunSpec, dir: &Path) -> Result<RunState> {
    let spec_path = dir.join(SPEC_FILE);
    if !spec_path.exists() {
        let empty = match std::fs::read_dir(dir) {
            // Empty but for a lock file (a runner that stopped before writing the spec).
            Ok(entries) => entries.filter_map(|e| e.ok()).all(|e| e.file_name() == LOCK_FILE),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => true,
            Err(e) => return Err(io_err(dir)(e)),
        };
        if empty {
            return Ok(RunState::Fresh);
        }
        return Err(run_err(
            spec,
            dir,
            format!("the directory exists but has no {SPEC_FILE}: it was not made by `macfn experiment run`; move it away or use another --runs-dir"),
        ));
    }
    let text = std::fs::read_to_string(&spec_path).map_err(io_err(&spec_path))?;
    let disk: SpecFile = serde_json::from_str(&text).map_err(|e| Error::Parse { path: spec_path.display().to_string(), detail: e.to_string() })?;
    let want = SpecFile::from(spec);
    let diff = disk.differences(&want);
    if !diff.is_empty() {
        return Err(run_err(spec, dir, format!("made for another spec ({}); delete the directory to rerun it, or use another --runs-dir", diff.join("; "))));
    }
    if let Some(m) = trained_method(dir)? {
        if m != spec.method {
            return Err(run_err(
                spec,
                dir,
                format!(
                    "its trainer trained {m}, the run is {}: `macfn train` will not resume it as another method; delete the directory to rerun it",
                    spec.method
                ),
            ));
        }
    }
    if let Some(why) = crate::settings::changed(root, spec, dir)? {
        return Err(run_err(spec, dir, format!("made with other settings: {why}; delete the directory to rerun it with these")));
    }
    if let Some(why) = overtrained(dir)? {
        return Err(run_err(
            spec,
            dir,
            format!("{why}, so it did not train on the budget (a round interrupted and trained again from a checkpoint saved in its middle); `macfn experiment run` runs such a copy in the report's folder again, and refuses such a run directory: delete it (and its copy) to rerun it"),
        ));
    }
    if let Some(s) = read_summary(dir)? {
        if s.method != spec.method {
            return Err(run_err(spec, dir, format!("summary.json is of method {}, the run is {}; delete the directory to rerun it", s.method, spec.method)));
        }
        if s.task != spec.task || s.agents != spec.agents || s.last_round() != spec.rounds {
            return Err(run_err(
                spec,
                dir,
                format!(
                    "summary.json is of {} with {} agents up to round {}, the spec says {} with {} agents and {} rounds; delete the directory to rerun it",
                    s.task,
                    s.agents,
                    s.last_round(),
                    spec.task,
                    spec.agents,
                    spec.rounds
                ),
            ));
        }
        return Ok(RunState::Finished(Box::new(s)));
    }
    let done = rounds_done(dir)?;
    if done > spec.rounds {
        return Err(run_err(spec, dir, format!("rounds.csv has {done} rounds, more than the spec's {}", spec.rounds)));
    }
    if done > 0 && !dir.join(CHECKPOINT).exists() {
        return Err(run_err(spec, dir, format!("rounds.csv has {done} rounds but there is no {CHECKPOINT} to resume from; delete the directory to rerun it")));
    }
    Ok(RunState::Partial { rounds_done: done })
}

/// The `macfn` arguments that launch (or resume) `spec` in `dir`: the launch file, run
/// directory, domain (`domain`, the run's unless pinned), namespace and every `--set`,
/// with `rounds` the rounds still to run. `method` is passed only to a launch file that
/// takes it ([`crate::grid::Grid::check_launch_files`] refuses other methods there).
pub fn launch_args(spec: &RunSpec, dir: &Path, rounds_done: usize, domain: u16, with_method: bool) -> Vec<String> {
    let mut args = vec![
        "launch".to_string(),
        spec.launch.display().to_string(),
        "--run-dir".into(),
        dir.display().to_string(),
        "--domain-id".into(),
        domain.to_string(),
        "--namespace".into(),
        spec.namespace.clone(),
    ];
    for (k, v) in &spec.sets {
        if k == "method" && !with_method {
            continue;
        }
        let v = if k == "rounds" { spec.rounds.saturating_sub(rounds_done).to_string() } else { v.clone() };
        args.push("--set".into());
        args.push(format!("{k}={v}"));
    }
    args
}

/// One attempt of a run (`experiment_attempts.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Attempt {
    /// Start, seconds since the Unix epoch.
    pub started: u64,
    pub wall_s: f64,
    pub rounds_before: usize,
    pub rounds_after: usize,
    /// The launch's exit code (None: killed by a signal).
    pub exit: Option<i32>,
    pub domain: u16,
    /// The repository's commit when the attempt started (`git rev-parse HEAD`; None: not a
    /// git checkout, or an attempt recorded before runs kept it).
    #[serde(default)]
    pub commit: Option<String>,
    /// Whether the tracked files were those of `commit` (`git status --porcelain
    /// --untracked-files=no` empty).
    #[serde(default)]
    pub clean: Option<bool>,
}

impl Attempt {
    /// The code version it ran: the commit's first 12 digits, `+changes` for a changed tree,
    /// `unknown` where it was not recorded.
    pub fn version(&self) -> String {
        match (&self.commit, self.clean) {
            (None, _) => "unknown".into(),
            (Some(c), Some(false)) => format!("{}+changes", &c[..c.len().min(12)]),
            (Some(c), _) => c[..c.len().min(12)].to_owned(),
        }
    }
}

/// The commit of the checkout at `root` and whether its tracked files are unchanged (None
/// where git or the checkout is not there).
pub fn source_version(root: &Path) -> (Option<String>, Option<bool>) {
    let git = |args: &[&str]| {
        Command::new("git")
            .arg("-C")
            .arg(root)
            .args(args)
            .stdin(Stdio::null())
            .stderr(Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    let commit = git(&["rev-parse", "HEAD"]).filter(|c| c.len() >= 7 && c.chars().all(|x| x.is_ascii_hexdigit()));
    let clean = commit.as_ref().and_then(|_| git(&["status", "--porcelain", "--untracked-files=no"])).map(|s| s.is_empty());
    (commit, clean)
}

/// Every attempt recorded in `dir`.
pub fn attempts(dir: &Path) -> Result<Vec<Attempt>> {
    let path = dir.join(ATTEMPTS_FILE);
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
    serde_json::from_str(&text).map_err(|e| Error::Parse { path: path.display().to_string(), detail: e.to_string() })
}

fn record_attempt(dir: &Path, a: Attempt) -> Result<()> {
    let mut all = attempts(dir)?;
    all.push(a);
    let text = serde_json::to_string_pretty(&all).expect("attempts serialise");
    macfn_trainer::write_atomic(&dir.join(ATTEMPTS_FILE), text.as_bytes())?;
    Ok(())
}

/// How one launch ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    Finished(Box<RunSummary>),
    /// Stopped by Ctrl-C/SIGTERM; resumable.
    Interrupted,
    /// The launch failed (exit code, or finished without a matching summary); see the log.
    Failed(String),
    /// Not launched, and why: another runner holds the run's lock, or finished the run
    /// while this one was on its way to it.
    Skipped(String),
}

/// The run directory's [`LOCK_FILE`], taken without waiting; `Err(why)` when another
/// process holds it (the holder's process id in `why`).
fn lock_run(dir: &Path) -> Result<std::result::Result<std::fs::File, String>> {
    let path = dir.join(LOCK_FILE);
    let mut file = std::fs::OpenOptions::new().create(true).truncate(false).read(true).write(true).open(&path).map_err(io_err(&path))?;
    match file.try_lock() {
        Ok(()) => {
            file.set_len(0).map_err(io_err(&path))?;
            writeln!(file, "{}", std::process::id()).map_err(io_err(&path))?;
            Ok(Ok(file))
        }
        Err(std::fs::TryLockError::WouldBlock) => {
            let holder = std::fs::read_to_string(&path).unwrap_or_default();
            let holder = holder.trim();
            let who = if holder.is_empty() { "another runner".to_string() } else { format!("another runner (process {holder})") };
            Ok(Err(format!("{who} is running it (it holds {})", path.display())))
        }
        Err(std::fs::TryLockError::Error(e)) => Err(io_err(&path)(e)),
    }
}

/// How to start `macfn launch`.
#[derive(Clone, Debug)]
pub struct Launcher {
    /// The `macfn` binary.
    pub macfn: PathBuf,
    /// The repository root: the launches' working directory (launch files and their
    /// relative paths are read from it).
    pub root: PathBuf,
    /// Extra environment of every launch (e.g. MACFN_PYTHON).
    pub env: Vec<(String, String)>,
}

impl Launcher {
    /// Launches (or resumes) `spec` in `dir`, its output appended to `dir/experiment.log`;
    /// `tick(rounds_done)` is called about every half second while it runs; `stop` set
    /// (Ctrl-C) passes SIGINT to the launch and waits for it to stop. The run's
    /// [`LOCK_FILE`] is held throughout; a run that another runner holds, or that is found
    /// finished once the lock is held, is [`Outcome::Skipped`].
    pub fn run(&self, spec: &RunSpec, dir: &Path, domain: u16, stop: &AtomicBool, mut tick: impl FnMut(usize)) -> Result<Outcome> {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
        let _lock = match lock_run(dir)? {
            Ok(file) => file,
            Err(why) => return Ok(Outcome::Skipped(why)),
        };
        let state = classify(&self.root, spec, dir)?;
        let before = match &state {
            RunState::Finished(_) => return Ok(Outcome::Skipped("another runner finished it meanwhile".into())),
            RunState::Fresh => 0,
            RunState::Partial { rounds_done } => *rounds_done,
        };
        let spec_text = serde_json::to_string_pretty(&SpecFile::from(spec)).expect("spec serialises");
        macfn_trainer::write_atomic(&dir.join(SPEC_FILE), spec_text.as_bytes())?;
        let args = launch_args(spec, dir, before, domain, takes_method(&self.root, spec)?);
        let log_path = dir.join(LOG_FILE);
        let mut log = std::fs::OpenOptions::new().create(true).append(true).open(&log_path).map_err(io_err(&log_path))?;
        let started = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let (commit, clean) = source_version(&self.root);
        writeln!(log, "== macfn experiment: {} (rounds done {before} of {}), at unix time {started}", spec.id, spec.rounds).map_err(io_err(&log_path))?;
        writeln!(log, "== {} {}", self.macfn.display(), args.join(" ")).map_err(io_err(&log_path))?;
        let err_log = log.try_clone().map_err(io_err(&log_path))?;
        let mut cmd = Command::new(&self.macfn);
        cmd.args(&args).current_dir(&self.root).envs(self.env.iter().cloned()).stdin(Stdio::null()).stdout(log).stderr(err_log);
        // Its own process group: a terminal's Ctrl-C reaches only us, and we stop the launch once.
        std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        let t0 = Instant::now();
        let mut child = cmd.spawn().map_err(|e| run_err(spec, dir, format!("cannot start {}: {e}", self.macfn.display())))?;
        let mut forwarded = false;
        let status = loop {
            if let Some(s) = child.try_wait().map_err(io_err(dir))? {
                break s;
            }
            if stop.load(Ordering::SeqCst) && !forwarded {
                let _ = signal::kill(Pid::from_raw(child.id() as i32), signal::Signal::SIGINT);
                forwarded = true;
            }
            tick(rounds_done(dir).unwrap_or(before));
            std::thread::sleep(Duration::from_millis(500));
        };
        let after = rounds_done(dir)?;
        record_attempt(
            dir,
            Attempt { started, wall_s: t0.elapsed().as_secs_f64(), rounds_before: before, rounds_after: after, exit: status.code(), domain, commit, clean },
        )?;
        if forwarded || status.code() == Some(130) {
            return Ok(Outcome::Interrupted);
        }
        if !status.success() {
            return Ok(Outcome::Failed(format!("macfn launch exited with {status}; see {}", log_path.display())));
        }
        match classify(&self.root, spec, dir)? {
            RunState::Finished(s) => Ok(Outcome::Finished(s)),
            other => Ok(Outcome::Failed(format!("macfn launch ended without a summary matching the run ({}); see {}", other.label(spec), log_path.display()))),
        }
    }
}

/// Options of [`run_grid`].
#[derive(Clone, Debug)]
pub struct GridRun {
    pub runs_dir: PathBuf,
    /// Pin every run to this domain (`--domain-id`, or the caller's ROS_DOMAIN_ID) instead of the grid's block.
    pub domain: Option<u16>,
    /// Show the progress bars (off: plain lines only).
    pub progress: bool,
    /// A report's folder: runs finished there are skipped too ([`locate`]); `None`: only `runs_dir` counts.
    pub archive: Option<PathBuf>,
}

/// What [`run_grid`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GridOutcome {
    pub skipped: Vec<String>,
    pub finished: Vec<String>,
    pub failed: Vec<(String, String)>,
    /// The run that was stopped by Ctrl-C (the grid stops there).
    pub interrupted: Option<String>,
}

/// Runs `runs` one after another (finished ones skipped), with a progress bar over them
/// and one over the current run's rounds; a run that fails before finishing a round is tried
/// once more, a failed run is reported and the next one starts; Ctrl-C stops the current run
/// (resumable) and the grid.
pub fn run_grid(launcher: &Launcher, runs: &[RunSpec], opts: &GridRun, stop: &AtomicBool) -> Result<GridOutcome> {
    // Refuse a conflicting directory before anything starts, not hours into the grid.
    let states: Vec<(RunState, PathBuf)> = runs.iter().map(|s| locate(&launcher.root, s, &opts.runs_dir, opts.archive.as_deref())).collect::<Result<_>>()?;
    let multi = MultiProgress::with_draw_target(if opts.progress { ProgressDrawTarget::stderr() } else { ProgressDrawTarget::hidden() });
    let grid_bar = multi.add(ProgressBar::new(runs.len() as u64));
    grid_bar.set_style(ProgressStyle::with_template("grid {pos}/{len} runs [{elapsed_precise}] {wide_bar} {msg}").expect("template"));
    let mut out = GridOutcome::default();
    let say = |line: String| {
        if opts.progress {
            multi.println(&line).ok();
        } else {
            eprintln!("{line}");
        }
    };
    for (spec, (state, read_from)) in runs.iter().zip(&states) {
        if let RunState::Finished(_) = state {
            if *read_from != spec.dir(&opts.runs_dir) {
                say(format!("[experiment] {}: finished in the report's copy {}; skipped", spec.id, read_from.display()));
            }
            out.skipped.push(spec.id.clone());
            grid_bar.inc(1);
            continue;
        }
        if stop.load(Ordering::SeqCst) {
            break;
        }
        let dir = spec.dir(&opts.runs_dir);
        let domain = opts.domain.unwrap_or(spec.domain);
        grid_bar.set_message(spec.id.clone());
        let run_bar = multi.add(ProgressBar::new(spec.rounds as u64));
        run_bar.set_style(ProgressStyle::with_template("  {msg} round {pos}/{len} [{elapsed_precise}] {bar:30}").expect("template"));
        run_bar.set_message(format!("{} (domain {domain})", spec.id));
        say(format!("[experiment] {}: {} -> {} (log {})", spec.id, state.label(spec), dir.display(), dir.join(LOG_FILE).display()));
        let t0 = Instant::now();
        let mut result = launcher.run(spec, &dir, domain, stop, |done| run_bar.set_position(done as u64));
        if let Ok(Outcome::Failed(why)) = &result {
            // A launch that failed before finishing a round is tried once more at once: the
            // start-up hang seen here (a RustDDS discovery deadlock while the recorder creates
            // its endpoints; BENCHMARKS.md "Experiment grid") is a race, not a property of the run.
            if attempts(&dir)?.last().is_some_and(|a| a.rounds_after == a.rounds_before) && !stop.load(Ordering::SeqCst) {
                say(format!("[experiment] {} failed before finishing a round ({why}); trying it once more", spec.id));
                result = launcher.run(spec, &dir, domain, stop, |done| run_bar.set_position(done as u64));
            }
        }
        run_bar.finish_and_clear();
        multi.remove(&run_bar);
        match result? {
            Outcome::Finished(s) => {
                say(format!(
                    "[experiment] {} finished in {:.0} s: greedy return {:.3} (before {}), {} valid distinctive trajectories",
                    spec.id,
                    t0.elapsed().as_secs_f64(),
                    s.greedy_return_after,
                    s.greedy_return_before.map_or("?".into(), |b| format!("{b:.3}")),
                    s.distinct_trajectories
                ));
                out.finished.push(spec.id.clone());
                grid_bar.inc(1);
            }
            Outcome::Interrupted => {
                say(format!("[experiment] {} interrupted; `macfn experiment run` again resumes it from its checkpoint", spec.id));
                out.interrupted = Some(spec.id.clone());
                break;
            }
            Outcome::Failed(why) => {
                say(format!("[experiment] {} FAILED: {why}", spec.id));
                out.failed.push((spec.id.clone(), why));
                grid_bar.inc(1);
            }
            Outcome::Skipped(why) => {
                say(format!("[experiment] {}: {why}; skipped", spec.id));
                out.skipped.push(spec.id.clone());
                grid_bar.inc(1);
            }
        }
    }
    grid_bar.finish_and_clear();
    Ok(out)
}

#[cfg(test)]
mod tests;
