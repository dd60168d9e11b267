//! `macfn experiment report`: the run directories of one or more grids -> `README.md`
//! with tables in the form of the paper's Tables 1 and 2 (mean +- std over seeds of the
//! final greedy test return and of the valid distinctive trajectories, best in bold), the
//! paper's numbers beside them, the result in words under each table (where a baseline is
//! above MACFN, MACFN's lead over the best baseline against the paper's), curves against
//! environment steps with std bands (PNG),
//! time per run and updates/s per method, and one raw CSV of every run's rounds.
//!
//! A run is read from its run directory, or, where that is not here, from the copy of its
//! small files that every report keeps in its output folder ([`ARCHIVED`]), so that the
//! committed results regenerate on a fresh clone.
//!
//! Only finished runs enter a mean; a cell with fewer finished seeds than the grid has says
//! so ("2 of 3 seeds"), and is never bold; missing, partial and unreadable runs are listed.

use std::{
    collections::BTreeMap,
    fmt::Write as _,
    path::{Path, PathBuf},
};

use serde::Deserialize;

use crate::{
    bands::{band_plot, Band, Panel},
    grid::{method_names, Grid, RunSpec},
    io_err,
    paper::{PaperNumbers, PaperTable},
    runner::{attempts, classify, locate, RunState, RunSummary, ATTEMPTS_FILE, SPEC_FILE, TRAINER_STATE},
    stats::mean_std,
    trajectories, Error, Result,
};

/// The fields of a `rounds.csv` row (`macfn_trainer::metrics::RoundRow`) the report reads.
/// `env_steps` (every environment step the run collected) is newer than the rest: where a
/// file lacks it, `transitions_seen` (the steps of the collected training episodes) is used.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct RoundView {
    pub round: usize,
    pub transitions_seen: usize,
    #[serde(default)]
    pub env_steps: Option<usize>,
    pub greedy_return_mean: f64,
    pub distinct_trajectories: usize,
    pub updates: usize,
    pub updates_per_s: f64,
}

impl RoundView {
    pub fn steps(&self) -> usize {
        self.env_steps.unwrap_or(self.transitions_seen)
    }
}

/// What the report found of one run.
#[derive(Clone, Debug, PartialEq)]
pub enum Status {
    Finished,
    Partial {
        rounds_done: usize,
    },
    Missing,
    /// The directory cannot be used (another spec, unreadable files): the reason.
    Broken(String),
}

/// One run as read.
#[derive(Clone, Debug)]
pub struct RunData {
    pub spec: RunSpec,
    pub status: Status,
    pub summary: Option<RunSummary>,
    pub rows: Vec<RoundView>,
    /// Wall seconds of all its attempts (`experiment_attempts.json`).
    pub wall_s: f64,
    /// The directory it was read from: its run directory, or its copy in the report's folder.
    pub dir: PathBuf,
    /// Read from the copy in the report's folder (its run directory is not here).
    pub archived: bool,
}

/// The files of a finished run that the report keeps beside itself, in
/// `<out>/<run id>/` (the run directories' layout): the spec, the attempts, the summary,
/// every round, the returns before training and the method's config and state; not
/// the bags, weights, checkpoint or logs. A report reads a run from there when its run
/// directory is not under `--runs-dir`, so the committed results regenerate without the
/// runs. Files a run lacks (a MACFN run has no baseline config) are skipped.
pub const ARCHIVED: &[&str] = &[
    SPEC_FILE,
    ATTEMPTS_FILE,
    "summary.json",
    "rounds.csv",
    macfn_trainer::rounds::BEFORE_FILE,
    macfn_trainer::trainer::CONFIG_FILE,
    macfn_trainer::baseline::CONFIG_FILE,
    TRAINER_STATE,
];

/// Reads every run of `runs` from where [`locate`] finds it: its directory under `runs_dir`,
/// else its finished copy under `archive` (the report's folder; see [`ARCHIVED`]). A run whose
/// directory, or (with no directory) whose copy, cannot be used is read from there, so the
/// report says why; the grid runs it again.
pub fn read_runs(root: &Path, runs: &[RunSpec], runs_dir: &Path, archive: &Path) -> Vec<RunData> {
    runs.iter()
        .map(|spec| {
            let live = spec.dir(runs_dir);
            let dir = locate(root, spec, runs_dir, Some(archive)).map_or_else(|_| live.clone(), |(_, dir)| dir);
            let data = RunData { archived: dir != live, ..read_run(root, spec, &dir) };
            if data.status == Status::Missing && spec.dir(archive).exists() {
                let copy = read_run(root, spec, &spec.dir(archive));
                if matches!(copy.status, Status::Broken(_)) {
                    return RunData { archived: true, ..copy };
                }
            }
            data
        })
        .collect()
}

