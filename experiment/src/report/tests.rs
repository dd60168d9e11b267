use std::path::Path;

use super::*;
use crate::grid::RunSpec;
use crate::runner::{SpecFile, SPEC_FILE};

const GRID: &str = r#"
name = "t"
methods = ["macfn", "iddpg", "maddpg"]
seeds = [0, 1, 2]
domains = { base = 60, count = 2 }
budget = { rounds = 3 }
[[task]]
task = "robot-navigation-sparse"
launch = "launch/demo.toml"
agents = [2]
"#;

/// A finished run of `spec` under `runs_dir`: 3 rounds of 48 steps, the greedy return rising
/// to `greedy` and the distinctive trajectories to `distinct`.
fn finished(runs_dir: &Path, spec: &RunSpec, greedy: f64, distinct: usize) {
    let dir = spec.dir(runs_dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(SPEC_FILE), serde_json::to_string(&SpecFile::from(spec)).unwrap()).unwrap();
    let mut t = "round,version,episodes_seen,transitions_seen,sample_return_mean,greedy_return_mean,distinct_trajectories,updates,\
                 loss_first,loss_last,loss_mean,inverse_loss,updates_per_s,collect_s,read_s,train_s,deploy_s,env_steps_per_s,env_steps\n"
        .to_owned();
    for r in 1..=3usize {
        let g = if r == 2 { f64::NAN } else { greedy * r as f64 / 3.0 };
        t.push_str(&format!("{r},{},{},{},0.1,{g},{},100,1,1,1,0,250,1,1,1,1,1000,{}\n", 100 * r, 4 * r, 48 * r, distinct * r / 3, 48 * r));
    }
    std::fs::write(dir.join("rounds.csv"), t).unwrap();
    let summary = format!(
        r#"{{"method":"{}","task":"{}","agents":{},"rounds":3,"first_round":1,"resumed":false,"episodes_seen":12,
            "updates":300,"transitions_seen":144,"env_steps":144,"distinct_trajectories":{distinct},"distinct_threshold":0.5,
            "valid_trajectories":4,"valid_return":1.0,"greedy_return_before":0.1,"greedy_return_after":{greedy},
            "greedy_returns_before":[],"greedy_returns_after":[],"weights":[]}}"#,
        spec.method, spec.task, spec.agents
    );
    std::fs::write(dir.join("summary.json"), summary).unwrap();
    std::fs::write(dir.join("experiment_attempts.json"), r#"[{"started":0,"wall_s":60.0,"rounds_before":0,"rounds_after":3,"exit":0,"domain":60}]"#).unwrap();
}

/// The first line starting `start` after the protocol's tables (from the first table of the
/// final greedy test return on), or anywhere where there is none.
fn line_of<'a>(md: &'a str, start: &str) -> &'a str {
    let body = md.split_once(": final greedy test return").map_or(md, |x| x.1);
    body.lines().find(|l| l.starts_with(start)).unwrap_or_else(|| panic!("no line starting {start:?} in\n{md}"))
}

/// The first line starting `start` in the protocol's tables.
fn protocol_line<'a>(md: &'a str, start: &str) -> &'a str {
    let p = md.split_once("the protocol's figures").map_or("", |x| x.1);
    let p = p.split_once(": final greedy test return").map_or(p, |x| x.0);
    p.lines().find(|l| l.starts_with(start)).unwrap_or_else(|| panic!("no line starting {start:?} in the protocol's tables of\n{md}"))
}

/// Decodes `path` and returns (width, height, distinct colours among its pixels, up to 3).
fn picture(path: &Path) -> (u32, u32, usize) {
    let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let px = info.color_type.samples();
    let mut colours: Vec<&[u8]> = Vec::new();
    for p in buf[..info.buffer_size()].chunks(px) {
        if !colours.contains(&p) {
            colours.push(p);
            if colours.len() == 3 {
                break;
            }
        }
    }
    (info.width, info.height, colours.len())
}

