//! The comparison's protocol: three figures of each run's greedy test returns, each per
//! (task, N) column and method as a mean with its 95 % Student-t interval over the finished
//! seeds, the methods ranked by the headline figure, which differences are separated, and
//! whether a column's runs ran one code version.
//!
//! - **Headline: the mean of the last 3 evaluations** (`rounds.csv` `greedy_return_mean` of the
//!   last three rounds). It measures where training ended, as the final value does, on three
//!   times its test episodes, so one unlucky test does not decide a column.
//! - The final value (`summary.json` `greedy_return_after`, the last evaluation).
//! - The area under the curve: the mean of every round's evaluation, which rewards learning
//!   early as well as well.
//!
//! Two methods are **separated** when their 95 % intervals do not overlap: a conservative rule
//! (two intervals that overlap a little may still differ at 5 %), and one that reads off the
//! table.

use std::fmt::Write as _;

use super::load::{RunData, Status};
use super::tables::{cell, col_title, method_label};
use crate::{
    grid::Grid,
    stats::{mean_std, t_interval},
};

/// One figure of a run's greedy test returns.
#[derive(Clone, Copy)]
pub(super) struct Figure {
    pub(super) name: &'static str,
    pub(super) value: fn(&RunData) -> Option<f64>,
}

/// Mean of the finite values (`stats::mean_std`'s).
fn mean(v: impl Iterator<Item = f64>) -> Option<f64> {
    mean_std(&v.collect::<Vec<f64>>()).map(|(m, _)| m)
}

pub(super) const LAST3: Figure = Figure { name: "mean of the last 3 evaluations", value: |d| mean(d.rows.iter().rev().take(3).map(|r| r.greedy_return_mean)) };
pub(super) const FINAL: Figure = Figure { name: "final evaluation", value: |d| d.summary.as_ref().map(|s| s.greedy_return_after) };
pub(super) const AUC: Figure = Figure { name: "area under the curve (mean over rounds)", value: |d| mean(d.rows.iter().map(|r| r.greedy_return_mean)) };
/// The figure the comparison is decided on.
pub(super) const HEADLINE: Figure = LAST3;

/// A method's figure in one column: mean, 95 % half-width (None: fewer than 2 seeds), seeds
/// finished of the grid's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Estimate {
    pub(super) mean: f64,
    pub(super) half: Option<f64>,
    pub(super) finished: usize,
    pub(super) seeds: usize,
}

impl Estimate {
    fn complete(&self) -> bool {
        self.finished == self.seeds && self.seeds > 0
    }

    fn interval(&self) -> Option<(f64, f64)> {
        self.half.map(|h| (self.mean - h, self.mean + h))
    }

    /// Separated from `other`: both intervals exist and do not overlap.
    pub(super) fn separated(&self, other: &Estimate) -> bool {
        match (self.interval(), other.interval()) {
            (Some((a0, a1)), Some((b0, b1))) => a1 < b0 || b1 < a0,
            _ => false,
        }
    }

    fn text(&self) -> String {
        let seeds = if self.complete() { String::new() } else { format!(" ({} of {} seeds)", self.finished, self.seeds) };
        match self.interval() {
            Some((lo, hi)) => format!("{:.2} [{lo:.2}, {hi:.2}]{seeds}", self.mean),
            None => format!("{:.2} (no interval: {} seed){seeds}", self.mean, self.finished),
        }
    }
}

/// `figure` of `method` in `col` over its finished seeds (None: none finished).
pub(super) fn estimate(data: &[RunData], col: &(String, usize), method: &str, figure: Figure) -> Option<Estimate> {
    let runs = cell(data, col, method);
    let vals: Vec<f64> = runs.iter().filter(|d| d.status == Status::Finished).filter_map(|d| (figure.value)(d)).collect();
    let m = mean(vals.iter().copied())?;
    Some(Estimate { mean: m, half: t_interval(&vals).map(|x| x.1), finished: vals.len(), seeds: runs.len() })
}

/// The ranks (1 = highest mean) of the methods whose seeds all finished, in `grid.methods`
/// order; None for the others.
pub(super) fn ranks(estimates: &[Option<Estimate>]) -> Vec<Option<usize>> {
    let complete: Vec<f64> = estimates.iter().flatten().filter(|e| e.complete()).map(|e| e.mean).collect();
    estimates.iter().map(|e| e.filter(Estimate::complete).map(|e| 1 + complete.iter().filter(|m| **m > e.mean).count())).collect()
}

