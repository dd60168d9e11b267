//! The launch file (`launch/*.toml`) that `macfn launch` runs: a `[run]` section and the
//! `[[process]]`es it starts, with `{KEY}` placeholders in names, commands and counts.
//!
//! Two readers share it: the launcher (`nodes/src/launch.rs`, which starts the processes)
//! and the experiment grids (`experiment/src/settings.rs`, which read what a run's trainer
//! would be given without starting anything). Parsing, the checks and the substitution are
//! here once, with no ROS and no processes, so the two cannot read a file differently.
//!
//! ```toml
//! [run]
//! name = "demo"
//! vars = { agents = "2" }           # defaults of {KEY}, overridden by `--set KEY=VALUE`
//! [[process]]
//! name = "agent_{i}"                # {i}: the instance index
//! role = "agents"
//! count = "{agents}"
//! command = ["{macfn}", "agent", "--id", "{i}"]
//! ```

use std::{collections::BTreeMap, path::Path};

use serde::Deserialize;

/// What is wrong with a launch file or a substitution; messages name the file or the text.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The file cannot be read.
    #[error("cannot read launch file {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The file is not a launch file (TOML, unknown keys, no process, an empty command).
    #[error("launch file {path} is not valid: {detail}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong.
        detail: String,
    },
    /// A `{KEY}` with no value.
    #[error("unknown placeholder {placeholder} in {text:?}")]
    Placeholder {
        /// The placeholder, braces included.
        placeholder: String,
        /// The text it stands in.
        text: String,
    },
    /// A process count that is not a number once substituted.
    #[error("process {process}: count {count:?} is {value:?}, not a number")]
    Count {
        /// The process's name.
        process: String,
        /// The count as written.
        count: String,
        /// The count substituted.
        value: String,
    },
}

/// Results of this crate.
pub type Result<T> = std::result::Result<T, Error>;

/// The launch file.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaunchFile {
    /// The run's settings.
    pub run: RunSection,
    /// The processes, in the order they are started.
    #[serde(rename = "process")]
    pub processes: Vec<ProcessSpec>,
}

/// The `[run]` section.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    /// Name of the run, used in `{name}` and the default run directory.
    pub name: String,
    /// ROS domain of every child when neither `--domain-id` nor the caller's ROS_DOMAIN_ID
    /// names one (so a user's own domain wins over the file's); default 0.
    pub domain_id: Option<u16>,
    /// Namespace of every child's topics and nodes (e.g. "/team_a"), for several runs in
    /// one domain; `--namespace` and MACFN_NAMESPACE override it. Default: none.
    pub namespace: Option<String>,
    /// Namespace of agent i's own topics and node, with `{i}` for the index (e.g.
    /// "/robot_{i}": one namespace per robot); `--agent-namespace` and MACFN_AGENT_NAMESPACE
    /// override it. Default: the run's namespace.
    pub agent_namespace: Option<String>,
    /// Run directory; `{name}` and `{time}` are substituted. Default `runs/{name}__{time}`.
    pub run_dir: Option<String>,
    /// Seconds a child gets to exit after SIGINT before SIGKILL.
    #[serde(default = "default_grace")]
    pub stop_grace_s: f64,
    /// Default values for `{KEY}` placeholders (overridden by `--set`).
    #[serde(default)]
    pub vars: BTreeMap<String, String>,
}

fn default_grace() -> f64 {
    5.0
}

/// One `[[process]]`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessSpec {
    /// Name shown as the output prefix; `{i}` is the instance index when `count` > 1.
    pub name: String,
    /// Role for `--only` (bridge, agents, recorder, trainer, ...).
    pub role: String,
    /// Program and arguments. Placeholders: `{macfn}` (this binary), `{python}`
    /// (`$MACFN_PYTHON`, else `python3`), `{run_dir}`, `{name}`, `{i}`, `{vars...}`.
    pub command: Vec<String>,
    /// Number of instances (agents): a number, or a placeholder such as `"{agents}"`.
    #[serde(default = "one")]
    pub count: Count,
    /// The run is over when this process exits successfully.
    #[serde(default)]
    pub main: bool,
    /// Give this process the terminal (its progress bar) instead of prefixing its output.
    #[serde(default)]
    pub terminal: bool,
    /// Extra environment variables.
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// Start the process again when it fails (a non-zero exit or a signal, SIGKILL included),
    /// as launch_ros's `respawn`, after `respawn_delay_s`, at most `respawn_max` times; then
    /// its failure ends the run as any failure does. A clean exit (0) is the end of its work
    /// and is not respawned.
    #[serde(default)]
    pub respawn: bool,
    /// Seconds between a failure and the new start (default 1).
    #[serde(default = "default_respawn_delay")]
    pub respawn_delay_s: f64,
    /// Starts after the first at most (default 5).
    #[serde(default = "default_respawn_max")]
    pub respawn_max: u32,
}

fn default_respawn_delay() -> f64 {
    1.0
}

fn default_respawn_max() -> u32 {
    5
}

/// `count = 3` or `count = "{agents}"`.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
pub enum Count {
    /// A number as written.
    Number(usize),
    /// A text with placeholders, a number once substituted.
    Text(String),
}

fn one() -> Count {
    Count::Number(1)
}

impl Count {
    /// The number of instances, `vars` substituted; `process` names the process in errors.
    pub fn resolve(&self, vars: &BTreeMap<String, String>, process: &str) -> Result<usize> {
        match self {
            Count::Number(n) => Ok(*n),
            Count::Text(t) => {
                let s = substitute(t, vars)?;
                s.trim().parse().map_err(|_| Error::Count { process: process.to_owned(), count: t.clone(), value: s })
            }
        }
    }
}