#[test]
fn tables_are_mean_and_std_over_seeds_with_the_best_complete_cell_bold_and_missing_runs_listed() {
    let tmp = tempfile::tempdir().unwrap();
    let grid = Grid::parse(Path::new("experiments/t.toml"), GRID).unwrap();
    let runs = grid.expand();
    let runs_dir = tmp.path().join("runs");
    // MACFN: greedy 1, 2, 3 -> 2.00 +- sqrt(2/3) = 0.82; distinct 3, 4, 5 -> 4.0 +- 0.8.
    // IDDPG: greedy 2.5 x 3 -> 2.50 +- 0.00 (the best greedy); distinct 1 x 3.
    // MADDPG: seeds 0 and 1 only (greedy 9: higher, but incomplete, so never bold); seed 2 missing.
    for (spec, (g, d)) in runs.iter().zip([(1.0, 3), (2.0, 4), (3.0, 5), (2.5, 1), (2.5, 1), (2.5, 1), (9.0, 9), (9.0, 9)]) {
        finished(&runs_dir, spec, g, d);
    }
    let out = tmp.path().join("results");
    let opts = ReportOptions {
        root: crate::test_root().into(),
        runs_dir: runs_dir.clone(),
        out: out.clone(),
        paper: None,
        command: "macfn experiment report t".into(),
    };
    let w = write_report(std::slice::from_ref(&grid), &opts).unwrap();
    assert_eq!(w.counts.get("finished"), Some(&8));
    assert_eq!(w.counts.get("missing"), Some(&1));
    let md = std::fs::read_to_string(&w.readme).unwrap();
    let greedy = md.split(": final greedy test return").nth(1).unwrap();
    assert_eq!(line_of(greedy, "| MACFN |"), "| MACFN | 2.00 ± 0.82 |");
    assert_eq!(line_of(greedy, "| IDDPG |"), "| IDDPG | **2.50 ± 0.00** |");
    assert_eq!(line_of(greedy, "| MADDPG |"), "| MADDPG | 9.00 ± 0.00 (2 of 3 seeds) |");
    let distinct = md.split(": valid distinctive trajectories").nth(1).unwrap();
    assert_eq!(line_of(distinct, "| MACFN |"), "| MACFN | **4.0 ± 0.8** |");
    assert_eq!(line_of(distinct, "| IDDPG |"), "| IDDPG | 1.0 ± 0.0 |");
    assert!(md.contains("Runs: 8 of 9; 8 finished, 1 missing."), "{md}");
    assert!(md.contains("| `t/robot-navigation-sparse-n2/maddpg/seed2` | missing |"), "the missing run is listed: {md}");
    assert!(md.contains("valid from return 1, distinct beyond 0.5"), "{md}");
    // In words: the baseline above MACFN, plainly, and MACFN's lead where it has one; MADDPG,
    // with a seed missing, is not compared.
    assert_eq!(
        line_of(greedy, "- robot-navigation-sparse N=2:"),
        "- robot-navigation-sparse N=2: **IDDPG 2.50 ± 0.00 (gap 0.50; the ±1 std ranges overlap) above MACFN's 2.00 ± 0.82**. \
         Not compared, seeds unfinished: MADDPG (2 of 3 seeds)."
    );
    assert_eq!(
        line_of(distinct, "- robot-navigation-sparse N=2:"),
        "- robot-navigation-sparse N=2: MACFN's 4.0 ± 0.8 is the highest; next IDDPG 1.0 ± 0.0 (gap 3.0; the ±1 std ranges do not overlap). \
         Not compared, seeds unfinished: MADDPG (2 of 3 seeds)."
    );
    assert_eq!(md.matches("What the measurements suggest").count(), 1, "{md}");
    // One picture per column, decodable and not blank.
    assert_eq!(w.pictures, vec![out.join("t/robot-navigation-sparse-n2.png")]);
    let (width, height, colours) = picture(&w.pictures[0]);
    assert!(width > 100 && height > 100 && colours >= 3, "{width}x{height}, {colours} colours");
    assert!(md.contains("![robot-navigation-sparse N=2](t/robot-navigation-sparse-n2.png)"));
    // The raw CSV: every round of every finished run, led by the run's identity.
    let csv = std::fs::read_to_string(out.join("t/rounds.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 1 + 8 * 3, "{csv}");
    assert!(lines[0].starts_with("run,task,agents,method,seed,status,round,version,"), "{}", lines[0]);
    assert!(lines[1].starts_with("t/robot-navigation-sparse-n2/macfn/seed0,robot-navigation-sparse,2,macfn,0,finished,1,"), "{}", lines[1]);
    // Time per run: 60 s each.
    assert_eq!(line_of(md.split("Time per run").nth(1).unwrap(), "| MACFN |"), "| MACFN | 60 s, 250 upd/s |");
    // The protocol's headline: the mean of the last 3 evaluations (g/3, NaN, g: 2g/3 per run).
    // MACFN 0.67, 1.33, 2.00: mean 1.33, sample std 0.67, t(2 df) 4.303 -> +-1.66; IDDPG 1.67 x 3.
    assert_eq!(protocol_line(&md, "| MACFN |"), "| MACFN | 1.33 [-0.32, 2.99] (2) |");
    assert_eq!(protocol_line(&md, "| IDDPG |"), "| IDDPG | **1.67 [1.67, 1.67]** (1) |");
    assert_eq!(protocol_line(&md, "| MADDPG |"), "| MADDPG | 6.00 [6.00, 6.00] (2 of 3 seeds) |");
    assert_eq!(
        protocol_line(&md, "- robot-navigation-sparse N=2:"),
        "- robot-navigation-sparse N=2: IDDPG leads; separated below it: none; not separated: MACFN."
    );
    assert!(md.contains("First by the headline, of 1 columns: MACFN 0, IDDPG 1, MADDPG 0."), "{md}");
    // The final value's table and the area under the curve's (mean of g/3 and g, NaN left out).
    let final_table = md.split("\nfinal evaluation, mean").nth(1).unwrap();
    assert_eq!(final_table.lines().find(|l| l.starts_with("| IDDPG |")), Some("| IDDPG | 2.50 [2.50, 2.50] |"));
    let auc_table = md.split("\narea under the curve (mean over rounds), mean").nth(1).unwrap();
    assert_eq!(auc_table.lines().find(|l| l.starts_with("| MACFN |")), Some("| MACFN | 1.33 [-0.32, 2.99] |"));
    // The runs' attempts name no commit: said.
    assert!(
        md.contains("**Code versions mixed or not recorded** (`unknown`: attempts that predate the record): robot-navigation-sparse N=2 (unknown)."),
        "{md}"
    );
}

#[test]
fn partial_and_unusable_runs_are_reported_not_averaged() {
    let tmp = tempfile::tempdir().unwrap();
    let grid = Grid::parse(Path::new("experiments/t.toml"), GRID).unwrap();
    let runs = grid.expand();
    let runs_dir = tmp.path().join("runs");
    for spec in &runs[..3] {
        finished(&runs_dir, spec, 1.0, 2);
    }
    // IDDPG seed 0: started, summary gone (interrupted in round 3 after a checkpoint).
    finished(&runs_dir, &runs[3], 5.0, 5);
    let dir = runs[3].dir(&runs_dir);
    std::fs::remove_file(dir.join("summary.json")).unwrap();
    std::fs::write(dir.join("checkpoint.safetensors"), b"x").unwrap();
    // IDDPG seed 1: a summary that is not JSON.
    finished(&runs_dir, &runs[4], 5.0, 5);
    std::fs::write(runs[4].dir(&runs_dir).join("summary.json"), "{").unwrap();
    // IDDPG seed 2: finished with a discount that is no longer the config's.
    finished(&runs_dir, &runs[5], 5.0, 5);
    std::fs::write(runs[5].dir(&runs_dir).join(crate::settings::BASELINE_COPY), "method = \"iddpg\"\ngamma = 0.5\n").unwrap();
    let out = tmp.path().join("results");
    let opts = ReportOptions { root: crate::test_root().into(), runs_dir, out, paper: None, command: "r".into() };
    let w = write_report(std::slice::from_ref(&grid), &opts).unwrap();
    let md = std::fs::read_to_string(&w.readme).unwrap();
    assert_eq!(line_of(&md, "| IDDPG |"), "| IDDPG | missing (0 of 3 seeds) |");
    assert_eq!(line_of(&md, "| MACFN |"), "| MACFN | **1.00 ± 0.00** |");
    assert_eq!(
        line_of(&md, "- robot-navigation-sparse N=2:"),
        "- robot-navigation-sparse N=2: MACFN's 1.00 ± 0.00; no baseline has all its seeds finished. \
         Not compared, seeds unfinished: IDDPG (0 of 3 seeds), MADDPG (0 of 3 seeds)."
    );
    assert!(md.contains("| `t/robot-navigation-sparse-n2/iddpg/seed0` | partial (3 rounds) |"), "{md}");
    let broken = line_of(&md, "| `t/robot-navigation-sparse-n2/iddpg/seed1` |");
    assert!(broken.contains("unusable") && broken.contains("summary.json"), "{broken}");
    let stale = line_of(&md, "| `t/robot-navigation-sparse-n2/iddpg/seed2` |");
    assert!(stale.contains("unusable") && stale.contains("made with other settings") && stale.contains("gamma 0.5 there"), "{stale}");
    assert_eq!((w.counts["finished"], w.counts["partial"], w.counts["unusable"], w.counts["missing"]), (3, 1, 2, 3));
    // The picture is still drawn (no curve for a method without a finished run).
    assert!(std::fs::metadata(&w.pictures[0]).unwrap().len() > 1000);
}

fn paper() -> PaperNumbers {
    PaperNumbers::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/paper_numbers.toml")).unwrap()
}

/// `GRID` on food collection at the agent counts `agents` (e.g. "[3, 5]").
fn food_grid(agents: &str) -> String {
    GRID.replace("robot-navigation-sparse", "food-collection-sparse").replace("launch/demo.toml", "launch/food-collection-sparse.toml").replace("[2]", agents)
}

/// The report, with the repository's paper numbers, of the grid file `text` after `runs`
/// wrote its run directories under the given folder: (its temporary directory, what it
/// wrote, its README).
fn report_with_paper(text: &str, runs: impl Fn(&Path, &Grid)) -> (tempfile::TempDir, Written, String) {
    let tmp = tempfile::tempdir().unwrap();
    let grid = Grid::parse(Path::new("experiments/t.toml"), text).unwrap();
    runs(&tmp.path().join("runs"), &grid);
    let opts = ReportOptions {
        root: crate::test_root().into(),
        runs_dir: tmp.path().join("runs"),
        out: tmp.path().join("results"),
        paper: Some(paper()),
        command: "r".into(),
    };
    let w = write_report(std::slice::from_ref(&grid), &opts).unwrap();
    let md = std::fs::read_to_string(&w.readme).unwrap();
    (tmp, w, md)
}

#[test]
fn the_paper_numbers_stand_next_to_the_table_of_the_same_task_and_agent_counts() {
    let (_tmp, w, md) = report_with_paper(&food_grid("[3, 5]"), |_, _| {});
    let comparability = paper().comparability;
    assert!(md.contains("The paper's Table 1 (food-collection-sparse, 5 seeds); Luo et al."), "{md}");
    assert!(md.contains("| method | food-collection-sparse N=3 | food-collection-sparse N=5 |"), "{md}");
    // MACFN's N = 5 of Table 1 is 2.35 +- 0.13, the best there.
    let paper_part = md.split("The paper's Table 1").nth(1).unwrap();
    assert!(line_of(paper_part, "| MACFN |").ends_with("| **2.35 ± 0.13** |"), "{}", line_of(paper_part, "| MACFN |"));
    assert!(md.contains(&comparability));
    assert_eq!(w.counts["missing"], 2 * 3 * 3);
    // No run has a round: no empty curve pictures, a line per column instead.
    assert!(w.pictures.is_empty(), "{:?}", w.pictures);
    assert!(md.contains("food-collection-sparse N=5: no rounds recorded yet."), "{md}");
    assert!(md.contains("food-collection-sparse N=3: no finished MACFN run."), "{md}");
}

#[test]
fn a_group_of_several_tasks_shows_the_paper_numbers_of_every_task_it_has_a_table_for() {
    // As `small`: one group of single counts, the first task without a paper table.
    let text = format!(
        "{GRID}[[task]]\ntask = \"food-collection-sparse\"\nlaunch = \"launch/food-collection-sparse.toml\"\nagents = [3]\n\
         [[task]]\ntask = \"predator-prey-sparse\"\nlaunch = \"launch/predator-prey-sparse.toml\"\nagents = [3]\n"
    );
    let (_tmp, _, md) = report_with_paper(&text, |_, _| {});
    assert!(md.contains("The paper's Table 1 (food-collection-sparse, 5 seeds), Table 2 (predator-prey-sparse, 5 seeds); Luo et al."), "{md}");
    let paper_part = md.split("The paper's Table 1").nth(1).unwrap();
    assert_eq!(line_of(paper_part, "| method |"), "| method | food-collection-sparse N=3 | predator-prey-sparse N=3 |");
    // Table 1 N = 3: MACFN 2.00 +- 0.05 (best); Table 2 N = 3: MACFN 1.55 +- 0.03 (best), IDDPG 1.31 +- 0.18.
    assert_eq!(line_of(paper_part, "| MACFN |"), "| MACFN | **2.00 ± 0.05** | **1.55 ± 0.03** |");
    assert_eq!(line_of(paper_part, "| IDDPG |"), "| IDDPG | 1.19 ± 0.20 | 1.31 ± 0.18 |");
    assert_eq!(md.matches("The paper's ").count(), 1, "one paper table, under the return table: {md}");
}

#[test]
fn a_report_keeps_each_finished_runs_small_files_and_reads_a_run_from_them_when_its_directory_is_gone() {
    let tmp = tempfile::tempdir().unwrap();
    let grid = Grid::parse(Path::new("experiments/t.toml"), GRID).unwrap();
    let runs = grid.expand();
    let runs_dir = tmp.path().join("runs");
    for (spec, g) in runs[..3].iter().zip([1.0, 2.0, 3.0]) {
        finished(&runs_dir, spec, g, 3);
    }
    let live = runs[0].dir(&runs_dir);
    std::fs::create_dir_all(live.join("bags")).unwrap();
    std::fs::write(live.join("checkpoint.safetensors"), b"x").unwrap();
    let out = tmp.path().join("results");
    let opts = ReportOptions { root: crate::test_root().into(), runs_dir: runs_dir.clone(), out: out.clone(), paper: None, command: "r".into() };
    let first = write_report(std::slice::from_ref(&grid), &opts).unwrap();
    assert_eq!(first.archived, 3);
    let copy = runs[0].dir(&out);
    for name in [SPEC_FILE, "summary.json", "rounds.csv", "experiment_attempts.json"] {
        assert_eq!(std::fs::read(copy.join(name)).unwrap(), std::fs::read(live.join(name)).unwrap(), "{name}");
    }
    assert!(!copy.join("bags").exists() && !copy.join("checkpoint.safetensors").exists(), "bags and weights stay out of the copy");
    let md_first = std::fs::read_to_string(&first.readme).unwrap();
    let csv_first = std::fs::read_to_string(out.join("t/rounds.csv")).unwrap();

    // The run directories are gone (a fresh clone): the same tables, curves and raw rows.
    std::fs::remove_dir_all(&runs_dir).unwrap();
    let again = write_report(std::slice::from_ref(&grid), &opts).unwrap();
    assert_eq!(again.archived, 0);
    let md = std::fs::read_to_string(&again.readme).unwrap();
    assert_eq!(line_of(&md, "| MACFN |"), line_of(&md_first, "| MACFN |"));
    assert_eq!(line_of(&md, "| MACFN |"), "| MACFN | **2.00 ± 0.82** |");
    assert_eq!(line_of(md.split("Time per run").nth(1).unwrap(), "| MACFN |"), "| MACFN | 60 s, 250 upd/s |");
    assert!(md.contains("Runs: 3 of 9; 3 finished, 6 missing (3 read from their copies in"), "{md}");
    assert_eq!(std::fs::read_to_string(out.join("t/rounds.csv")).unwrap(), csv_first);

    // A copy rebuilt from an earlier raw CSV: only the fields the report reads, and where from.
    std::fs::write(
        runs[1].dir(&out).join("summary.json"),
        r#"{"method":"macfn","task":"robot-navigation-sparse","agents":2,"rounds":3,"first_round":1,"distinct_trajectories":3,
            "distinct_threshold":0.5,"valid_return":1.0,"greedy_return_after":5.0,"reconstructed":"old/rounds.csv"}"#,
    )
    .unwrap();
    let md = std::fs::read_to_string(write_report(std::slice::from_ref(&grid), &opts).unwrap().readme).unwrap();
    assert_eq!(line_of(&md, "| MACFN |"), "| MACFN | **3.00 ± 1.63** |");
    assert!(md.contains("1 of them rebuilt from old/rounds.csv"), "{md}");

    // A run directory that is back wins over the copy, and replaces it.
    finished(&runs_dir, &runs[1], 2.0, 3);
    let w = write_report(std::slice::from_ref(&grid), &opts).unwrap();
    assert_eq!(w.archived, 1);
    let md = std::fs::read_to_string(&w.readme).unwrap();
    assert_eq!(line_of(&md, "| MACFN |"), "| MACFN | **2.00 ± 0.82** |");
    assert!(!std::fs::read_to_string(runs[1].dir(&out).join("summary.json")).unwrap().contains("reconstructed"));

    // A copy whose round trained more updates than its row says is no finished run: the report
    // says why (and the grid runs it again).
    let rounds = runs[2].dir(&out).join("rounds.csv");
    let t = std::fs::read_to_string(&rounds).unwrap().replacen("\n1,100,", "\n1,157,", 1);
    std::fs::write(&rounds, t).unwrap();
    let md = std::fs::read_to_string(write_report(std::slice::from_ref(&grid), &opts).unwrap().readme).unwrap();
    let why = line_of(&md, &format!("| `{}` |", runs[2].id));
    assert!(why.contains("unusable: ") && why.contains("round 1 moved the version from 0 to 157 (157 updates) but counts 100 updates"), "{why}");
    assert_eq!(line_of(&md, "| MACFN |"), "| MACFN | 1.50 ± 0.50 (2 of 3 seeds) |");
}

#[test]
fn in_words_a_macfn_lead_is_set_against_the_papers_and_an_unfinished_macfn_is_not_compared() {
    // N = 3: MACFN 1.8, IDDPG 1.8 (a tie), MADDPG 1.5; N = 4: MACFN's seed 2 unfinished.
    let (_tmp, _, md) = report_with_paper(&food_grid("[3, 4]"), |runs_dir, grid| {
        for spec in grid.expand() {
            let greedy = if spec.method == "maddpg" { 1.5 } else { 1.8 };
            if !(spec.agents == 4 && spec.method == "macfn" && spec.seed == 2) {
                finished(runs_dir, &spec, greedy, 3);
            }
        }
    });
    // The paper's Table 1 at N = 3: MACFN 2.00, its best baseline MADDPG 1.72 (2.00 / 1.72 = 1.16).
    assert_eq!(
        line_of(&md, "- food-collection-sparse N=3:"),
        "- food-collection-sparse N=3: MACFN's 1.80 ± 0.00 is the highest, tied with IDDPG 1.80 ± 0.00; next MADDPG 1.50 ± 0.00 (gap 0.30; \
         the ±1 std ranges do not overlap). MACFN over the best baseline: 1.00 x here (IDDPG), 1.16 x in the paper's Table 1 (MADDPG); \
         MACFN's 1.80 is 90 % of the paper's 2.00."
    );
    assert_eq!(line_of(&md, "- food-collection-sparse N=4:"), "- food-collection-sparse N=4: not compared: MACFN has 2 of 3 seeds finished.");
}
