//! A grid file (`experiments/*.toml`): tasks x agent counts x methods x seeds, one budget of
//! launch `--set`s for every method. Parsed raw ([`RawGrid`], unknown keys refused), then
//! validated into a [`Grid`] that cannot be wrong (known tasks and methods, agent counts the
//! task has, no empty or repeated lists, domains within the ROS range), then expanded into
//! one [`RunSpec`] per run, each with a deterministic id (its run directory under the runs
//! directory), its own ROS domain from the grid's block and its own namespace.

use std::{
    collections::{BTreeMap, BTreeSet},
    path::{Path, PathBuf},
};

use serde::Deserialize;

use crate::{io_err, Error, Result};

/// The names of the methods of the comparison, in the registry's order (`macfn_trainer::methods`).
pub fn method_names() -> Vec<&'static str> {
    macfn_trainer::methods::METHODS.iter().map(|m| m.name).collect()
}

/// The largest ROS domain id that works with the default port mapping (tests/domains.toml).
pub const MAX_DOMAIN: u16 = 101;

/// Launch variables the grid sets itself (per run), never through `budget` or `set`.
const RESERVED: [&str; 9] = ["task", "agents", "seed", "method", "run_dir", "name", "time", "i", "macfn"];

/// The grid file as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawGrid {
    /// Name of the grid (the report's section, the default `runs`).
    pub name: String,
    /// Group of the run directories: `<runs-dir>/<runs>/<task>-n<N>/<method>/seed<s>`.
    /// Two grids with the same `runs` share the runs they have in common (their specs must
    /// then agree, which is checked when a run directory is reused). Default: `name`.
    pub runs: Option<String>,
    /// One sentence on what the grid is for (shown in the report).
    #[serde(default)]
    pub description: String,
    /// Methods, each one of the registry's (`macfn_trainer::methods`).
    pub methods: Vec<String>,
    /// Seeds (the launch files' `seed`: the bridge's and the trainer's).
    pub seeds: Vec<u64>,
    /// The ROS domains of the runs: run k (in grid order) gets `base + k % count`.
    pub domains: RawDomains,
    /// Launch `--set`s of every run (every task, every method): the budget. Must set `rounds`.
    pub budget: BTreeMap<String, toml::Value>,
    /// The tasks, in the order of the report's columns.
    #[serde(rename = "task")]
    pub tasks: Vec<RawTask>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawDomains {
    pub base: u16,
    pub count: u16,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTask {
    /// The task, as its launch file names it (`[run.vars] task`; checked against it).
    pub task: String,
    /// The launch file (relative to the repository root, where `macfn experiment` runs).
    pub launch: PathBuf,
    /// Agent counts.
    pub agents: Vec<usize>,
    /// Launch `--set`s of this task's runs (every method the same), over `budget`.
    #[serde(default)]
    pub set: BTreeMap<String, toml::Value>,
}

/// A validated grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    /// The file it came from (as given).
    pub path: PathBuf,
    pub name: String,
    pub runs: String,
    pub description: String,
    pub methods: Vec<String>,
    pub seeds: Vec<u64>,
    pub domain_base: u16,
    pub domain_count: u16,
    pub tasks: Vec<GridTask>,
}

/// One task of a grid with its resolved `--set`s (budget, then the task's own).
#[derive(Clone, Debug, PartialEq)]
pub struct GridTask {
    /// The task's name (the bridge's, and its launch file's `task`).
    pub task: String,
    pub launch: PathBuf,
    pub agents: Vec<usize>,
    pub sets: BTreeMap<String, String>,
    /// Rounds of every run (`rounds` of the sets).
    pub rounds: usize,
}

