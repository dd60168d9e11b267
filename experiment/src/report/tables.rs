//! The tables: one cell per method and (task, N) column, mean +- std over the finished seeds,
//! the best complete mean in bold; the paper's numbers beside ours; the column groups.

use std::fmt::Write as _;

use super::load::{RunData, Status};
use crate::{
    grid::{method_names, Grid},
    paper::{PaperNumbers, PaperTable},
    runner::RunSummary,
    stats::mean_std,
};

/// The cells of one (task, N) column and one method: its runs, in seed order.
pub(super) fn cell<'a>(data: &'a [RunData], col: &(String, usize), method: &str) -> Vec<&'a RunData> {
    data.iter().filter(|d| d.spec.task == col.0 && d.spec.agents == col.1 && d.spec.method == method).collect()
}

/// A table cell: mean +- std over the finished seeds, and whether every seed finished.
pub(super) struct Cell {
    pub(super) mean_std: Option<(f64, f64)>,
    pub(super) finished: usize,
    pub(super) seeds: usize,
}

pub(super) fn summarise(runs: &[&RunData], value: impl Fn(&RunSummary) -> f64) -> Cell {
    let vals: Vec<f64> = runs.iter().filter(|d| d.status == Status::Finished).filter_map(|d| d.summary.as_ref()).map(&value).collect();
    Cell { mean_std: mean_std(&vals), finished: vals.len(), seeds: runs.len() }
}

pub(super) fn col_title(col: &(String, usize)) -> String {
    format!("{} N={}", col.0, col.1)
}

pub(super) fn col_file(col: &(String, usize)) -> String {
    format!("{}-n{}", col.0, col.1)
}

/// What a table shows: its name in words, the decimals shown, and its value in a run's summary.
#[derive(Clone, Copy)]
pub(super) struct Measure {
    pub(super) what: &'static str,
    pub(super) digits: usize,
    pub(super) value: fn(&RunSummary) -> f64,
}

pub(super) const GREEDY: Measure = Measure { what: "final greedy test return", digits: 2, value: |s| s.greedy_return_after };
pub(super) const DISTINCT: Measure = Measure { what: "valid distinctive trajectories", digits: 1, value: |s| s.distinct_trajectories as f64 };

/// Markdown table rows: method x columns, the best complete mean of each column in bold.
pub(super) fn value_table(out: &mut String, grid: &Grid, data: &[RunData], cols: &[(String, usize)], measure: Measure) {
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
pub(super) fn cells_of(grid: &Grid, data: &[RunData], cols: &[(String, usize)], value: fn(&RunSummary) -> f64) -> Vec<Vec<Cell>> {
    grid.methods.iter().map(|m| cols.iter().map(|c| summarise(&cell(data, c, m), value)).collect()).collect()
}

/// The paper's spelling of a method.
pub fn method_label(m: &str) -> String {
    macfn_trainer::methods::method(m).map_or_else(|| m.to_owned(), |info| info.label.to_owned())
}

/// The paper's numbers at the columns of `cols` it has a table for (any of its tables: the
/// single-count group of `small` holds food collection and predator-prey at N = 3, Tables 1 and
/// 2), in one table under ours; nothing when it has none of them.
pub(super) fn paper_table(out: &mut String, paper: &PaperNumbers, grid: &Grid, cols: &[(String, usize)]) {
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
pub(super) fn groups(grid: &Grid) -> Vec<(String, Vec<(String, usize)>)> {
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
