use std::path::Path;

use super::*;
use crate::grid::Grid;

const GRID: &str = r#"
name = "t"
methods = ["macfn", "maddpg"]
seeds = [0]
domains = { base = 60, count = 2 }
budget = { rounds = 3, episodes_per_round = 4 }
[[task]]
task = "robot-navigation-sparse"
launch = "launch/demo.toml"
agents = [2]
"#;

fn runs() -> Vec<RunSpec> {
    Grid::parse(Path::new("t.toml"), GRID).unwrap().expand()
}

const HEADER: &str = "round,version,episodes_seen,transitions_seen,sample_return_mean,greedy_return_mean,distinct_trajectories,updates,loss_first,loss_last,loss_mean,inverse_loss,updates_per_s,collect_s,read_s,train_s,deploy_s,env_steps_per_s,env_steps\n";

fn write_rounds(dir: &Path, n: usize) {
    let mut t = HEADER.to_owned();
    for r in 1..=n {
        t.push_str(&format!("{r},{},{},{},0.1,0.5,{r},100,1,1,1,0,100,1,1,1,1,1000,{}\n", 100 * r, 4 * r, 48 * r, 48 * r));
    }
    std::fs::write(dir.join("rounds.csv"), t).unwrap();
}

fn summary(method: &str, last_round: usize) -> String {
    format!(
        r#"{{"method":"{method}","task":"robot-navigation-sparse","agents":2,"rounds":{last_round},"first_round":1,"resumed":false,
            "episodes_seen":12,"updates":300,"transitions_seen":144,"env_steps":144,"distinct_trajectories":3,"distinct_threshold":0.5,
            "valid_trajectories":4,"valid_return":1.0,"greedy_return_before":0.2,"greedy_return_after":1.5,
            "greedy_returns_before":[0.2],"greedy_returns_after":[1.5],"weights":[]}}"#
    )
}

/// A run directory as `macfn experiment run` leaves it after `rounds` rounds of `spec`.
fn started(spec: &RunSpec, dir: &Path, rounds: usize) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join(SPEC_FILE), serde_json::to_string(&SpecFile::from(spec)).unwrap()).unwrap();
    if rounds > 0 {
        write_rounds(dir, rounds);
        std::fs::write(dir.join(CHECKPOINT), b"x").unwrap();
        let state = if spec.method == "macfn" { r#"{"total_updates":1}"#.to_owned() } else { format!(r#"{{"method":"{}"}}"#, spec.method) };
        std::fs::write(dir.join(TRAINER_STATE), state).unwrap();
    }
}

#[test]
fn fresh_finished_and_partial_runs_are_told_apart() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = runs();
    let (mac, mad) = (&runs[0], &runs[1]);
    let dir = mac.dir(tmp.path());
    assert_eq!(classify(crate::test_root(), mac, &dir).unwrap(), RunState::Fresh, "no directory");
    std::fs::create_dir_all(&dir).unwrap();
    assert_eq!(classify(crate::test_root(), mac, &dir).unwrap(), RunState::Fresh, "an empty directory");
    started(mac, &dir, 0);
    assert_eq!(classify(crate::test_root(), mac, &dir).unwrap(), RunState::Partial { rounds_done: 0 }, "started, no round yet");
    started(mac, &dir, 2);
    assert_eq!(classify(crate::test_root(), mac, &dir).unwrap(), RunState::Partial { rounds_done: 2 });
    assert_eq!(classify(crate::test_root(), mac, &dir).unwrap().label(mac), "partial (2/3 rounds)");
    write_rounds(&dir, 3);
    std::fs::write(dir.join("summary.json"), summary("macfn", 3)).unwrap();
    match classify(crate::test_root(), mac, &dir).unwrap() {
        RunState::Finished(s) => assert_eq!((s.method.as_str(), s.greedy_return_after, s.last_round()), ("macfn", 1.5, 3)),
        other => panic!("{other:?}"),
    }
    // The baseline's run of the same cell is a directory of its own.
    let dir = mad.dir(tmp.path());
    started(mad, &dir, 1);
    assert_eq!(classify(crate::test_root(), mad, &dir).unwrap(), RunState::Partial { rounds_done: 1 });
}