/// The protocol's tables for the columns `cols` of `grid`: the headline figure with ranks (the
/// leader of each column in bold), then the final value and the area under the curve; a line
/// per column naming the leader and the methods separated from it; the code versions where a
/// column mixes them. Returns each method's count of first places by the headline.
pub(super) fn protocol_tables(out: &mut String, grid: &Grid, data: &[RunData], cols: &[(String, usize)]) -> Vec<usize> {
    let mut firsts = vec![0; grid.methods.len()];
    for (k, figure) in [HEADLINE, FINAL, AUC].into_iter().enumerate() {
        let headline = k == 0;
        let _ = writeln!(
            out,
            "\n{}{}, mean [95 % t-interval] over the finished seeds{}:\n",
            if headline { "Headline: " } else { "" },
            figure.name,
            if headline { ", (rank)" } else { "" }
        );
        let _ = writeln!(out, "| method | {} |", cols.iter().map(col_title).collect::<Vec<_>>().join(" | "));
        let _ = writeln!(out, "|---|{}", "---|".repeat(cols.len()));
        let table: Vec<Vec<Option<Estimate>>> = cols.iter().map(|c| grid.methods.iter().map(|m| estimate(data, c, m, figure)).collect()).collect();
        let ranked: Vec<Vec<Option<usize>>> = table.iter().map(|col| ranks(col)).collect();
        for (i, m) in grid.methods.iter().enumerate() {
            let shown: Vec<String> = (0..cols.len())
                .map(|j| match (table[j][i], ranked[j][i]) {
                    (None, _) => "missing".into(),
                    (Some(e), Some(1)) if headline => format!("**{}** (1)", e.text()),
                    (Some(e), Some(r)) if headline => format!("{} ({r})", e.text()),
                    (Some(e), _) => e.text(),
                })
                .collect();
            let _ = writeln!(out, "| {} | {} |", method_label(m), shown.join(" | "));
        }
        if headline {
            let _ = writeln!(out);
            for (j, col) in cols.iter().enumerate() {
                let Some(lead) = ranked[j].iter().position(|r| *r == Some(1)) else { continue };
                firsts[lead] += 1;
                let leader = table[j][lead].expect("ranked");
                let (apart, close): (Vec<usize>, Vec<usize>) =
                    (0..grid.methods.len()).filter(|&i| i != lead && ranked[j][i].is_some()).partition(|&i| table[j][i].is_some_and(|e| e.separated(&leader)));
                let names = |v: &[usize]| {
                    if v.is_empty() {
                        "none".to_owned()
                    } else {
                        v.iter().map(|&i| method_label(&grid.methods[i])).collect::<Vec<_>>().join(", ")
                    }
                };
                let _ = writeln!(
                    out,
                    "- {}: {} leads; separated below it: {}; not separated: {}.",
                    col_title(col),
                    method_label(&grid.methods[lead]),
                    names(&apart),
                    names(&close)
                );
            }
        }
    }
    let mut unsure = Vec::new();
    for col in cols {
        let mut versions: Vec<&str> =
            data.iter().filter(|d| d.spec.column() == *col && d.status == Status::Finished).flat_map(|d| d.versions.iter().map(String::as_str)).collect();
        versions.sort_unstable();
        versions.dedup();
        if versions.len() > 1 || versions == ["unknown"] {
            unsure.push(format!("{} ({})", col_title(col), versions.join(", ")));
        }
    }
    if !unsure.is_empty() {
        let _ = writeln!(out, "\n**Code versions mixed or not recorded** (`unknown`: attempts that predate the record): {}.", unsure.join("; "));
    }
    firsts
}

#[cfg(test)]
mod tests {
    use super::*;

    fn e(mean: f64, half: Option<f64>) -> Option<Estimate> {
        Some(Estimate { mean, half, finished: 3, seeds: 3 })
    }

    #[test]
    fn ranks_count_only_complete_cells_and_ties_share_a_rank() {
        let partial = Some(Estimate { mean: 9.0, half: None, finished: 2, seeds: 3 });
        assert_eq!(ranks(&[e(1.0, None), partial, e(2.0, None), e(1.0, None), None]), [Some(2), None, Some(1), Some(2), None]);
    }

    #[test]
    fn separated_means_intervals_apart() {
        let a = e(1.0, Some(0.2)).unwrap();
        assert!(a.separated(&e(1.5, Some(0.2)).unwrap()));
        assert!(!a.separated(&e(1.3, Some(0.2)).unwrap()));
        // No interval (one seed): never separated.
        assert!(!a.separated(&e(5.0, None).unwrap()));
    }
}
