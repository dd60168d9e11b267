//! The settings a run's trainer reads, and whether a run directory was made with them.
//!
//! A run's spec (`experiment.json`) names its launch file and `--set`s, not what the files
//! they lead to hold: a baseline's config (`baselines/configs/*.toml`, built into `macfn`)
//! or the flows' training config (`launch/train/*.toml`) can change under a finished run.
//! The trainer keeps a copy of the settings it used in every run directory
//! (`baseline_config.toml` as written, `train_config.json` as parsed); [`changed`] reads that
//! copy against what the run's launch would give the trainer now, so that a run made with
//! other settings is neither skipped as finished nor reported as if made with these.
//!
//! What the trainer gets is read from the launch file's trainer process, as `macfn launch`
//! would start it (`macfn-launchfile` reads the file for both): its command with the launch
//! variables and the run's `--set`s substituted, then `--config` (the flows),
//! `--baseline-config` or else `--baseline-family` (a baseline's built-in reference file) and
//! `--seed`. The comparison is of values, not of text: a comment (a citation, say) may change
//! without making every run stale.

use std::path::{Path, PathBuf};

use macfn_baselines::{BaselineConfig, Family, Method};
use macfn_launchfile::LaunchFile;
use macfn_trainer::TrainConfig;
use serde_json::Value;

use crate::{grid::RunSpec, io_err, Error, Result};

/// The copy of a baseline's config in its run directory (`macfn_trainer::baseline::CONFIG_FILE`).
pub const BASELINE_COPY: &str = macfn_trainer::baseline::CONFIG_FILE;
/// The copy of the flows' config in a MACFN run directory (`macfn_trainer::trainer::CONFIG_FILE`).
pub const FLOWS_COPY: &str = macfn_trainer::trainer::CONFIG_FILE;

/// The settings the trainer of a run would be given now.
#[derive(Clone, Debug, PartialEq)]
pub struct Settings {
    /// Where they come from, for messages: a file, or "baselines/configs/iddpg.toml (built in)".
    pub source: String,
    /// As the trainer would write its copy, as a value: a [`TrainConfig`] for the flows (its
    /// `--seed` applied), the config file's table for a baseline.
    pub value: Value,
    /// The copy in the run directory it is compared with.
    pub copy: &'static str,
}

fn parse_err(path: &Path, detail: impl Into<String>) -> Error {
    Error::Parse { path: path.display().to_string(), detail: detail.into() }
}

/// The trainer's command of the launch file at `root/<spec.launch>` for `spec`'s sets, as
/// `macfn launch` would start it (`None`: the launch has no process of role `trainer`). The
/// launcher's own variables, which depend on where and when it runs (`{run_dir}`, `{time}`,
/// `{macfn}`, `{python}`), stand as `<run_dir>` and so on: what is read from the command
/// (the flags [`settings`] names) does not depend on them.
fn trainer_command(root: &Path, spec: &RunSpec) -> Result<Option<Vec<String>>> {
    let path = root.join(&spec.launch);
    let file = LaunchFile::load(&path).map_err(|e| parse_err(&path, e.to_string()))?;
    let Some(trainer) = file.process("trainer") else {
        return Ok(None);
    };
    let mut vars = file.vars("<time>", &spec.sets);
    for own in ["run_dir", "macfn", "python"] {
        vars.entry(own.to_owned()).or_insert_with(|| format!("<{own}>"));
    }
    let (_, argv) = trainer.instance(&vars, 0).map_err(|e| parse_err(&path, format!("the trainer's command: {e}")))?;
    Ok(Some(argv))
}

/// The value after `flag` in `args`.
fn flag<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).map(String::as_str)
}