/// What a report keeps of a finished run ([`crate::report::ARCHIVED`]), copied to `to`.
fn keep_copy(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for name in crate::report::ARCHIVED.iter().filter(|n| from.join(n).exists()) {
        std::fs::copy(from.join(name), to.join(name)).unwrap();
    }
}

/// A finished run of `mac` under `runs_dir`; returns its directory.
fn finished_macfn(mac: &RunSpec, runs_dir: &Path) -> std::path::PathBuf {
    let dir = mac.dir(runs_dir);
    started(mac, &dir, 3);
    std::fs::write(dir.join("summary.json"), summary("macfn", 3)).unwrap();
    dir
}

#[test]
fn a_run_finished_in_the_reports_copy_counts_as_finished_where_its_directory_is_gone() {
    let tmp = tempfile::tempdir().unwrap();
    let (runs_dir, archive) = (tmp.path().join("runs"), tmp.path().join("results"));
    let mac = &runs()[0];
    let dir = finished_macfn(mac, &runs_dir);
    keep_copy(&dir, &mac.dir(&archive));
    std::fs::remove_dir_all(&runs_dir).unwrap();
    let (state, from) = locate(crate::test_root(), mac, &runs_dir, Some(&archive)).unwrap();
    assert!(matches!(state, RunState::Finished(_)), "{state:?}");
    assert_eq!(from, mac.dir(&archive));
    // Without the report's folder, or with a run directory begun again, the directory decides.
    assert_eq!(locate(crate::test_root(), mac, &runs_dir, None).unwrap(), (RunState::Fresh, dir.clone()));
    started(mac, &dir, 1);
    assert_eq!(locate(crate::test_root(), mac, &runs_dir, Some(&archive)).unwrap(), (RunState::Partial { rounds_done: 1 }, dir.clone()));
    std::fs::remove_dir_all(&runs_dir).unwrap();
    // A copy made for another budget is not this run's: it runs fresh.
    let mut longer = mac.clone();
    longer.rounds = 4;
    assert_eq!(locate(crate::test_root(), &longer, &runs_dir, Some(&archive)).unwrap(), (RunState::Fresh, longer.dir(&runs_dir)));
}

#[test]
fn a_run_with_a_round_trained_past_its_updates_is_refused_and_its_copy_runs_again() {
    let tmp = tempfile::tempdir().unwrap();
    let (runs_dir, archive) = (tmp.path().join("runs"), tmp.path().join("results"));
    let mac = &runs()[0];
    let dir = finished_macfn(mac, &runs_dir);
    assert!(matches!(classify(crate::test_root(), mac, &dir).unwrap(), RunState::Finished(_)));
    // Round 2 went from version 100 to 257 while its row counts 100 updates (an interrupted
    // round trained again on top of its checkpointed part), and every version after with it.
    let t = std::fs::read_to_string(dir.join("rounds.csv")).unwrap();
    let t: String = t.lines().map(|l| format!("{}\n", l.replacen(",200,", ",257,", 1).replacen(",300,", ",357,", 1))).collect();
    std::fs::write(dir.join("rounds.csv"), t).unwrap();
    let e = classify(crate::test_root(), mac, &dir).unwrap_err().to_string();
    assert!(
        e.contains("round 2 moved the version from 100 to 257 (157 updates) but counts 100 updates") && e.contains("refuses such a run directory: delete it"),
        "{e}"
    );
    // Its copy in the report's folder is not a finished run either: the run starts afresh.
    keep_copy(&dir, &mac.dir(&archive));
    std::fs::remove_dir_all(&runs_dir).unwrap();
    assert_eq!(locate(crate::test_root(), mac, &runs_dir, Some(&archive)).unwrap(), (RunState::Fresh, dir));
}

