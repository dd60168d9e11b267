use std::path::Path;

use super::*;

const GRID: &str = r#"
name = "t"
methods = ["macfn", "iddpg"]
seeds = [0, 1]
domains = { base = 60, count = 3 }
budget = { rounds = 2, episodes_per_round = 8 }
[[task]]
task = "robot-navigation-sparse"
launch = "launch/demo.toml"
agents = [2]
[[task]]
task = "food-collection-sparse"
launch = "launch/food-collection-sparse.toml"
agents = [3, 4]
set = { first_round_episodes = 64, rounds = 3 }
"#;

fn parse(text: &str) -> Result<Grid> {
    Grid::parse(Path::new("experiments/t.toml"), text)
}

/// The error of `text`, which must name the file.
fn err(text: &str) -> String {
    let e = parse(text).unwrap_err().to_string();
    assert!(e.starts_with("experiments/t.toml: "), "the error names the file: {e}");
    e
}

#[test]
fn a_good_grid_expands_tasks_then_agents_then_methods_then_seeds() {
    let g = parse(GRID).unwrap();
    let runs = g.expand();
    // 1 x 2 methods x 2 seeds + 2 N x 2 x 2 = 4 + 8.
    assert_eq!(runs.len(), 12);
    let ids: Vec<&str> = runs.iter().map(|r| r.id.as_str()).collect();
    assert_eq!(
        &ids[..5],
        [
            "t/robot-navigation-sparse-n2/macfn/seed0",
            "t/robot-navigation-sparse-n2/macfn/seed1",
            "t/robot-navigation-sparse-n2/iddpg/seed0",
            "t/robot-navigation-sparse-n2/iddpg/seed1",
            "t/food-collection-sparse-n3/macfn/seed0",
        ]
    );
    assert_eq!(ids[11], "t/food-collection-sparse-n4/iddpg/seed1");
    for (k, r) in runs.iter().enumerate() {
        assert_eq!(r.index, k);
        // Run k: base + k % count.
        assert_eq!(r.domain, 60 + (k % 3) as u16);
    }
    let r = &runs[6];
    assert_eq!((r.task.as_str(), r.agents, r.method.as_str(), r.seed), ("food-collection-sparse", 3, "iddpg", 0));
    assert_eq!(r.namespace, "/exp_t/food_collection_sparse_n3/iddpg/seed0");
    // The budget, the task's sets over it, and the grid's own variables.
    assert_eq!(r.sets["episodes_per_round"], "8");
    assert_eq!(r.sets["first_round_episodes"], "64");
    assert_eq!(r.sets["rounds"], "3");
    assert_eq!(r.rounds, 3);
    assert_eq!(
        (r.sets["task"].as_str(), r.sets["agents"].as_str(), r.sets["seed"].as_str(), r.sets["method"].as_str()),
        ("food-collection-sparse", "3", "0", "iddpg")
    );
    assert_eq!(runs[0].rounds, 2);
    assert!(!runs[0].sets.contains_key("first_round_episodes"));
    assert_eq!(r.dir(Path::new("runs")), Path::new("runs/t/food-collection-sparse-n3/iddpg/seed0"));
}

#[test]
fn ids_namespaces_and_domains_of_one_block_are_distinct() {
    let g = parse(GRID).unwrap();
    let runs = g.expand_with(70, 20);
    let ids: BTreeSet<&str> = runs.iter().map(|r| r.id.as_str()).collect();
    let ns: BTreeSet<&str> = runs.iter().map(|r| r.namespace.as_str()).collect();
    let domains: BTreeSet<u16> = runs.iter().map(|r| r.domain).collect();
    assert_eq!((ids.len(), ns.len(), domains.len()), (12, 12, 12), "a block as large as the grid: every run its own domain");
    assert_eq!(domains.first().copied(), Some(70));
    for r in &runs {
        macfn_check_namespace(&r.namespace);
    }
}