fn read_run(root: &Path, spec: &RunSpec, dir: &Path) -> RunData {
    let mut data =
        RunData { spec: spec.clone(), status: Status::Missing, summary: None, rows: Vec::new(), wall_s: 0.0, dir: dir.to_path_buf(), archived: false };
    if !dir.exists() {
        return data;
    }
    let read = || -> Result<(Status, Option<RunSummary>, Vec<RoundView>, f64)> {
        let state = classify(root, spec, dir)?;
        let rows: Vec<RoundView> = macfn_trainer::metrics::read_rows(&dir.join("rounds.csv"))?;
        let wall = attempts(dir)?.iter().map(|a| a.wall_s).sum();
        Ok(match state {
            RunState::Fresh => (Status::Missing, None, rows, wall),
            RunState::Finished(s) => (Status::Finished, Some(*s), rows, wall),
            RunState::Partial { rounds_done } => (Status::Partial { rounds_done }, None, rows, wall),
        })
    };
    match read() {
        Ok((status, summary, rows, wall)) => {
            if status == Status::Finished && rows.len() != spec.rounds {
                data.status = Status::Broken(format!("finished, but rounds.csv has {} rows for {} rounds", rows.len(), spec.rounds));
            } else {
                data.status = status;
            }
            data.summary = summary;
            data.rows = rows;
            data.wall_s = wall;
        }
        Err(e) => data.status = Status::Broken(e.to_string()),
    }
    data
}

/// Copies the [`ARCHIVED`] files of every finished run read from its run directory to
/// `<archive>/<run id>/`, replacing an older copy; returns how many runs it copied.
fn archive_runs(data: &[RunData], archive: &Path) -> Result<usize> {
    let mut n = 0;
    for d in data.iter().filter(|d| d.status == Status::Finished && !d.archived) {
        let to = d.spec.dir(archive);
        if to == d.dir {
            continue;
        }
        if to.exists() {
            std::fs::remove_dir_all(&to).map_err(io_err(&to))?;
        }
        std::fs::create_dir_all(&to).map_err(io_err(&to))?;
        for name in ARCHIVED {
            let from = d.dir.join(name);
            if from.exists() {
                std::fs::copy(&from, to.join(name)).map_err(io_err(&from))?;
            }
        }
        n += 1;
    }
    Ok(n)
}

/// The cells of one (task, N) column and one method: its runs, in seed order.
fn cell<'a>(data: &'a [RunData], col: &(String, usize), method: &str) -> Vec<&'a RunData> {
    data.iter().filter(|d| d.spec.task == col.0 && d.spec.agents == col.1 && d.spec.method == method).collect()
}

/// A table cell: mean +- std over the finished seeds, and whether every seed finished.
struct Cell {
    mean_std: Option<(f64, f64)>,
    finished: usize,
    seeds: usize,
}

fn summarise(runs: &[&RunData], value: impl Fn(&RunSummary) -> f64) -> Cell {
    let vals: Vec<f64> = runs.iter().filter(|d| d.status == Status::Finished).filter_map(|d| d.summary.as_ref()).map(&value).collect();
    Cell { mean_std: mean_std(&vals), finished: vals.len(), seeds: runs.len() }
}

fn col_title(col: &(String, usize)) -> String {
    format!("{} N={}", col.0, col.1)
}

fn col_file(col: &(String, usize)) -> String {
    format!("{}-n{}", col.0, col.1)
}

/// What a table shows: its name in words, the decimals shown, and its value in a run's summary.
#[derive(Clone, Copy)]
struct Measure {
    what: &'static str,
    digits: usize,
    value: fn(&RunSummary) -> f64,
}

const GREEDY: Measure = Measure { what: "final greedy test return", digits: 2, value: |s| s.greedy_return_after };
const DISTINCT: Measure = Measure { what: "valid distinctive trajectories", digits: 1, value: |s| s.distinct_trajectories as f64 };

