//! The result of a table in words, a line per column.

use std::fmt::Write as _;

use super::load::RunData;
use super::tables::{cells_of, col_title, method_label, Cell, Measure};
use crate::{grid::Grid, paper::PaperNumbers};

/// The table's result in words, a line per column where MACFN's seeds all finished: the
/// baselines whose mean is above MACFN's (else MACFN's lead over the next), each with whether
/// the two ±1 std ranges overlap; and, where `paper` has the column, MACFN's ratio to the best
/// baseline here and in the paper (scale-free, as the reward formulas differ) and MACFN's
/// value as a share of the paper's. Only cells whose seeds all finished are compared.
/// Returns whether it wrote anything.
pub(super) fn plainly(out: &mut String, grid: &Grid, data: &[RunData], cols: &[(String, usize)], measure: Measure, paper: Option<&PaperNumbers>) -> bool {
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
