//! Whether runs made again reproduce the committed ones: each selected run, made again in
//! another runs directory (`macfn experiment run GRID --only ... --runs-dir DIR --results none`),
//! against its committed copy (the report's folder, `results/`): every round's greedy test
//! return, distinctive trajectories and updates, the final greedy return and the distinctive
//! trajectories of the run, all exactly (a run is deterministic at its seeds on one machine
//! kind; a difference means other code or another machine, and the report of the grid says
//! which code each attempt ran).

use std::path::Path;

use crate::{
    grid::RunSpec,
    report::RoundView,
    runner::{read_summary, RunSummary},
    Result,
};

/// How one run made again compares with its committed copy.
#[derive(Clone, Debug, PartialEq)]
pub enum Verdict {
    /// Every compared figure is the same.
    Same,
    /// The figures that differ, each `name: here X, committed Y`.
    Differs(Vec<String>),
    /// One side has no finished run: which.
    Missing(String),
}

/// One run's [`Verdict`].
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    pub id: String,
    pub verdict: Verdict,
}

/// A run's figures: its summary and rounds, if finished.
fn figures(dir: &Path) -> Result<Option<(RunSummary, Vec<RoundView>)>> {
    let Some(summary) = read_summary(dir)? else { return Ok(None) };
    let rows: Vec<RoundView> = macfn_trainer::metrics::read_rows(&dir.join("rounds.csv"))?;
    Ok(Some((summary, rows)))
}

/// Equal as the files hold them: NaN equals NaN (a round without an evaluation), otherwise `==`.
fn same(a: f64, b: f64) -> bool {
    a == b || (a.is_nan() && b.is_nan())
}

/// Compares each of `runs` in `fresh` (the runs made again) with its copy in `committed`.
pub fn compare(runs: &[RunSpec], fresh: &Path, committed: &Path) -> Result<Vec<Comparison>> {
    runs.iter()
        .map(|spec| {
            let (here, there) = (figures(&spec.dir(fresh))?, figures(&spec.dir(committed))?);
            let verdict = match (here, there) {
                (None, _) => Verdict::Missing(format!("no finished run in {}", spec.dir(fresh).display())),
                (_, None) => Verdict::Missing(format!("no committed run in {}", spec.dir(committed).display())),
                (Some((s, rows)), Some((c, committed_rows))) => {
                    let mut diff = Vec::new();
                    if !same(s.greedy_return_after, c.greedy_return_after) {
                        diff.push(format!("greedy_return_after: here {}, committed {}", s.greedy_return_after, c.greedy_return_after));
                    }
                    if s.distinct_trajectories != c.distinct_trajectories {
                        diff.push(format!("distinct_trajectories: here {}, committed {}", s.distinct_trajectories, c.distinct_trajectories));
                    }
                    if rows.len() != committed_rows.len() {
                        diff.push(format!("rounds: here {}, committed {}", rows.len(), committed_rows.len()));
                    }
                    for (a, b) in rows.iter().zip(&committed_rows) {
                        if !same(a.greedy_return_mean, b.greedy_return_mean) || a.distinct_trajectories != b.distinct_trajectories || a.updates != b.updates {
                            diff.push(format!(
                                "round {}: greedy {} / distinct {} / updates {} here, {} / {} / {} committed",
                                a.round, a.greedy_return_mean, a.distinct_trajectories, a.updates, b.greedy_return_mean, b.distinct_trajectories, b.updates
                            ));
                        }
                    }
                    if diff.is_empty() {
                        Verdict::Same
                    } else {
                        Verdict::Differs(diff)
                    }
                }
            };
            Ok(Comparison { id: spec.id.clone(), verdict })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Grid;

    const GRID: &str = r#"
name = "t"
methods = ["macfn", "iddpg"]
seeds = [0]
domains = { base = 60, count = 2 }
budget = { rounds = 2 }
[[task]]
task = "robot-navigation-sparse"
launch = "launch/demo.toml"
agents = [2]
"#;

    fn write_run(root: &Path, spec: &RunSpec, greedy: [f64; 2], distinct: usize) {
        let dir = spec.dir(root);
        std::fs::create_dir_all(&dir).unwrap();
        let mut csv = "round,transitions_seen,env_steps,greedy_return_mean,distinct_trajectories,updates,updates_per_s\n".to_owned();
        for (r, g) in greedy.iter().enumerate() {
            csv.push_str(&format!("{},{},{},{g},{distinct},10,100\n", r + 1, 48 * (r + 1), 48 * (r + 1)));
        }
        std::fs::write(dir.join("rounds.csv"), csv).unwrap();
        let summary = format!(
            r#"{{"method":"{}","task":"{}","agents":2,"rounds":2,"first_round":1,"distinct_trajectories":{distinct},"distinct_threshold":0.5,
                "valid_return":null,"greedy_return_after":{}}}"#,
            spec.method, spec.task, greedy[1]
        );
        std::fs::write(dir.join("summary.json"), summary).unwrap();
    }

    #[test]
    fn the_same_figures_are_the_same_and_any_difference_is_named() {
        let tmp = tempfile::tempdir().unwrap();
        let (fresh, committed) = (tmp.path().join("fresh"), tmp.path().join("results"));
        let runs = Grid::parse(Path::new("experiments/t.toml"), GRID).unwrap().expand();
        assert_eq!(runs.len(), 2);
        write_run(&committed, &runs[0], [0.5, 2.469113511020294], 53);
        write_run(&fresh, &runs[0], [0.5, 2.469113511020294], 53);
        write_run(&committed, &runs[1], [0.4, 0.8283096629930943], 26);
        write_run(&fresh, &runs[1], [0.4, 0.589], 26);
        let out = compare(&runs, &fresh, &committed).unwrap();
        assert_eq!(out[0].verdict, Verdict::Same, "{out:?}");
        let Verdict::Differs(d) = &out[1].verdict else { panic!("{out:?}") };
        assert_eq!(d[0], "greedy_return_after: here 0.589, committed 0.8283096629930943");
        assert!(d[1].starts_with("round 2: greedy 0.589"), "{d:?}");
        assert_eq!(d.len(), 2, "{d:?}");
        // A run not made again is missing, not the same.
        std::fs::remove_dir_all(runs[0].dir(&fresh)).unwrap();
        assert!(matches!(&compare(&runs, &fresh, &committed).unwrap()[0].verdict, Verdict::Missing(m) if m.contains("no finished run")));
    }
}