/// Markdown table rows: method x columns, the best complete mean of each column in bold.
fn value_table(out: &mut String, grid: &Grid, data: &[RunData], cols: &[(String, usize)], measure: Measure) {
    let digits = measure.digits;
    let cells = cells_of(grid, data, cols, measure.value);
    let best: Vec<Option<f64>> = (0..cols.len())
        .map(|j| cells.iter().filter(|row| row[j].finished == row[j].seeds && row[j].seeds > 0).filter_map(|row| row[j].mean_std.map(|m| m.0)).reduce(f64::max))
        .collect();
    let _ = writeln!(out, "| method | {} |", cols.iter().map(col_title).collect::<Vec<_>>().join(" | "));
    let _ = writeln!(out, "|---|{}", "---|".repeat(cols.len()));
    for (m, row) in grid.methods.iter().zip(&cells) {
        let shown: Vec<String> = row
            .iter()
            .zip(&best)
            .map(|(c, b)| match c.mean_std {
                None => format!("missing (0 of {} seeds)", c.seeds),
                Some((mean, std)) => {
                    let text = format!("{mean:.digits$} ± {std:.digits$}");
                    if c.finished < c.seeds {
                        format!("{text} ({} of {} seeds)", c.finished, c.seeds)
                    } else if b.is_some_and(|b| format!("{b:.digits$}") == format!("{mean:.digits$}")) {
                        format!("**{text}**")
                    } else {
                        text
                    }
                }
            })
            .collect();
        let _ = writeln!(out, "| {} | {} |", method_label(m), shown.join(" | "));
    }
}

/// The cells of a table: one row per method of `grid`, one cell per column.
fn cells_of(grid: &Grid, data: &[RunData], cols: &[(String, usize)], value: fn(&RunSummary) -> f64) -> Vec<Vec<Cell>> {
    grid.methods.iter().map(|m| cols.iter().map(|c| summarise(&cell(data, c, m), value)).collect()).collect()
}

/// The table's result in words, a line per column where MACFN's seeds all finished: the
/// baselines whose mean is above MACFN's (else MACFN's lead over the next), each with whether
/// the two ±1 std ranges overlap; and, where `paper` has the column, MACFN's ratio to the best
/// baseline here and in the paper (scale-free, as the reward formulas differ) and MACFN's
/// value as a share of the paper's. Only cells whose seeds all finished are compared.
/// Returns whether it wrote anything.
fn plainly(out: &mut String, grid: &Grid, data: &[RunData], cols: &[(String, usize)], measure: Measure, paper: Option<&PaperNumbers>) -> bool {
    let Some(mi) = grid.methods.iter().position(|m| m == "macfn") else { return false };
    let Measure { what, digits, value } = measure;
    let cells = cells_of(grid, data, cols, value);
    let complete = |c: &Cell| if c.finished == c.seeds && c.seeds > 0 { c.mean_std } else { None };
    let round = |x: f64| format!("{x:.digits$}").parse::<f64>().unwrap_or(x);
    let shown = |(m, s): (f64, f64)| format!("{m:.digits$} ± {s:.digits$}");
    let apart = |a: (f64, f64), b: (f64, f64)| {
        // Of the shown (rounded) means, so that the gap reads off the table.
        let gap = (round(a.0) - round(b.0)).abs();
        let ranges = if gap > a.1 + b.1 { "the ±1 std ranges do not overlap" } else { "the ±1 std ranges overlap" };
        format!("gap {gap:.digits$}; {ranges}")
    };
    let mut lines = Vec::new();
    for (j, col) in cols.iter().enumerate() {
        let Some(ours) = complete(&cells[mi][j]) else {
            if cells.iter().any(|row| row[j].finished > 0) {
                lines.push(format!("- {}: not compared: MACFN has {} of {} seeds finished.", col_title(col), cells[mi][j].finished, cells[mi][j].seeds));
            }
            continue;
        };
        let mut rivals: Vec<(&str, (f64, f64))> = grid
            .methods
            .iter()
            .zip(&cells)
            .enumerate()
            .filter(|(i, _)| *i != mi)
            .filter_map(|(_, (m, row))| complete(&row[j]).map(|c| (m.as_str(), c)))
            .collect();
        rivals.sort_by(|a, b| b.1 .0.total_cmp(&a.1 .0));
        let above: Vec<String> = rivals
            .iter()
            .filter(|(_, c)| round(c.0) > round(ours.0))
            .map(|(m, c)| format!("{} {} ({})", method_label(m), shown(*c), apart(*c, ours)))
            .collect();
        let tied: Vec<String> = rivals.iter().filter(|(_, c)| round(c.0) == round(ours.0)).map(|(m, c)| format!("{} {}", method_label(m), shown(*c))).collect();
        let tied = if tied.is_empty() { String::new() } else { format!(", tied with {}", tied.join(", ")) };
        let mut line = if !above.is_empty() {
            format!("- {}: **{} above MACFN's {}**{tied}.", col_title(col), above.join(", "), shown(ours))
        } else if let Some((m, c)) = rivals.iter().find(|(_, c)| round(c.0) < round(ours.0)) {
            format!("- {}: MACFN's {} is the highest{tied}; next {} {} ({}).", col_title(col), shown(ours), method_label(m), shown(*c), apart(ours, *c))
        } else if !tied.is_empty() {
            format!("- {}: MACFN's {}{tied}.", col_title(col), shown(ours))
        } else {
            format!("- {}: MACFN's {}; no baseline has all its seeds finished.", col_title(col), shown(ours))
        };
        let in_paper = paper.and_then(|p| p.for_task(&col.0, "greedy_return").find_map(|t| t.agents.iter().position(|a| *a == col.1).map(|k| (t, k))));
        if let Some((t, k)) = in_paper {
            let best_here = rivals.first().filter(|(_, c)| c.0 > 0.0);
            let best_there =
                t.values.iter().filter(|(m, _)| *m != "macfn").map(|(m, v)| (m.as_str(), v[k][0])).max_by(|a, b| a.1.total_cmp(&b.1)).filter(|b| b.1 > 0.0);
            if let (Some((mh, ch)), Some((mt, vt)), Some(pm)) = (best_here, best_there, t.values.get("macfn").map(|v| v[k][0]).filter(|pm| *pm > 0.0)) {
                let _ = write!(
                    line,
                    " MACFN over the best baseline: {:.2} x here ({}), {:.2} x in the paper's {} ({}); MACFN's {:.digits$} is {:.0} % of the paper's {pm:.2}.",
                    ours.0 / ch.0,
                    method_label(mh),
                    pm / vt,
                    t.label,
                    method_label(mt),
                    ours.0,
                    100.0 * ours.0 / pm
                );
            }
        }
        let unfinished: Vec<String> = grid
            .methods
            .iter()
            .zip(&cells)
            .enumerate()
            .filter(|(i, (_, row))| *i != mi && complete(&row[j]).is_none())
            .map(|(_, (m, row))| format!("{} ({} of {} seeds)", method_label(m), row[j].finished, row[j].seeds))
            .collect();
        if !unfinished.is_empty() {
            let _ = write!(line, " Not compared, seeds unfinished: {}.", unfinished.join(", "));
        }
        lines.push(line);
    }
    if lines.is_empty() {
        return false;
    }
    let _ = writeln!(out, "\nIn words ({what}; only cells whose seeds all finished):\n");
    for l in &lines {
        let _ = writeln!(out, "{l}");
    }
    true
}