/// One run of a grid.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunSpec {
    /// Position in the grid (tasks, then agent counts, then methods, then seeds).
    pub index: usize,
    /// `<runs>/<task>-n<N>/<method>/seed<s>`: the run directory under the runs directory.
    pub id: String,
    pub task: String,
    pub agents: usize,
    pub method: String,
    pub seed: u64,
    pub launch: PathBuf,
    /// Every `--set` of the launch (budget, the task's, and task, agents, seed, method).
    pub sets: BTreeMap<String, String>,
    /// Rounds of the whole run (a resumed run is launched with the rounds it still lacks).
    pub rounds: usize,
    pub domain: u16,
    /// The run's ROS namespace, fixed by its id (a resumed run reads the bags it recorded).
    pub namespace: String,
}

impl RunSpec {
    /// The run directory under `runs_dir`.
    pub fn dir(&self, runs_dir: &Path) -> PathBuf {
        runs_dir.join(&self.id)
    }

    /// The report's column of this run: `<task>` plus `N = n`.
    pub fn column(&self) -> (String, usize) {
        (self.task.clone(), self.agents)
    }
}

fn grid_err(path: &Path, detail: impl Into<String>) -> Error {
    Error::Grid { path: path.display().to_string(), detail: detail.into() }
}

/// A name usable in a directory and a ROS namespace segment: a letter, then letters,
/// digits, '-' and '_'.
fn check_name(path: &Path, key: &str, s: &str) -> Result<()> {
    let mut chars = s.chars();
    let ok = chars.next().is_some_and(|c| c.is_ascii_alphabetic()) && chars.all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(grid_err(path, format!("{key} = {s:?}: use a letter, then letters, digits, '-' or '_'")))
    }
}

/// A launch variable's value as text (launch files substitute text).
fn value_text(path: &Path, key: &str, v: &toml::Value) -> Result<String> {
    match v {
        toml::Value::String(s) => Ok(s.clone()),
        toml::Value::Integer(i) => Ok(i.to_string()),
        toml::Value::Float(f) => Ok(f.to_string()),
        toml::Value::Boolean(b) => Ok(b.to_string()),
        _ => Err(grid_err(path, format!("{key}: a launch --set value is a string, number or boolean, not {}", v.type_str()))),
    }
}

fn no_repeats<T: Ord + std::fmt::Debug>(path: &Path, key: &str, items: &[T]) -> Result<()> {
    let mut seen = BTreeSet::new();
    for x in items {
        if !seen.insert(x) {
            return Err(grid_err(path, format!("{key} lists {x:?} twice")));
        }
    }
    if items.is_empty() {
        return Err(grid_err(path, format!("{key} is empty")));
    }
    Ok(())
}

fn sets(path: &Path, key: &str, raw: &BTreeMap<String, toml::Value>, into: &mut BTreeMap<String, String>) -> Result<()> {
    for (k, v) in raw {
        if RESERVED.contains(&k.as_str()) {
            return Err(grid_err(path, format!("{key}.{k}: {k} is set by the grid for every run (tasks, agents, seeds, methods), not as a --set")));
        }
        if k.is_empty() || !k.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(grid_err(path, format!("{key}: {k:?} is not a launch variable name (letters, digits, '_')")));
        }
        into.insert(k.clone(), value_text(path, &format!("{key}.{k}"), v)?);
    }
    Ok(())
}