/// A finished MADDPG run whose `baseline_config.toml` is the built-in one with `gamma` set to 0.5.
fn finished_with_gamma_half(spec: &RunSpec, dir: &Path) {
    started(spec, dir, 3);
    std::fs::write(dir.join("summary.json"), summary("maddpg", 3)).unwrap();
    let (_, reference) = macfn_baselines::BaselineConfig::reference_file(macfn_baselines::Family::Mpe, macfn_baselines::Method::Maddpg);
    let text: String = reference.lines().map(|l| if l.starts_with("gamma =") { "gamma = 0.5\n".to_owned() } else { format!("{l}\n") }).collect();
    std::fs::write(dir.join(crate::settings::BASELINE_COPY), text).unwrap();
}

#[test]
fn a_run_made_with_other_settings_is_neither_finished_nor_reused() {
    let tmp = tempfile::tempdir().unwrap();
    let (runs_dir, archive) = (tmp.path().join("runs"), tmp.path().join("results"));
    let mad = &runs()[1];
    let dir = mad.dir(&runs_dir);
    finished_with_gamma_half(mad, &dir);
    let e = classify(crate::test_root(), mad, &dir).unwrap_err().to_string();
    assert!(e.contains("made with other settings: baseline_config.toml differs from baselines/configs/maddpg.toml (built in) (gamma 0.5 there"), "{e}");
    assert!(e.contains("delete the directory"), "{e}");
    // The report's copy of such a run does not count as finished: the run starts fresh.
    keep_copy(&dir, &mad.dir(&archive));
    std::fs::remove_dir_all(&runs_dir).unwrap();
    assert_eq!(locate(crate::test_root(), mad, &runs_dir, Some(&archive)).unwrap(), (RunState::Fresh, dir.clone()));
    // With the settings of today it is finished again.
    let (_, reference) = macfn_baselines::BaselineConfig::reference_file(macfn_baselines::Family::Mpe, macfn_baselines::Method::Maddpg);
    std::fs::write(mad.dir(&archive).join(crate::settings::BASELINE_COPY), reference).unwrap();
    assert!(matches!(locate(crate::test_root(), mad, &runs_dir, Some(&archive)).unwrap().0, RunState::Finished(_)));
}

#[test]
fn a_directory_of_another_method_or_spec_is_refused_not_reused() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = runs();
    let (mac, mad) = (&runs[0], &runs[1]);
    // The MADDPG run's directory holds a trainer that trained MACFN (made by hand, say).
    let dir = mad.dir(tmp.path());
    started(mad, &dir, 2);
    std::fs::write(dir.join(TRAINER_STATE), r#"{"total_updates":5}"#).unwrap();
    let e = classify(crate::test_root(), mad, &dir).unwrap_err().to_string();
    assert!(e.contains("its trainer trained macfn, the run is maddpg") && e.contains("delete the directory"), "{e}");
    std::fs::write(dir.join(TRAINER_STATE), r#"{"method":"comix"}"#).unwrap();
    let e = classify(crate::test_root(), mad, &dir).unwrap_err().to_string();
    assert!(e.contains("its trainer trained comix, the run is maddpg"), "{e}");
    // A finished summary of another method.
    let dir = mac.dir(tmp.path());
    started(mac, &dir, 3);
    std::fs::write(dir.join("summary.json"), summary("facmac", 3)).unwrap();
    let e = classify(crate::test_root(), mac, &dir).unwrap_err().to_string();
    assert!(e.contains("summary.json is of method facmac, the run is macfn"), "{e}");
    // The spec on disk is of another budget: the directory is not run with this one.
    std::fs::remove_file(dir.join("summary.json")).unwrap();
    let mut other = mac.clone();
    other.sets.insert("episodes_per_round".into(), "8".into());
    std::fs::write(dir.join(SPEC_FILE), serde_json::to_string(&SpecFile::from(&other)).unwrap()).unwrap();
    let e = classify(crate::test_root(), mac, &dir).unwrap_err().to_string();
    assert!(e.contains("made for another spec (episodes_per_round \"8\" there, \"4\" now)"), "{e}");
    // A directory that `macfn experiment run` did not make.
    let stray = tmp.path().join("stray");
    std::fs::create_dir_all(&stray).unwrap();
    std::fs::write(stray.join("notes.txt"), "x").unwrap();
    let e = classify(crate::test_root(), mac, &stray).unwrap_err().to_string();
    assert!(e.contains("has no experiment.json"), "{e}");
}

#[test]
fn rounds_without_a_checkpoint_or_beyond_the_spec_cannot_resume() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = &runs()[0];
    let dir = spec.dir(tmp.path());
    started(spec, &dir, 2);
    std::fs::remove_file(dir.join(CHECKPOINT)).unwrap();
    let e = classify(crate::test_root(), spec, &dir).unwrap_err().to_string();
    assert!(e.contains("rounds.csv has 2 rounds but there is no checkpoint.safetensors"), "{e}");
    started(spec, &dir, 5);
    let e = classify(crate::test_root(), spec, &dir).unwrap_err().to_string();
    assert!(e.contains("rounds.csv has 5 rounds, more than the spec's 3"), "{e}");
    // A summary that stops short of the spec's rounds is not a finished run of it.
    started(spec, &dir, 2);
    std::fs::write(dir.join("summary.json"), summary("macfn", 2)).unwrap();
    let e = classify(crate::test_root(), spec, &dir).unwrap_err().to_string();
    assert!(e.contains("up to round 2") && e.contains("3 rounds"), "{e}");
}