/// The paper's spelling of a method.
pub fn method_label(m: &str) -> String {
    macfn_trainer::methods::method(m).map_or_else(|| m.to_owned(), |info| info.label.to_owned())
}

/// The paper's numbers at the columns of `cols` it has a table for (any of its tables: the
/// single-count group of `small` holds food collection and predator-prey at N = 3, Tables 1 and
/// 2), in one table under ours; nothing when it has none of them.
fn paper_table(out: &mut String, paper: &PaperNumbers, grid: &Grid, cols: &[(String, usize)]) {
    // (column, its paper table, the index of its agent count there).
    let found: Vec<(&(String, usize), &PaperTable, usize)> =
        cols.iter().filter_map(|c| paper.for_task(&c.0, "greedy_return").find_map(|t| t.agents.iter().position(|a| *a == c.1).map(|j| (c, t, j)))).collect();
    if found.is_empty() {
        return;
    }
    let mut tables: Vec<String> = found.iter().map(|(c, t, _)| format!("{} ({}, {} seeds)", t.label, c.0, t.seeds)).collect();
    tables.dedup();
    let _ = writeln!(out, "\nThe paper's {}; {}:\n", tables.join(", "), paper.source);
    let _ = writeln!(out, "| method | {} |", found.iter().map(|(c, _, _)| format!("{} N={}", c.0, c.1)).collect::<Vec<_>>().join(" | "));
    let _ = writeln!(out, "|---|{}", "---|".repeat(found.len()));
    let best: Vec<f64> = found.iter().map(|(_, t, j)| t.values.values().map(|v| v[*j][0]).fold(f64::MIN, f64::max)).collect();
    for m in method_names().iter().filter(|m| grid.methods.iter().any(|g| g == *m)) {
        if !found.iter().any(|(_, t, _)| t.values.contains_key(*m)) {
            continue;
        }
        let cells: Vec<String> = found
            .iter()
            .zip(&best)
            .map(|((_, t, j), b)| match t.values.get(*m) {
                Some(v) if v[*j][0] == *b => format!("**{:.2} ± {:.2}**", v[*j][0], v[*j][1]),
                Some(v) => format!("{:.2} ± {:.2}", v[*j][0], v[*j][1]),
                None => "-".to_owned(),
            })
            .collect();
        let _ = writeln!(out, "| {} | {} |", method_label(m), cells.join(" | "));
    }
    let _ = writeln!(out, "\n{}", paper.comparability);
}