impl Grid {
    /// Reads and validates the grid file at `path`.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(io_err(path))?;
        Self::parse(path, &text)
    }

    /// Validates the grid text (`path` names it in errors).
    pub fn parse(path: &Path, text: &str) -> Result<Self> {
        let raw: RawGrid = toml::from_str(text).map_err(|e| grid_err(path, format!("not a valid grid file: {e}")))?;
        check_name(path, "name", &raw.name)?;
        let runs = raw.runs.clone().unwrap_or_else(|| raw.name.clone());
        check_name(path, "runs", &runs)?;
        no_repeats(path, "methods", &raw.methods)?;
        for m in &raw.methods {
            if macfn_trainer::methods::method(m).is_none() {
                return Err(grid_err(path, format!("methods: unknown method {m:?} (known: {})", macfn_trainer::methods::names())));
            }
        }
        no_repeats(path, "seeds", &raw.seeds)?;
        let d = &raw.domains;
        if d.count == 0 {
            return Err(grid_err(path, "domains.count is 0 (at least 1)"));
        }
        let last = u32::from(d.base) + u32::from(d.count) - 1;
        if last > u32::from(MAX_DOMAIN) {
            return Err(grid_err(
                path,
                format!("domains: base {} + count {} reaches domain {last}, outside the ROS domains 0..={MAX_DOMAIN}", d.base, d.count),
            ));
        }
        let mut budget = BTreeMap::new();
        sets(path, "budget", &raw.budget, &mut budget)?;
        if raw.tasks.is_empty() {
            return Err(grid_err(path, "task is empty: add at least one [[task]]"));
        }
        let mut tasks: Vec<GridTask> = Vec::new();
        for (k, t) in raw.tasks.iter().enumerate() {
            let key = format!("task[{k}] ({})", t.task);
            if t.task.is_empty() || !t.task.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
                return Err(grid_err(path, format!("task[{k}].task: {:?} is not a task name (letters, digits, '-' and '_')", t.task)));
            }
            if tasks.iter().any(|o| o.task == t.task) {
                return Err(grid_err(path, format!("{key}: the task is listed twice (give one [[task]] several agents instead)")));
            }
            no_repeats(path, &format!("{key}.agents"), &t.agents)?;
            if t.agents.contains(&0) {
                return Err(grid_err(path, format!("{key}.agents: 0 agents")));
            }
            let mut all = budget.clone();
            sets(path, &format!("{key}.set"), &t.set, &mut all)?;
            let Some(r) = all.get("rounds") else {
                return Err(grid_err(path, format!("{key}: no rounds in budget or set (the run's length, needed to resume it)")));
            };
            let rounds: usize = r.parse().ok().filter(|&r| r > 0).ok_or_else(|| grid_err(path, format!("{key}: rounds = {r:?} is not a positive integer")))?;
            if t.launch.as_os_str().is_empty() {
                return Err(grid_err(path, format!("{key}.launch is empty")));
            }
            tasks.push(GridTask { task: t.task.clone(), launch: t.launch.clone(), agents: t.agents.clone(), sets: all, rounds });
        }
        Ok(Self {
            path: path.to_owned(),
            name: raw.name,
            runs,
            description: raw.description,
            methods: raw.methods,
            seeds: raw.seeds,
            domain_base: d.base,
            domain_count: d.count,
            tasks,
        })
    }

    /// Every run, in grid order; domains from `base .. base + count` (the grid's unless given).
    pub fn expand(&self) -> Vec<RunSpec> {
        self.expand_with(self.domain_base, self.domain_count)
    }

    /// [`Grid::expand`] with another domain block (`macfn experiment --domain-base/--domain-count`).
    pub fn expand_with(&self, base: u16, count: u16) -> Vec<RunSpec> {
        let mut out = Vec::new();
        for t in &self.tasks {
            for &n in &t.agents {
                for m in &self.methods {
                    for &s in &self.seeds {
                        let index = out.len();
                        let cell = format!("{}-n{n}", t.task);
                        let mut sets = t.sets.clone();
                        sets.insert("task".into(), t.task.clone());
                        sets.insert("agents".into(), n.to_string());
                        sets.insert("seed".into(), s.to_string());
                        sets.insert("method".into(), m.clone());
                        let namespace = format!("/exp_{}/{}_n{n}/{m}/seed{s}", self.runs, t.task).replace('-', "_");
                        out.push(RunSpec {
                            index,
                            id: format!("{}/{cell}/{m}/seed{s}", self.runs),
                            task: t.task.clone(),
                            agents: n,
                            method: m.clone(),
                            seed: s,
                            launch: t.launch.clone(),
                            sets,
                            rounds: t.rounds,
                            domain: base + (index % usize::from(count.max(1))) as u16,
                            namespace,
                        });
                    }
                }
            }
        }
        out
    }

    /// The report's columns in grid order: (task, N).
    pub fn columns(&self) -> Vec<(String, usize)> {
        self.tasks.iter().flat_map(|t| t.agents.iter().map(move |&n| (t.task.to_owned(), n))).collect()
    }

    /// Checks every task's launch file (under `root`) against the grid: it exists and parses,
    /// it is the task's (its `[run.vars] task`), and every `--set` the grid gives is a
    /// `{placeholder}` of it (a `--set` it lacks would change nothing, silently). A method other
    /// than macfn needs the file to take `{method}`, or the run would train MACFN under another name.
    pub fn check_launch_files(&self, root: &Path) -> Result<()> {
        for t in &self.tasks {
            let file = root.join(&t.launch);
            let launch = macfn_launchfile::LaunchFile::load(&file).map_err(|e| grid_err(&self.path, format!("task {}: {e}", t.task)))?;
            match launch.run.vars.get("task") {
                Some(task) if *task == t.task => {}
                other => {
                    return Err(grid_err(
                        &self.path,
                        format!("task {}: {} is the launch file of task {other:?} ([run.vars] task), not of {}", t.task, t.launch.display(), t.task),
                    ))
                }
            }
            let placeholders = launch_placeholders(&file)?;
            let mut keys: Vec<&str> = t.sets.keys().map(String::as_str).collect();
            keys.extend(["task", "agents", "seed"]);
            for k in keys {
                if !placeholders.contains(k) {
                    return Err(grid_err(
                        &self.path,
                        format!("task {}: {} has no {{{k}}} placeholder, so --set {k}=... would change nothing", t.task, t.launch.display()),
                    ));
                }
            }
            if !placeholders.contains("method") {
                if let Some(m) = self.methods.iter().find(|m| *m != "macfn") {
                    return Err(grid_err(
                        &self.path,
                        format!(
                            "task {}: {} takes no {{method}}, so method {m} would train MACFN (the trainer trains only MACFN until the \
                             baselines are in its loop); run the MACFN runs with --only '*/macfn/*'",
                            t.task,
                            t.launch.display()
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}

/// Whether `spec`'s launch file takes `{method}` (then `--set method=` is passed).
pub fn takes_method(root: &Path, spec: &RunSpec) -> Result<bool> {
    Ok(launch_placeholders(&root.join(&spec.launch))?.contains("method"))
}

/// The `{placeholders}` of a launch file's commands, names, counts, env and run directory
/// (the keys a `--set` can change).
pub fn launch_placeholders(path: &Path) -> Result<BTreeSet<String>> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let value: toml::Value = toml::from_str(&text).map_err(|e| Error::Parse { path: path.display().to_string(), detail: format!("not a launch file: {e}") })?;
    let mut out = BTreeSet::new();
    fn walk(v: &toml::Value, out: &mut BTreeSet<String>) {
        match v {
            toml::Value::String(s) => {
                let mut rest = s.as_str();
                while let Some(i) = rest.find('{') {
                    rest = &rest[i + 1..];
                    if let Some(j) = rest.find('}') {
                        out.insert(rest[..j].to_owned());
                        rest = &rest[j + 1..];
                    }
                }
            }
            toml::Value::Array(a) => a.iter().for_each(|x| walk(x, out)),
            toml::Value::Table(t) => t.values().for_each(|x| walk(x, out)),
            _ => {}
        }
    }
    let Some(procs) = value.get("process") else {
        return Err(Error::Parse { path: path.display().to_string(), detail: "no [[process]]: not a launch file".into() });
    };
    walk(procs, &mut out);
    if let Some(d) = value.get("run").and_then(|r| r.get("run_dir")) {
        walk(d, &mut out);
    }
    Ok(out)
}

#[cfg(test)]
mod tests;