#[test]
fn a_row_cut_short_by_a_crash_is_not_a_round() {
    let tmp = tempfile::tempdir().unwrap();
    write_rounds(tmp.path(), 2);
    assert_eq!(rounds_done(tmp.path()).unwrap(), 2);
    let mut t = std::fs::read_to_string(tmp.path().join("rounds.csv")).unwrap();
    t.push_str("3,3,12,144");
    std::fs::write(tmp.path().join("rounds.csv"), t).unwrap();
    assert_eq!(rounds_done(tmp.path()).unwrap(), 2);
    assert_eq!(rounds_done(&tmp.path().join("none")).unwrap(), 0);
}

#[test]
fn launch_arguments_carry_dir_domain_namespace_and_the_rounds_still_to_run() {
    let spec = &runs()[1];
    let dir = Path::new("runs/t/robot-navigation-sparse-n2/maddpg/seed0");
    let args = launch_args(spec, dir, 0, 61, true);
    let text = args.join(" ");
    assert!(
        text.starts_with(
            "launch launch/demo.toml --run-dir runs/t/robot-navigation-sparse-n2/maddpg/seed0 --domain-id 61 \
             --namespace /exp_t/robot_navigation_sparse_n2/maddpg/seed0 "
        ),
        "{text}"
    );
    for s in ["--set agents=2", "--set episodes_per_round=4", "--set method=maddpg", "--set rounds=3", "--set seed=0", "--set task=robot-navigation-sparse"] {
        assert!(text.contains(s), "{s}: {text}");
    }
    // Resumed after 2 of 3 rounds: the trainer's --rounds counts the rounds of that call.
    let text = launch_args(spec, dir, 2, 61, true).join(" ");
    assert!(text.contains("--set rounds=1") && !text.contains("rounds=3"), "{text}");
    assert!(!launch_args(spec, dir, 0, 61, false).join(" ").contains("method="));
}

#[test]
fn attempts_accumulate() {
    let tmp = tempfile::tempdir().unwrap();
    assert!(attempts(tmp.path()).unwrap().is_empty());
    let a = Attempt { started: 1, wall_s: 2.5, rounds_before: 0, rounds_after: 1, exit: Some(130), domain: 60, commit: None, clean: None };
    record_attempt(tmp.path(), a.clone()).unwrap();
    record_attempt(tmp.path(), Attempt { wall_s: 4.0, rounds_before: 1, rounds_after: 3, exit: Some(0), ..a.clone() }).unwrap();
    let all = attempts(tmp.path()).unwrap();
    assert_eq!(all.len(), 2);
    assert_eq!(all[0], a);
    assert_eq!(all.iter().map(|a| a.wall_s).sum::<f64>(), 6.5);
}