/// The namespace rule of `macfn_msgs::contract::parse_namespace`: '/'-separated segments of
/// letters, digits and '_', none starting with a digit.
fn macfn_check_namespace(ns: &str) {
    let rest = ns.strip_prefix('/').unwrap();
    for seg in rest.split('/') {
        assert!(!seg.is_empty() && !seg.starts_with(|c: char| c.is_ascii_digit()), "{ns}");
        assert!(seg.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'), "{ns}");
    }
}

#[test]
fn unknown_keys_methods_tasks_and_repeats_are_refused_naming_file_and_key() {
    let e = err(&GRID.replace("seeds = [0, 1]", "seeds = [0, 1]\nseed = 3"));
    assert!(e.contains("unknown field `seed`"), "{e}");
    let e = err(&GRID.replace("agents = [2]", "agents = [2]\nepisodes = 3"));
    assert!(e.contains("unknown field `episodes`"), "{e}");
    let e = err(&GRID.replace("\"iddpg\"]", "\"qmix\"]"));
    assert!(e.contains("methods: unknown method \"qmix\"") && e.contains("facmac"), "{e}");
    let e = err(&GRID.replace("\"iddpg\"]", "\"macfn\"]"));
    assert!(e.contains("methods lists \"macfn\" twice"), "{e}");
    let e = err(&GRID.replace("seeds = [0, 1]", "seeds = [1, 1]"));
    assert!(e.contains("seeds lists 1 twice"), "{e}");
    let e = err(&GRID.replace("seeds = [0, 1]", "seeds = []"));
    assert!(e.contains("seeds is empty"), "{e}");
    let e = err(&GRID.replace("task = \"food-collection-sparse\"", "task = \"robot-navigation-sparse\""));
    assert!(e.contains("task[1] (robot-navigation-sparse): the task is listed twice"), "{e}");
    let e = err(&GRID.replace("task = \"food-collection-sparse\"", "task = \"food collection\""));
    assert!(e.contains("task[1].task: \"food collection\" is not a task name"), "{e}");
    let e = err(&GRID.replace("agents = [3, 4]", "agents = [3, 0]"));
    assert!(e.contains("task[1] (food-collection-sparse).agents: 0 agents"), "{e}");
    let e = err(&GRID.replace("agents = [3, 4]", "agents = [3, 3]"));
    assert!(e.contains(".agents lists 3 twice"), "{e}");
}

#[test]
fn budgets_domains_and_names_are_checked() {
    let e = err(&GRID.replace("budget = { rounds = 2, episodes_per_round = 8 }", "budget = { episodes_per_round = 8 }"));
    assert!(e.contains("task[0] (robot-navigation-sparse): no rounds in budget or set"), "{e}");
    let e = err(&GRID.replace("rounds = 2,", "rounds = 0,"));
    assert!(e.contains("rounds = \"0\" is not a positive integer"), "{e}");
    let e = err(&GRID.replace("rounds = 2,", "rounds = 2, seed = 4,"));
    assert!(e.contains("budget.seed: seed is set by the grid"), "{e}");
    let e = err(&GRID.replace("first_round_episodes = 64", "method = \"maddpg\""));
    assert!(e.contains("set.method: method is set by the grid"), "{e}");
    let e = err(&GRID.replace("rounds = 2,", "rounds = 2, x = [1],"));
    assert!(e.contains("budget.x: a launch --set value is a string, number or boolean, not array"), "{e}");
    let e = err(&GRID.replace("count = 3", "count = 0"));
    assert!(e.contains("domains.count is 0"), "{e}");
    let e = err(&GRID.replace("base = 60, count = 3", "base = 100, count = 3"));
    assert!(e.contains("reaches domain 102, outside the ROS domains 0..=101"), "{e}");
    let e = err(&GRID.replace("name = \"t\"", "name = \"my grid\""));
    assert!(e.contains("name = \"my grid\": use a letter"), "{e}");
    let e = err("name = \"t\"\n");
    assert!(e.contains("not a valid grid file"), "{e}");
}

fn root() -> &'static Path {
    crate::test_root()
}

#[test]
fn every_preset_parses_and_matches_its_launch_files() {
    for name in ["small", "agents", "paper", "credibility"] {
        let path = root().join(format!("experiments/{name}.toml"));
        let g = Grid::load(&path).unwrap_or_else(|e| panic!("{e}"));
        g.check_launch_files(root()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(g.methods, method_names(), "{name}: every method");
        for r in g.expand() {
            assert!(takes_method(root(), &r).unwrap(), "{}: {} takes {{method}}", r.id, r.launch.display());
        }
    }
}

/// agents.toml shares small's run directories: a run both grids have must be the same run.
#[test]
fn the_presets_that_share_run_directories_agree_on_the_shared_runs() {
    let small = Grid::load(&root().join("experiments/small.toml")).unwrap();
    let agents = Grid::load(&root().join("experiments/agents.toml")).unwrap();
    assert_eq!(small.runs, agents.runs);
    let a: BTreeMap<String, RunSpec> = agents.expand().into_iter().map(|r| (r.id.clone(), r)).collect();
    let mut shared = 0;
    for r in small.expand() {
        if let Some(o) = a.get(&r.id) {
            assert_eq!((&o.sets, &o.launch, &o.namespace, o.rounds), (&r.sets, &r.launch, &r.namespace, r.rounds), "{}", r.id);
            shared += 1;
        }
    }
    // food collection and predator-prey at N = 3, 6 methods x 3 seeds each.
    assert_eq!(shared, 2 * 6 * 3);
}

#[test]
fn a_set_the_launch_file_lacks_is_refused() {
    let text = GRID.replace("first_round_episodes = 64, rounds = 3", "first_round_episodes = 64, rounds = 3, sharpness = 2");
    let g = parse(&text).unwrap();
    let e = g.check_launch_files(root()).unwrap_err().to_string();
    assert!(e.contains("task food-collection-sparse: launch/food-collection-sparse.toml has no {sharpness} placeholder"), "{e}");
    let text = GRID.replace("launch/demo.toml", "launch/nope.toml");
    let e = parse(&text).unwrap().check_launch_files(root()).unwrap_err().to_string();
    assert!(e.contains("launch/nope.toml"), "{e}");
    // The launch file says which task it runs.
    let text = GRID.replace("launch/demo.toml", "launch/predator-prey-sparse.toml");
    let e = parse(&text).unwrap().check_launch_files(root()).unwrap_err().to_string();
    assert!(e.contains("is the launch file of task Some(\"predator-prey-sparse\") ([run.vars] task), not of robot-navigation-sparse"), "{e}");
}

#[test]
fn placeholders_are_read_from_commands_and_the_run_directory() {
    let p = launch_placeholders(&root().join("launch/demo.toml")).unwrap();
    for k in ["task", "agents", "seed", "method", "rounds", "episodes_per_round", "updates_per_round", "eval_episodes", "train_config", "run_dir", "i"] {
        assert!(p.contains(k), "{k}: {p:?}");
    }
}