/// The column groups of a grid: one per task with several agent counts (the paper's
/// Tables 1 and 2), then one of every task at a single count.
fn groups(grid: &Grid) -> Vec<(String, Vec<(String, usize)>)> {
    let mut out = Vec::new();
    let mut singles = Vec::new();
    for t in &grid.tasks {
        let cols: Vec<(String, usize)> = t.agents.iter().map(|&n| (t.task.to_owned(), n)).collect();
        if cols.len() > 1 {
            out.push((t.task.to_owned(), cols));
        } else {
            singles.extend(cols);
        }
    }
    if !singles.is_empty() {
        out.insert(0, ("every task at one agent count".to_owned(), singles));
    }
    out
}

/// Mean +- std over the finished runs of a cell, per round: (mean env steps, mean, std);
/// a round enters only when every finished seed has a finite value there.
fn curve(runs: &[&RunData], value: fn(&RoundView) -> f64) -> Vec<(f64, f64, f64)> {
    let done: Vec<&&RunData> = runs.iter().filter(|d| d.status == Status::Finished).collect();
    let rounds = done.iter().map(|d| d.rows.len()).min().unwrap_or(0);
    let mut pts = Vec::new();
    for r in 0..rounds {
        let ys: Vec<f64> = done.iter().map(|d| value(&d.rows[r])).collect();
        if ys.iter().any(|y| !y.is_finite()) {
            continue;
        }
        let xs: Vec<f64> = done.iter().map(|d| d.rows[r].steps() as f64).collect();
        let (Some((x, _)), Some((m, s))) = (mean_std(&xs), mean_std(&ys)) else { continue };
        pts.push((x, m, s));
    }
    pts
}

fn plot_column(path: &Path, grid: &Grid, data: &[RunData], col: &(String, usize)) -> Result<()> {
    let panel = |title: &str, y: &str, value: fn(&RoundView) -> f64| Panel {
        title: title.to_owned(),
        x_label: "environment steps".into(),
        y_label: y.to_owned(),
        bands: grid
            .methods
            .iter()
            .map(|m| {
                let runs = cell(data, col, m);
                let finished = runs.iter().filter(|d| d.status == Status::Finished).count();
                let name = if finished == runs.len() { method_label(m) } else { format!("{} ({finished} of {} seeds)", method_label(m), runs.len()) };
                Band { name, color: method_names().iter().position(|x| x == m).unwrap_or(7), points: curve(&runs, value) }
            })
            .collect(),
    };
    let panels = [
        panel("greedy test return (mean ± std over seeds)", "return", |r| r.greedy_return_mean),
        panel("valid distinctive trajectories", "count", |r| r.distinct_trajectories as f64),
    ];
    band_plot(path, &format!("{} ({})", col_title(col), grid.name), &panels)
}

/// Flow-sampled episodes per planar task (MPE, point robots): the last [`TRAJECTORY_PANELS`]
/// of the last recorded round of the first finished MACFN seed, read back from its bags.
/// A column without such a run or whose bags are gone (a clone of the results without the
/// runs) says so instead; unreadable bags are reported, not fatal to the report.
fn trajectory_section(md: &mut String, written: &mut Written, grid: &Grid, data: &[RunData], sub: &Path) {
    let mut lines = Vec::new();
    for col in grid.columns() {
        let title = col_title(&col);
        let Some(run) = cell(data, &col, "macfn").into_iter().filter(|d| d.status == Status::Finished).min_by_key(|d| d.spec.seed) else {
            lines.push(format!("{title}: no finished MACFN run."));
            continue;
        };
        let bags = run.dir.join("bags");
        let name = format!("{}-trajectories.png", col_file(&col));
        let png = sub.join(&name);
        if !bags.exists() {
            if png.exists() {
                // Drawn by an earlier report that had the bags (they stay out of git).
                lines.push(format!(
                    "![{title}: flow-sampled trajectories]({}/{name})\n\n(drawn by an earlier report from the bags of `{}`, which are not here)",
                    grid.name, run.spec.id
                ));
                written.pictures.push(png);
            } else {
                lines.push(format!("{title}: the bags of `{}` are not here (kept out of git).", run.spec.id));
            }
            continue;
        }
        match trajectories::last_sampled(&bags, &run.spec.namespace, TRAJECTORY_PANELS) {
            Err(e) => lines.push(format!("{title}: cannot read `{}`: {e}", bags.display())),
            Ok((task, episodes)) => {
                let Some(xy) = trajectories::planar(&task) else {
                    continue; // not a planar task (MaMuJoCo): no picture
                };
                let panels: Vec<trajectories::Panel> = episodes.iter().filter_map(|e| trajectories::panel(&task, &xy, e)).collect();
                let head = format!("{title}: flow-sampled episodes of the last round, MACFN seed {}", run.spec.seed);
                match trajectories::trajectory_plot(&png, &head, &panels) {
                    Err(e) => lines.push(format!("{title}: {e}")),
                    Ok(()) => {
                        lines.push(format!("![{title}: flow-sampled trajectories]({}/{name})", grid.name));
                        written.pictures.push(png);
                    }
                }
            }
        }
    }
    if !lines.is_empty() {
        let _ = writeln!(
            md,
            "### Flow-sampled trajectories\n\nThe last {TRAJECTORY_PANELS} flow-sampled episodes that MACFN collected (its last round, first finished seed), one \
             panel each: every agent's path from its start (circle) to its end (dot); foods, landmarks and the prey in grey \
             where an agent observes them.\n"
        );
        for l in lines {
            let _ = writeln!(md, "{l}\n");
        }
    }
}

