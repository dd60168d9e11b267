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

use std::{collections::BTreeMap, fmt::Write as _, path::PathBuf};

use crate::{grid::Grid, io_err, paper::PaperNumbers, stats::mean_std, Result};

mod figures;
mod load;
mod prose;
mod protocol;
mod raw;
mod tables;

use figures::{plot_column, trajectory_section};
use load::archive_runs;
pub use load::{read_runs, RoundView, RunData, Status, ARCHIVED};
use prose::plainly;
use protocol::protocol_tables;
use raw::{raw_csv, status_word};
pub use tables::method_label;
use tables::{cell, col_file, col_title, groups, paper_table, value_table, DISTINCT, GREEDY};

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
    let _ = writeln!(
        md,
        "The comparison's headline: the **mean of the last 3 evaluations** of the greedy test return, per column and method \
         the mean over the finished seeds with its 95 % Student-t interval (sample std, seeds - 1 degrees of freedom). It \
         measures where training ended, as the final value does, on three times its test episodes, so that one unlucky \
         test does not decide a column; the final value and the area under the curve (the mean of every round's \
         evaluation) stand beside it. Ranks count the cells whose seeds all finished; two methods are *separated* when \
         their intervals do not overlap (conservative). Every attempt records the commit it ran at and whether the tree \
         had changes; a column whose runs ran different code says so.\n"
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
        let mut firsts = vec![0; grid.methods.len()];
        let mut columns = 0;
        for (title, cols) in groups(grid) {
            let _ = writeln!(md, "### {title}: the protocol's figures of the greedy test return");
            for (n, f) in firsts.iter_mut().zip(protocol_tables(&mut md, grid, &data, &cols)) {
                *n += f;
            }
            columns += cols.len();
            let _ = writeln!(md);
        }
        let _ = writeln!(
            md,
            "First by the headline, of {columns} columns: {}.\n",
            grid.methods.iter().zip(&firsts).map(|(m, n)| format!("{} {n}", method_label(m))).collect::<Vec<_>>().join(", ")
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
        trajectory_section(&mut md, &mut written.pictures, grid, &data, &sub);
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