/// The settings the trainer of `spec` would be given now (`None`: its launch has no trainer).
pub fn settings(root: &Path, spec: &RunSpec) -> Result<Option<Settings>> {
    let Some(args) = trainer_command(root, spec)? else {
        return Ok(None);
    };
    let launch = root.join(&spec.launch);
    if spec.method == "macfn" {
        let mut cfg = match flag(&args, "--config") {
            Some(p) => {
                let path = root.join(p);
                let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
                toml::from_str::<TrainConfig>(&text).map_err(|e| parse_err(&path, format!("not a training config: {e}")))?
            }
            None => TrainConfig::default(),
        };
        if let Some(s) = flag(&args, "--seed") {
            cfg.seed = s.parse().map_err(|_| parse_err(&launch, format!("the trainer's --seed {s:?} is not a seed")))?;
        }
        let source = flag(&args, "--config").map_or_else(|| "the built-in training config".to_owned(), str::to_owned);
        // Through the text, as the trainer writes its copy (an f32 reads back as the number it prints).
        let value = serde_json::to_string(&cfg).and_then(|t| serde_json::from_str(&t)).map_err(|e| parse_err(&launch, e.to_string()))?;
        return Ok(Some(Settings { source, value, copy: FLOWS_COPY }));
    }
    let method: Method = spec.method.parse().map_err(|e: macfn_baselines::Error| parse_err(&launch, e.to_string()))?;
    let (source, text) = match flag(&args, "--baseline-config") {
        Some(p) => {
            let path: PathBuf = root.join(p);
            (p.to_owned(), std::fs::read_to_string(&path).map_err(io_err(&path))?)
        }
        None => {
            let family: Family = match flag(&args, "--baseline-family") {
                Some(f) => f.parse().map_err(|e: macfn_baselines::Error| parse_err(&launch, e.to_string()))?,
                None => Family::Mpe,
            };
            let (p, t) = BaselineConfig::reference_file(family, method);
            (format!("baselines/{p} (built in)"), t.to_owned())
        }
    };
    let value = toml_value(&text).map_err(|e| parse_err(Path::new(&source), e))?;
    Ok(Some(Settings { source, value, copy: BASELINE_COPY }))
}

fn toml_value(text: &str) -> std::result::Result<Value, String> {
    let t: toml::Table = toml::from_str(text).map_err(|e| format!("not a baseline config: {e}"))?;
    serde_json::to_value(t).map_err(|e| e.to_string())
}

/// The keys (dotted) where `there` and `now` differ, as "key X there, Y now".
fn differences(prefix: &str, there: &Value, now: &Value, out: &mut Vec<String>) {
    match (there, now) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                match (a.get(k), b.get(k)) {
                    (Some(x), Some(y)) => differences(&key, x, y, out),
                    (x, y) => {
                        let show = |v: Option<&Value>| v.map_or("(unset)".to_owned(), Value::to_string);
                        out.push(format!("{key} {} there, {} now", show(x), show(y)));
                    }
                }
            }
        }
        (a, b) if a != b => out.push(format!("{prefix} {a} there, {b} now")),
        _ => {}
    }
}

/// Whether the run directory `dir` of `spec` was made with other settings than its trainer
/// would be given now: `Some` says which values differ and where the current ones come
/// from. `None` also when `dir` holds no copy yet (a run whose trainer has not started).
pub fn changed(root: &Path, spec: &RunSpec, dir: &Path) -> Result<Option<String>> {
    let Some(now) = settings(root, spec)? else {
        return Ok(None);
    };
    let path = dir.join(now.copy);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io_err(&path)(e)),
    };
    let there = if now.copy == FLOWS_COPY {
        let mut there: Value = serde_json::from_str(&text).map_err(|e| parse_err(&path, format!("not a training config: {e}")))?;
        // A setting added since the copy was written reads as its default there, as the
        // trainer would read the copy: the same value, not another setting.
        // (Through the text, as `settings` reads the current one: an f32 as the number it prints.)
        let defaults = serde_json::to_string(&TrainConfig::default()).and_then(|t| serde_json::from_str(&t));
        if let (Value::Object(there), Ok(Value::Object(defaults))) = (&mut there, defaults) {
            for (k, v) in defaults {
                there.entry(k).or_insert(v);
            }
        }
        there
    } else {
        toml_value(&text).map_err(|e| parse_err(&path, e))?
    };
    let mut d = Vec::new();
    differences("", &there, &now.value, &mut d);
    Ok((!d.is_empty()).then(|| format!("{} differs from {} ({})", now.copy, now.source, d.join("; "))))
}

#[cfg(test)]
mod tests;