/// Each attempt names the code it ran: this checkout's commit (and whether its tracked files
/// were changed); a directory outside any checkout gives none; older attempt files still read.
#[test]
fn attempts_record_the_code_version() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let (commit, clean) = source_version(root);
    let commit = commit.expect("the repository is a git checkout");
    assert_eq!(commit.len(), 40, "{commit}");
    assert!(clean.is_some());
    let tmp = tempfile::tempdir().unwrap();
    assert_eq!(source_version(tmp.path()), (None, None));
    let a = Attempt { started: 1, wall_s: 1.0, rounds_before: 0, rounds_after: 1, exit: Some(0), domain: 60, commit: Some(commit.clone()), clean: Some(false) };
    assert_eq!(a.version(), format!("{}+changes", &commit[..12]));
    assert_eq!(Attempt { clean: Some(true), ..a.clone() }.version(), commit[..12]);
    let old: Vec<Attempt> = serde_json::from_str(r#"[{"started": 1, "wall_s": 2.0, "rounds_before": 0, "rounds_after": 1, "exit": 0, "domain": 60}]"#).unwrap();
    assert_eq!(old[0].version(), "unknown");
}

/// A stand-in `macfn` in `tmp` (a shell script that writes what the trainer would, after
/// `pause`, a `sleep` argument): each call appends "DOMAIN METHOD" to `tmp/calls.txt`; the
/// method `comix` exits 3 before its first round.
fn fake_macfn(tmp: &Path, pause: &str) -> Launcher {
    let fake = tmp.join("macfn");
    // Args: launch FILE --run-dir DIR --domain-id D --namespace NS --set k=v ...
    let script = format!(
        r#"#!/bin/sh
dir="$4"; domain="$6"; method=""
for a in "$@"; do case "$a" in method=*) method="${{a#method=}}";; esac; done
echo "$domain $method" >> "{log}"
if [ "$method" = "comix" ]; then exit 3; fi
sleep {pause}
printf '%s' '{header}' > "$dir/rounds.csv"
for r in 1 2 3; do echo "$r,$((r * 100)),4,48,0.1,0.5,1,100,1,1,1,0,100,1,1,1,1,1000,48" >> "$dir/rounds.csv"; done
echo '{summary}' | sed "s/METHOD/$method/" > "$dir/summary.json"
"#,
        log = tmp.join("calls.txt").display(),
        header = HEADER.trim_end().to_owned() + "\n",
        summary = summary("METHOD", 3).replace('\n', " "),
    );
    std::fs::write(&fake, script).unwrap();
    std::fs::set_permissions(&fake, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    Launcher { macfn: fake, root: crate::test_root().to_owned(), env: Vec::new() }
}

/// The grid loop over a stand-in `macfn`: every run launched once, in its own domain, then
/// skipped; a launch failing before its first round is tried once more, then reported, and
/// the next run still starts.
#[test]
fn run_grid_launches_each_run_once_and_skips_finished_ones() {
    let tmp = tempfile::tempdir().unwrap();
    let launcher = fake_macfn(tmp.path(), "0");
    let runs_dir = tmp.path().join("runs");
    let mut runs = runs();
    let mut comix = runs[1].clone();
    comix.method = "comix".into();
    comix.id = comix.id.replace("maddpg", "comix");
    comix.sets.insert("method".into(), "comix".into());
    comix.domain = 62;
    runs.push(comix);
    let opts = GridRun { runs_dir: runs_dir.clone(), domain: None, progress: false, archive: None };
    let stop = AtomicBool::new(false);
    let out = run_grid(&launcher, &runs, &opts, &stop).unwrap();
    assert_eq!(out.finished, vec![runs[0].id.clone(), runs[1].id.clone()]);
    assert_eq!(out.failed.len(), 1);
    assert!(out.failed[0].1.contains("exited with exit status: 3"), "{:?}", out.failed);
    // The failing launch made no round: it was tried once more at once.
    assert_eq!(std::fs::read_to_string(tmp.path().join("calls.txt")).unwrap(), "60 macfn\n61 maddpg\n62 comix\n62 comix\n");
    assert_eq!(attempts(&runs[2].dir(&runs_dir)).unwrap().len(), 2);
    for r in &runs[..2] {
        let a = attempts(&r.dir(&runs_dir)).unwrap();
        assert_eq!((a.len(), a[0].rounds_after, a[0].exit, a[0].domain), (1, 3, Some(0), r.domain));
    }
    // Again: the finished runs are skipped, the failed one is tried again.
    let out = run_grid(&launcher, &runs, &opts, &stop).unwrap();
    assert_eq!(out.skipped, vec![runs[0].id.clone(), runs[1].id.clone()]);
    assert!(out.finished.is_empty());
    assert_eq!(std::fs::read_to_string(tmp.path().join("calls.txt")).unwrap().lines().count(), 6);
    // Pinned to one domain (`--domain-id`), every launch gets it.
    let pinned = GridRun { domain: Some(7), ..opts.clone() };
    run_grid(&launcher, &runs, &pinned, &stop).unwrap();
    assert!(std::fs::read_to_string(tmp.path().join("calls.txt")).unwrap().ends_with("7 comix\n"));
    // The run directories gone, the report's copies of the finished runs keep them from running again.
    let archive = tmp.path().join("results");
    for r in &runs[..2] {
        keep_copy(&r.dir(&runs_dir), &r.dir(&archive));
    }
    std::fs::remove_dir_all(&runs_dir).unwrap();
    let calls = || std::fs::read_to_string(tmp.path().join("calls.txt")).unwrap().lines().count();
    let before = calls();
    let out = run_grid(&launcher, &runs[..2], &GridRun { archive: Some(archive), ..opts.clone() }, &stop).unwrap();
    assert_eq!((out.skipped, calls()), (vec![runs[0].id.clone(), runs[1].id.clone()], before));
    let out = run_grid(&launcher, &runs[..2], &opts, &stop).unwrap();
    assert_eq!((out.finished.len(), calls()), (2, before + 2), "without the copies they run again");
}

