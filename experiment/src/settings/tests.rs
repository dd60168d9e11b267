use std::path::Path;

use super::*;
use crate::{grid::Grid, test_root};

const GRID: &str = r#"
name = "t"
methods = ["macfn", "iddpg"]
seeds = [3]
domains = { base = 60, count = 4 }
budget = { rounds = 3, episodes_per_round = 4 }
[[task]]
task = "predator-prey-sparse"
launch = "launch/predator-prey-sparse.toml"
agents = [3]
[[task]]
task = "reacher-2x1-sparse"
launch = "launch/reacher-2x1-sparse.toml"
agents = [2]
"#;

/// macfn and iddpg on predator-prey-sparse, then on reacher-2x1-sparse.
fn runs() -> Vec<RunSpec> {
    Grid::parse(Path::new("t.toml"), GRID).unwrap().expand()
}

#[test]
fn the_settings_are_those_the_launch_file_gives_the_trainer() {
    let runs = runs();
    let flows = settings(test_root(), &runs[0]).unwrap().unwrap();
    assert_eq!((flows.source.as_str(), flows.copy), ("launch/train/proportional.toml", FLOWS_COPY));
    assert_eq!(flows.value["seed"], 3, "the run's --seed");
    let text = std::fs::read_to_string(test_root().join("launch/train/proportional.toml")).unwrap();
    let file: TrainConfig = toml::from_str(&text).unwrap();
    assert_eq!(flows.value["objective"], serde_json::to_value(file.objective).unwrap());
    let mpe = settings(test_root(), &runs[1]).unwrap().unwrap();
    assert_eq!((mpe.source.as_str(), mpe.copy), ("baselines/configs/iddpg.toml (built in)", BASELINE_COPY));
    assert_eq!(mpe.value["method"], "iddpg");
    let mamujoco = settings(test_root(), &runs[3]).unwrap().unwrap();
    assert_eq!(mamujoco.source, "baselines/configs/mamujoco/iddpg.toml (built in)", "the launch file's baseline_family");
    let (_, reference) = BaselineConfig::reference_file(Family::Mamujoco, Method::Iddpg);
    assert_eq!(mamujoco.value, toml_value(reference).unwrap());
}

#[test]
fn a_run_made_with_other_settings_is_told_which_values_differ() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = runs();
    let (flows, iddpg) = (&runs[0], &runs[1]);
    let dir = tmp.path();
    assert_eq!(changed(test_root(), iddpg, dir).unwrap(), None, "no copy yet: a run whose trainer has not started");

    // A baseline's copy is its config file as written: the same values, whatever the comments.
    let (_, reference) = BaselineConfig::reference_file(Family::Mpe, Method::Iddpg);
    std::fs::write(dir.join(BASELINE_COPY), reference).unwrap();
    assert_eq!(changed(test_root(), iddpg, dir).unwrap(), None);
    let recited = reference.replace("# oxwhirl/facmac src/config/algs/iddpg_pp.yaml `gamma", "# another citation of `gamma");
    assert_ne!(recited, reference);
    std::fs::write(dir.join(BASELINE_COPY), recited).unwrap();
    assert_eq!(changed(test_root(), iddpg, dir).unwrap(), None, "a comment is not a setting");
    let gamma = toml_value(reference).unwrap()["gamma"].clone();
    let other: String = reference.lines().map(|l| if l.starts_with("gamma =") { "gamma = 0.5\n".to_owned() } else { format!("{l}\n") }).collect();
    std::fs::write(dir.join(BASELINE_COPY), other).unwrap();
    let why = changed(test_root(), iddpg, dir).unwrap().expect("gamma changed");
    assert_eq!(why, format!("baseline_config.toml differs from baselines/configs/iddpg.toml (built in) (gamma 0.5 there, {gamma} now)"));
    std::fs::write(dir.join(BASELINE_COPY), "gamma = [").unwrap();
    assert!(changed(test_root(), iddpg, dir).unwrap_err().to_string().contains("not a baseline config"));

    // The flows' copy is the parsed config, as the trainer writes it, with the run's seed.
    let text = std::fs::read_to_string(test_root().join("launch/train/proportional.toml")).unwrap();
    let mut cfg: TrainConfig = toml::from_str(&text).unwrap();
    cfg.seed = flows.seed;
    std::fs::write(dir.join(FLOWS_COPY), serde_json::to_string_pretty(&cfg).unwrap()).unwrap();
    assert_eq!(changed(test_root(), flows, dir).unwrap(), None);
    // A copy written before a setting existed (here the reward temperature) reads as its default.
    let mut older: Value = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
    older.as_object_mut().unwrap().remove("reward_temperature").expect("the field exists");
    std::fs::write(dir.join(FLOWS_COPY), older.to_string()).unwrap();
    assert_eq!(changed(test_root(), flows, dir).unwrap(), None);
    cfg.seed = 7;
    cfg.hidden = vec![8];
    std::fs::write(dir.join(FLOWS_COPY), serde_json::to_string_pretty(&cfg).unwrap()).unwrap();
    let why = changed(test_root(), flows, dir).unwrap().expect("hidden and seed changed");
    assert!(why.starts_with("train_config.json differs from launch/train/proportional.toml ("), "{why}");
    assert!(why.contains("hidden [8] there, [") && why.contains("seed 7 there, 3 now"), "{why}");
}