/// Episodes per trajectory picture.
const TRAJECTORY_PANELS: usize = 4;

/// Every run's `rounds.csv` rows in one CSV, each row led by the run's id, task, agents,
/// method, seed and status; the columns are the union of the files' headers (a run whose
/// file lacks one leaves it empty).
fn raw_csv(path: &Path, data: &[RunData]) -> Result<usize> {
    let mut header: Vec<String> = Vec::new();
    let mut tables: Vec<(&RunData, Vec<BTreeMap<String, String>>)> = Vec::new();
    for d in data {
        let file = d.dir.join("rounds.csv");
        if !file.exists() || matches!(d.status, Status::Missing | Status::Broken(_)) {
            continue;
        }
        let parse = |e: csv::Error| Error::Parse { path: file.display().to_string(), detail: e.to_string() };
        let mut reader = csv::Reader::from_path(&file).map_err(parse)?;
        let h: Vec<String> = reader.headers().map_err(parse)?.iter().map(str::to_owned).collect();
        for name in &h {
            if !header.contains(name) {
                header.push(name.clone());
            }
        }
        let mut rows = Vec::new();
        for rec in reader.records() {
            let rec = rec.map_err(parse)?;
            rows.push(h.iter().cloned().zip(rec.iter().map(str::to_owned)).collect());
        }
        tables.push((d, rows));
    }
    let io = |e: csv::Error| Error::Parse { path: path.display().to_string(), detail: e.to_string() };
    let mut w = csv::Writer::from_path(path).map_err(io)?;
    let lead = ["run", "task", "agents", "method", "seed", "status"];
    w.write_record(lead.iter().map(|s| s.to_string()).chain(header.iter().cloned())).map_err(io)?;
    let mut n = 0;
    for (d, rows) in &tables {
        let status = status_word(&d.status);
        for row in rows {
            let lead = [d.spec.id.clone(), d.spec.task.clone(), d.spec.agents.to_string(), d.spec.method.clone(), d.spec.seed.to_string(), status.clone()];
            w.write_record(lead.into_iter().chain(header.iter().map(|h| row.get(h).cloned().unwrap_or_default()))).map_err(io)?;
            n += 1;
        }
    }
    w.flush().map_err(io_err(path))?;
    Ok(n)
}

fn status_word(s: &Status) -> String {
    match s {
        Status::Finished => "finished".into(),
        Status::Partial { rounds_done } => format!("partial ({rounds_done} rounds)"),
        Status::Missing => "missing".into(),
        Status::Broken(why) => format!("unusable: {why}"),
    }
}

/// Options of [`write_report`].
pub struct ReportOptions {
    /// The repository root: where the runs' launch files and settings are read
    /// ([`crate::settings::changed`]).
    pub root: PathBuf,
    pub runs_dir: PathBuf,
    pub out: PathBuf,
    /// The paper's numbers (None: no paper tables).
    pub paper: Option<PaperNumbers>,
    /// The command line that made the report (written at its top).
    pub command: String,
}

/// What [`write_report`] wrote.
#[derive(Debug, Default)]
pub struct Written {
    pub readme: PathBuf,
    pub pictures: Vec<PathBuf>,
    pub csvs: Vec<PathBuf>,
    /// Runs per status word (finished, partial, missing, unusable) over all grids.
    pub counts: BTreeMap<String, usize>,
    /// Finished runs whose files were copied to the report's folder ([`ARCHIVED`]).
    pub archived: usize,
}