/// Two runners over the same runs at once launch each run once: the one that finds a run's
/// lock held, or the run finished by the other, skips it and says why.
#[test]
fn two_runners_never_launch_the_same_run() {
    let tmp = tempfile::tempdir().unwrap();
    // Long enough that the second runner reaches a run while the first is launching it.
    let launcher = fake_macfn(tmp.path(), "0.5");
    let runs_dir = tmp.path().join("runs");
    let runs = runs();
    let opts = GridRun { runs_dir: runs_dir.clone(), domain: None, progress: false, archive: None };
    let stop = AtomicBool::new(false);
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(|| run_grid(&launcher, &runs, &opts, &stop).unwrap());
        let b = s.spawn(|| run_grid(&launcher, &runs, &opts, &stop).unwrap());
        (a.join().unwrap(), b.join().unwrap())
    });
    let calls = std::fs::read_to_string(tmp.path().join("calls.txt")).unwrap();
    assert_eq!(calls.lines().count(), runs.len(), "each run launched once: {calls}");
    let mut finished: Vec<String> = a.finished.iter().chain(&b.finished).cloned().collect();
    finished.sort();
    let mut ids: Vec<String> = runs.iter().map(|r| r.id.clone()).collect();
    ids.sort();
    assert_eq!(finished, ids);
    assert_eq!(a.skipped.len() + b.skipped.len(), runs.len());
    for r in &runs {
        assert_eq!(attempts(&r.dir(&runs_dir)).unwrap().len(), 1, "{}", r.id);
    }

    // A held lock names its holder; a run found finished once the lock is held is not launched.
    let dir = runs[0].dir(&tmp.path().join("other"));
    std::fs::create_dir_all(&dir).unwrap();
    let held = lock_run(&dir).unwrap().unwrap();
    assert_eq!(classify(&launcher.root, &runs[0], &dir).unwrap(), RunState::Fresh, "a lock file alone is a fresh run");
    let Outcome::Skipped(why) = launcher.run(&runs[0], &dir, 60, &stop, |_| ()).unwrap() else { panic!("launched a locked run") };
    assert!(why.contains(&format!("process {}", std::process::id())), "{why}");
    drop(held);
    let Outcome::Skipped(why) = launcher.run(&runs[0], &runs[0].dir(&runs_dir), 60, &stop, |_| ()).unwrap() else { panic!("launched a finished run") };
    assert!(why.contains("finished it meanwhile"), "{why}");
    assert_eq!(std::fs::read_to_string(tmp.path().join("calls.txt")).unwrap().lines().count(), runs.len());
}