impl LaunchFile {
    /// Parses and checks `text`, read from `path` (named in errors).
    pub fn parse(path: &Path, text: &str) -> Result<Self> {
        let invalid = |detail: String| Error::Invalid { path: path.display().to_string(), detail };
        let file: LaunchFile = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        if file.processes.is_empty() {
            return Err(invalid("it has no [[process]]".into()));
        }
        if let Some(p) = file.processes.iter().find(|p| p.command.is_empty()) {
            return Err(invalid(format!("process {} has an empty command", p.name)));
        }
        Ok(file)
    }

    /// Reads, parses and checks the launch file at `path`.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Read { path: path.display().to_string(), source })?;
        Self::parse(path, &text)
    }

    /// The run's variables before the launcher adds its own (`run_dir`, `macfn`, `python`,
    /// `i`): the file's `[run.vars]`, then `name` and `time`, then `sets` (which win).
    pub fn vars<'a>(&self, time: &str, sets: impl IntoIterator<Item = (&'a String, &'a String)>) -> BTreeMap<String, String> {
        let mut vars = self.run.vars.clone();
        vars.insert("name".into(), self.run.name.clone());
        vars.insert("time".into(), time.to_owned());
        vars.extend(sets.into_iter().map(|(k, v)| (k.clone(), v.clone())));
        vars
    }

    /// The first process of `role`.
    pub fn process(&self, role: &str) -> Option<&ProcessSpec> {
        self.processes.iter().find(|p| p.role == role)
    }
}

impl ProcessSpec {
    /// The name and command of instance `i`: `vars` and `{i}` substituted.
    pub fn instance(&self, vars: &BTreeMap<String, String>, i: usize) -> Result<(String, Vec<String>)> {
        let mut v = vars.clone();
        v.insert("i".into(), i.to_string());
        let name = substitute(&self.name, &v)?;
        let argv = self.command.iter().map(|a| substitute(a, &v)).collect::<Result<_>>()?;
        Ok((name, argv))
    }
}

/// `s` with every `{KEY}` of `vars` replaced; a `{...}` left over is an error.
pub fn substitute(s: &str, vars: &BTreeMap<String, String>) -> Result<String> {
    let mut out = s.to_owned();
    for (k, v) in vars {
        out = out.replace(&format!("{{{k}}}"), v);
    }
    if let Some(start) = out.find('{') {
        if let Some(len) = out[start..].find('}') {
            return Err(Error::Placeholder { placeholder: out[start..start + len + 1].to_owned(), text: s.to_owned() });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "[run]\nname = \"x\"\n[[process]]\nname = \"a\"\nrole = \"r\"\ncommand = [\"true\"]\n";

    fn parse(text: &str) -> Result<LaunchFile> {
        LaunchFile::parse(Path::new("bad.toml"), text)
    }

    #[test]
    fn bad_launch_files_are_refused_with_what_is_wrong() {
        assert!(parse(GOOD).is_ok());
        let cases = [
            ("[run\nname = 1", "not valid"),
            (&GOOD.replace("[run]\n", "[run]\ncolour = \"red\"\n"), "unknown field `colour`"),
            (&GOOD.replace("role = \"r\"\n", "role = \"r\"\nrestart = true\n"), "unknown field `restart`"),
            (&GOOD.replace("[\"true\"]", "[]"), "process a has an empty command"),
            ("[run]\nname = \"x\"\n", "missing field `process`"),
            ("process = []\n[run]\nname = \"x\"\n", "no [[process]]"),
            (&GOOD.replace("role = \"r\"\n", "role = \"r\"\ncount = -1\n"), "not valid"),
        ];
        for (text, want) in cases {
            let err = parse(text).expect_err(text).to_string();
            assert!(err.contains(want) && err.contains("bad.toml"), "{text:?}: error {err:?} does not say {want:?} of bad.toml");
        }
        let missing = LaunchFile::load(Path::new("/nonexistent/launch.toml")).unwrap_err().to_string();
        assert!(missing.starts_with("cannot read launch file /nonexistent/launch.toml"), "{missing}");
    }

    #[test]
    fn unknown_placeholders_and_bad_counts_are_refused() {
        let vars: BTreeMap<String, String> = [("agents".to_string(), "3".to_string()), ("name".to_string(), "n".to_string())].into();
        assert_eq!(substitute("{name}-{agents}", &vars).unwrap(), "n-3");
        assert!(substitute("{nmae}", &vars).unwrap_err().to_string().contains("unknown placeholder {nmae}"));
        assert_eq!(Count::Text("{agents}".into()).resolve(&vars, "p").unwrap(), 3);
        let err = Count::Text("{name}".into()).resolve(&vars, "p").unwrap_err().to_string();
        assert_eq!(err, "process p: count \"{name}\" is \"n\", not a number");
    }

    #[test]
    fn the_sets_win_over_the_files_vars_and_each_instance_gets_its_index() {
        let text = GOOD
            .replace("[run]\nname = \"x\"\n", "[run]\nname = \"x\"\nvars = { seed = \"0\", k = \"1\" }\n")
            .replace("command = [\"true\"]", "name = \"a_{i}\"\ncommand = [\"run\", \"{name}\", \"--seed\", \"{seed}\", \"{k}{i}\", \"{time}\"]");
        let text = text.replacen("name = \"a\"\n", "", 1);
        let file = parse(&text).unwrap();
        let sets: BTreeMap<String, String> = [("seed".to_string(), "7".to_string())].into();
        let vars = file.vars("T", &sets);
        let (name, argv) = file.process("r").unwrap().instance(&vars, 2).unwrap();
        assert_eq!(name, "a_2");
        assert_eq!(argv, ["run", "x", "--seed", "7", "12", "T"]);
        assert!(file.process("trainer").is_none());
    }
}
