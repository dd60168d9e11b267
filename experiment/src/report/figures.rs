//! The pictures: curves against environment steps with std bands per column, and the
//! flow-sampled trajectories of the planar tasks.

use std::{
    fmt::Write as _,
    path::{Path, PathBuf},
};

use super::load::{RoundView, RunData, Status};
use super::tables::{cell, col_file, col_title, method_label};
use crate::{
    bands::{band_plot, Band, Panel},
    grid::{method_names, Grid},
    stats::mean_std,
    trajectories, Result,
};

/// Mean +- std over the finished runs of a cell, per round: (mean env steps, mean, std);
/// a round enters only when every finished seed has a finite value there.
pub(super) fn curve(runs: &[&RunData], value: fn(&RoundView) -> f64) -> Vec<(f64, f64, f64)> {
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

pub(super) fn plot_column(path: &Path, grid: &Grid, data: &[RunData], col: &(String, usize)) -> Result<()> {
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
pub(super) fn trajectory_section(md: &mut String, pictures: &mut Vec<PathBuf>, grid: &Grid, data: &[RunData], sub: &Path) {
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
                pictures.push(png);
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
                        pictures.push(png);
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
pub(super) const TRAJECTORY_PANELS: usize = 4;