/// Writes `<out>/README.md`, `<out>/<grid>/<task>-n<N>.png` and `<out>/<grid>/rounds.csv` for
/// `grids`, and copies the finished runs' small files to `<out>/<run id>/` ([`ARCHIVED`]).
pub fn write_report(grids: &[Grid], opts: &ReportOptions) -> Result<Written> {
    let mut written = Written { readme: opts.out.join("README.md"), ..Default::default() };
    let mut md = String::new();
    let _ = writeln!(md, "# Experiments: MACFN against IDDPG, MADDPG, COVDN, COMIX and FACMAC\n");
    let _ = writeln!(
        md,
        "Made by `{}` from the run directories under `{}` and, for a run not there, the copy of its small files that a report \
         keeps under `{}/<grid runs>/<task>-n<N>/<method>/seed<s>/` (spec, attempts, summary, rounds, configs; not the bags or \
         weights); regenerate it rather than edit it.\n",
        opts.command,
        opts.runs_dir.display(),
        opts.out.display()
    );
    let _ = writeln!(
        md,
        "How to read it: every cell is the mean ± std (population std, numpy's `np.std`) over the seeds of a method's \
         **finished** runs: the final greedy (noise-free) test return (`summary.json` `greedy_return_after`), and the valid \
         distinctive trajectories among the episodes the run collected (`distinct_trajectories`: return at least the task's \
         validity threshold, farther apart than its distance threshold; the same thresholds for every method). **Bold**: the \
         best mean of a column among cells where every seed finished. A cell with fewer finished seeds says so and is never \
         bold; partial and missing runs never enter a mean. Curves: mean ± std band over the finished seeds per round, against \
         the environment steps collected (`rounds.csv` `env_steps`, else `transitions_seen`).\n"
    );
    for grid in grids {
        let runs = grid.expand();
        let data = read_runs(&opts.root, &runs, &opts.runs_dir, &opts.out);
        written.archived += archive_runs(&data, &opts.out)?;
        let sub = opts.out.join(&grid.name);
        std::fs::create_dir_all(&sub).map_err(io_err(&sub))?;
        let _ = writeln!(md, "## Grid `{}` ({})\n", grid.name, grid.path.display());
        if !grid.description.is_empty() {
            let _ = writeln!(md, "{}\n", grid.description);
        }
        let _ = writeln!(md, "Methods: {}. Seeds: {:?}.\n", grid.methods.iter().map(|m| method_label(m)).collect::<Vec<_>>().join(", "), grid.seeds);
        let _ = writeln!(md, "| task | launch file | agents | budget (launch `--set`s, the same for every method) |\n|---|---|---|---|");
        for t in &grid.tasks {
            let sets: Vec<String> = t.sets.iter().map(|(k, v)| format!("{k}={v}")).collect();
            let _ = writeln!(md, "| {} | `{}` | {:?} | {} |", t.task, t.launch.display(), t.agents, sets.join(", "));
        }
        let mut counts: BTreeMap<String, usize> = BTreeMap::new();
        for d in &data {
            let word = match d.status {
                Status::Finished => "finished",
                Status::Partial { .. } => "partial",
                Status::Missing => "missing",
                Status::Broken(_) => "unusable",
            };
            *counts.entry(word.into()).or_default() += 1;
            *written.counts.entry(word.into()).or_default() += 1;
        }
        let copies = data.iter().filter(|d| d.archived).count();
        let rebuilt: Vec<&str> = data.iter().filter_map(|d| d.summary.as_ref()?.reconstructed.as_deref()).collect();
        let mut from = String::new();
        if copies > 0 {
            from = format!(" ({copies} read from their copies in `{}`", opts.out.join(&grid.runs).display());
            if !rebuilt.is_empty() {
                let mut sources = rebuilt.clone();
                sources.sort_unstable();
                sources.dedup();
                let _ = write!(from, "; {} of them rebuilt from {}: their `summary.json` lacks what that did not hold", rebuilt.len(), sources.join("; "));
            }
            from.push(')');
        }
        let _ = writeln!(
            md,
            "\nRuns: {} of {}; {}{from}.\n",
            counts.get("finished").copied().unwrap_or(0),
            data.len(),
            counts.iter().map(|(k, v)| format!("{v} {k}")).collect::<Vec<_>>().join(", ")
        );
        for (title, cols) in groups(grid) {
            let _ = writeln!(md, "### {title}: {}\n", GREEDY.what);
            value_table(&mut md, grid, &data, &cols, GREEDY);
            if let Some(paper) = &opts.paper {
                paper_table(&mut md, paper, grid, &cols);
            }
            let said = plainly(&mut md, grid, &data, &cols, GREEDY, opts.paper.as_ref());
            let _ = writeln!(md, "\n### {title}: {}\n", DISTINCT.what);
            value_table(&mut md, grid, &data, &cols, DISTINCT);
            if plainly(&mut md, grid, &data, &cols, DISTINCT, None) || said {
                let _ = writeln!(md, "\nWhat the measurements suggest, and what was tried: BENCHMARKS.md, \"Experiment grid\" and the sections after it.");
            }
            let _ = writeln!(md);
            let mut rules: Vec<String> = Vec::new();
            for col in &cols {
                let mut seen: Vec<(f64, Option<f64>)> = Vec::new();
                for d in data.iter().filter(|d| d.spec.task == col.0 && d.spec.agents == col.1) {
                    if let Some(s) = &d.summary {
                        if !seen.contains(&(s.distinct_threshold, s.valid_return)) {
                            seen.push((s.distinct_threshold, s.valid_return));
                        }
                    }
                }
                let shown: Vec<String> = seen
                    .iter()
                    .map(|(d, v)| match v {
                        Some(v) => format!("valid from return {v}, distinct beyond {d}"),
                        None => format!("every episode valid (the task has no validity rule, so the count measures only repetition), distinct beyond {d}"),
                    })
                    .collect();
                if !shown.is_empty() {
                    let warn = if seen.len() > 1 { " (**runs disagree**: not comparable)" } else { "" };
                    rules.push(format!("{}: {}{warn}", col_title(col), shown.join("; ")));
                }
            }
            if !rules.is_empty() {
                let _ = writeln!(md, "Thresholds: {}.\n", rules.join("; "));
            }
        }
        let _ = writeln!(md, "### Curves\n");
        for col in grid.columns() {
            if !data.iter().any(|d| d.spec.column() == col && !d.rows.is_empty()) {
                let _ = writeln!(md, "{}: no rounds recorded yet.\n", col_title(&col));
                continue;
            }
            let png = sub.join(format!("{}.png", col_file(&col)));
            plot_column(&png, grid, &data, &col)?;
            let _ = writeln!(md, "![{}]({}/{}.png)\n", col_title(&col), grid.name, col_file(&col));
            written.pictures.push(png);
        }
        trajectory_section(&mut md, &mut written, grid, &data, &sub);
        let _ = writeln!(md, "### Time per run and training speed\n");
        let _ = writeln!(md, "Wall seconds per finished run (all its attempts, from `experiment_attempts.json`) and updates/s of training (mean over its rounds), mean over the finished seeds:\n");
        let cols = grid.columns();
        let _ = writeln!(md, "| method | {} |", cols.iter().map(col_title).collect::<Vec<_>>().join(" | "));
        let _ = writeln!(md, "|---|{}", "---|".repeat(cols.len()));
        let mut grid_wall = 0.0;
        for m in &grid.methods {
            let cells: Vec<String> = cols
                .iter()
                .map(|c| {
                    let done: Vec<&RunData> = cell(&data, c, m).into_iter().filter(|d| d.status == Status::Finished).collect();
                    let wall: Vec<f64> = done.iter().map(|d| d.wall_s).filter(|w| *w > 0.0).collect();
                    let ups: Vec<f64> =
                        done.iter().filter_map(|d| mean_std(&d.rows.iter().map(|r| r.updates_per_s).collect::<Vec<_>>()).map(|x| x.0)).collect();
                    grid_wall += wall.iter().sum::<f64>();
                    match (mean_std(&wall), mean_std(&ups)) {
                        (None, None) => "-".into(),
                        (w, u) => format!("{} s, {} upd/s", w.map_or("?".into(), |w| format!("{:.0}", w.0)), u.map_or("?".into(), |u| format!("{:.0}", u.0))),
                    }
                })
                .collect();
            let _ = writeln!(md, "| {} | {} |", method_label(m), cells.join(" | "));
        }
        let untimed = data.iter().filter(|d| d.status == Status::Finished && d.wall_s <= 0.0).count();
        let untimed = if untimed > 0 { format!(" ({untimed} finished runs have no recorded wall time: `?`)") } else { String::new() };
        let _ = writeln!(md, "\nWall time of the finished runs together: {:.1} h{untimed}.\n", grid_wall / 3600.0);
        let not_done: Vec<&RunData> = data.iter().filter(|d| d.status != Status::Finished).collect();
        if !not_done.is_empty() {
            let _ = writeln!(md, "### Runs not finished\n");
            let _ = writeln!(md, "| run | status |\n|---|---|");
            for d in not_done {
                let _ = writeln!(md, "| `{}` | {} |", d.spec.id, status_word(&d.status));
            }
            let _ = writeln!(md);
        }
        let csv_path = sub.join("rounds.csv");
        let rows = raw_csv(&csv_path, &data)?;
        let _ = writeln!(md, "Raw data: [`{}/rounds.csv`]({}/rounds.csv), every round of every run ({rows} rows).\n", grid.name, grid.name);
        written.csvs.push(csv_path);
    }
    let readme = &written.readme;
    std::fs::write(readme, md).map_err(io_err(readme))?;
    Ok(written)
}

#[cfg(test)]
mod tests;
