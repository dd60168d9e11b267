//! Algorithm 1 without ROS: the stack's own round loop (`macfn_trainer::rounds::run_rounds`)
//! over the in-process world ([`crate::world`]) of a [`Sim`], for MACFN or any baseline, as
//! `macfn launch` runs it over ROS ([`train`]); test episodes of policy files in a fresh world
//! ([`evaluate`]); and the measures of reward-proportional sampling (sampled return against the
//! target sampler's, terminal-position TV to the target against the uniform policy's), on
//! episodes acted on directly ([`episode`]). For tuning runs and learning checks.

use std::path::Path;

use macfn_agent::AgentPolicy;
use macfn_baselines::BaselineConfig;
use macfn_flow::{policy::ActScratch, Inflow, Mode, Objective};
use macfn_msgs::{
    contract::Contract,
    payload::{ActMode, Arena},
    Task,
};
use macfn_trainer::{
    methods::Settings,
    metrics::RoundRow,
    rounds::{self, run_rounds, LoopConfig, Progress, Summary},
    terminal::Histogram,
    trainer::UNTRAINED,
    RoundLearner, TrainConfig,
};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::sim::{rollout, uniform, Rollout, Sim};
use crate::world::{AgentOptions, SimWorld};

/// Sets the [`TrainConfig`] key `key` of the tuning examples' `key=value` arguments (`hidden`,
/// `inv_hidden` as `64x64`, `lr`, `inv_lr`, `batch`, `k_hat`, `eps`, `pretrain`, `replay`,
/// `seed`, `observed` 0/1, `objective` fm | tb, `inflow` parents | edge, `beta` the reward
/// temperature). `Ok(false)`:
/// not a training key (the caller's own); `Err`: a training key with a value it cannot take.
pub fn set_train_key(cfg: &mut TrainConfig, key: &str, v: &str) -> std::result::Result<bool, String> {
    fn num<T: std::str::FromStr>(key: &str, v: &str) -> std::result::Result<T, String> {
        v.parse().map_err(|_| format!("bad value {v:?} for {key}"))
    }
    let widths = |v: &str| v.split('x').map(|w| num(key, w)).collect::<std::result::Result<Vec<usize>, _>>();
    match key {
        "hidden" => cfg.hidden = widths(v)?,
        "inv_hidden" => cfg.inverse_hidden = widths(v)?,
        "lr" => cfg.lr = num(key, v)?,
        "inv_lr" => cfg.inverse_lr = num(key, v)?,
        "batch" => cfg.batch_episodes = num(key, v)?,
        "k_hat" => cfg.k_hat = num(key, v)?,
        "eps" => cfg.eps = num(key, v)?,
        "pretrain" => cfg.inverse_pretrain_updates = num(key, v)?,
        "replay" => cfg.replay_episodes = num(key, v)?,
        "seed" => cfg.seed = num(key, v)?,
        "beta" => cfg.reward_temperature = num(key, v)?,
        "observed" => cfg.include_observed = v != "0",
        "objective" => {
            cfg.objective = match v {
                "fm" => Objective::FlowMatching,
                "tb" => Objective::TrajectoryBalance,
                _ => return Err(format!("objective is fm or tb, got {v}")),
            }
        }
        "inflow" => {
            cfg.inflow = match v {
                "parents" => Inflow::InverseParents,
                "edge" => Inflow::ObservedEdge,
                _ => return Err(format!("inflow is parents or edge, got {v}")),
            }
        }
        _ => return Ok(false),
    }
    Ok(true)
}

/// Budget of an offline run (the launch files' loop settings).
#[derive(Debug, Clone)]
pub struct Budget {
    pub rounds: usize,
    /// Episodes collected per round.
    pub episodes: usize,
    /// Episodes of the first round (uniform actions); `None`: `episodes`.
    pub first: Option<usize>,
    /// Updates per round.
    pub updates: usize,
    /// Greedy test episodes per evaluation (before training and after every round).
    pub eval: usize,
    /// Candidates per decision (the agents' K).
    pub k: usize,
}

/// What learns: a method with its settings, and the run's seed (the world's, as the bridge's
/// `--seed`, and the learner's; it overrides the flows' config seed).
#[derive(Debug, Clone)]
pub struct Learn {
    pub settings: Settings,
    pub seed: u64,
}

impl Learn {
    /// MACFN with the flows' settings `cfg`, its seed the run's.
    pub fn macfn(cfg: TrainConfig) -> Self {
        Self { seed: cfg.seed, settings: Settings::Macfn(cfg) }
    }

    /// A baseline with its settings.
    pub fn baseline(config: BaselineConfig, seed: u64) -> Self {
        let text = toml::to_string(&config).unwrap_or_default();
        Self { settings: Settings::Baseline { config, text }, seed }
    }

    /// The run's seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The learner in `dir` for `task` (resumed when `dir` holds a checkpoint), with the
    /// twin's parent oracle where it has one.
    pub fn open(&self, task: Task, dir: &Path) -> macfn_trainer::Result<(Box<dyn RoundLearner>, bool)> {
        let oracle = crate::registry::parent_oracle(&task);
        let settings = match &self.settings {
            Settings::Macfn(cfg) => Settings::Macfn(TrainConfig { seed: self.seed, ..cfg.clone() }),
            other => other.clone(),
        };
        let (mut learner, resumed) = settings.open(task, self.seed, dir)?;
        if let Some(o) = oracle {
            learner.set_parent_oracle(o);
        }
        Ok((learner, resumed))
    }
}

/// The outcome of an offline run.
pub struct Outcome {
    /// The run's `summary.json`.
    pub summary: Summary,
    /// The run's `rounds.csv`.
    pub rounds: Vec<RoundRow>,
    /// The untrained networks' greedy returns on the same test episodes as the loop's.
    pub untrained_greedy: Vec<f64>,
    /// The final policies.
    pub policies: Vec<AgentPolicy>,
}

/// Mean of `v` (NaN when empty).
pub fn mean(v: &[f32]) -> f32 {
    if v.is_empty() {
        f32::NAN
    } else {
        v.iter().sum::<f32>() / v.len() as f32
    }
}

/// One episode of `sim` with `policies` (None: uniform actions), acted on directly, without
/// agents or a recording: for the many thousands of episodes of a measure.
pub fn episode(sim: &mut dyn Sim, policies: Option<&[AgentPolicy]>, k: usize, mode: Mode, rng: &mut ChaCha8Rng) -> Rollout {
    let info = sim.info();
    let mut scratch = ActScratch::default();
    rollout(sim, rng, |i, o, rng| match policies {
        Some(p) => p[i].act(o, k, mode, rng, &mut scratch).expect("the policy fits the task it was trained on"),
        None => uniform(&info, i, rng),
    })
}

/// Returns of `n` such episodes.
pub fn returns(sim: &mut dyn Sim, policies: Option<&[AgentPolicy]>, k: usize, mode: Mode, n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| episode(sim, policies, k, mode, rng).ret).collect()
}

/// The policy files `agent_<i>.safetensors` of `folder`, in agent order.
pub fn read_policies(folder: &Path) -> Result<Vec<Vec<u8>>> {
    let mut files = Vec::new();
    loop {
        let path = folder.join(format!("agent_{}.safetensors", files.len()));
        if !path.exists() {
            return Ok(files);
        }
        files.push(std::fs::read(&path).map_err(|source| Error::Io { path, source })?);
    }
}

/// Greedy or flow-sampled test episodes of `policies` (policy files, one per agent) in a fresh
/// world of `sim` with the bridge's `seed`, recorded into `bags`: their returns.
pub fn evaluate(sim: &dyn Sim, seed: u64, k: usize, policies: &[Vec<u8>], episodes: usize, mode: ActMode, bags: &Path) -> Result<Vec<f64>> {
    let mut world = SimWorld::new(sim.boxed(), seed, AgentOptions { k, ..AgentOptions::default() }, &Contract::default(), bags)?;
    world.start_with(policies)?;
    let returns = world.run(episodes, mode)?.returns;
    world.finish()?;
    Ok(returns)
}

/// Runs Algorithm 1 (`macfn_trainer::rounds::run_rounds`) on `sim` in the in-process world, in
/// run directory `dir` (its bags under `dir/bags`), as `macfn launch` runs it over ROS; then
/// measures the untrained networks on the same test episodes. `on_round` sees every round's row.
pub fn train(sim: &dyn Sim, learn: &Learn, budget: &Budget, dir: &Path, on_round: impl FnMut(&RoundRow)) -> Result<Outcome> {
    struct Rounds<F>(F);
    impl<F: FnMut(&RoundRow)> Progress for Rounds<F> {
        fn round_done(&mut self, row: &RoundRow) {
            (self.0)(row)
        }
    }
    let seed = learn.seed();
    let contract = Contract::default();
    let mut world = SimWorld::new(sim.boxed(), seed, AgentOptions { k: budget.k, ..AgentOptions::default() }, &contract, &dir.join("bags"))?;
    let (mut learner, resumed) = learn.open(world.task().clone(), dir)?;
    let config = LoopConfig {
        rounds: budget.rounds,
        episodes_per_round: budget.episodes,
        first_round_episodes: budget.first,
        updates_per_round: Some(budget.updates),
        eval_episodes: budget.eval,
        eval_every: 1,
        distinct_threshold: None,
        valid_return: None,
        contract,
    };
    let summary = match run_rounds(learner.as_mut(), resumed, &config, &mut world, &mut Rounds(on_round))? {
        rounds::Outcome::Finished(s) => *s,
        rounds::Outcome::Interrupted { version } => return Err(Error::Interrupted { version }),
    };
    world.finish()?;
    let rows = macfn_trainer::metrics::read_rows(&dir.join("rounds.csv"))?;
    let untrained = read_policies(&dir.join(UNTRAINED))?;
    let untrained_greedy = evaluate(sim, seed, budget.k, &untrained, budget.eval, ActMode::Greedy, &dir.join("untrained_bags"))?;
    let policies = read_policies(&dir.join("weights"))?.iter().map(|b| AgentPolicy::from_bytes(b)).collect::<std::result::Result<_, _>>()?;
    Ok(Outcome { summary, rounds: rows, untrained_greedy, policies })
}

/// How close sampling is to proportional to reward, on a task with an arena whose reward is a
/// sparse function of the terminal positions (`proportional_target`): the target is uniform
/// action sequences weighted by R (the measure of `macfn eval` and of the observed-edge inflows).
#[derive(Debug, Clone)]
pub struct Proportionality {
    /// Mean return of the sampled episodes.
    pub sampled: f64,
    /// Mean return of a reward-proportional sampler (E_target[R] = E_u[R^2] / E_u[R]).
    pub target: f64,
    /// Mean return of the uniform policy.
    pub uniform: f64,
    /// TV between the sampled terminal positions (all agents pooled) and the target's.
    pub tv: f64,
    /// TV between the uniform policy's terminal positions and the target's.
    pub uniform_tv: f64,
    /// The normalised grids: target, sampled, uniform policy.
    pub grids: [Histogram; 3],
}

impl Proportionality {
    /// A picture of the three grids side by side (`macfn eval`'s `terminal.png` layout).
    pub fn picture(&self, path: &Path, title: &str) -> macfn_trainer::Result<()> {
        use macfn_trainer::plot::{heatmaps, Grid};
        let [t, s, u] = &self.grids;
        heatmaps(
            path,
            title,
            ((t.lo, t.hi), (t.lo, t.hi)),
            &[
                Grid { title: "target: uniform sequences weighted by R", mass: &t.mass },
                Grid { title: &format!("flow sampling (TV {:.3})", self.tv), mass: &s.mass },
                Grid { title: &format!("uniform policy (TV {:.3})", self.uniform_tv), mass: &u.mass },
            ],
        )
    }
}

/// Grid of an arena with cells of `cell` units.
fn grid(arena: &Arena, cell: f64) -> Histogram {
    Histogram::new(arena.bounds[0], arena.bounds[1], cell)
}

fn add_terminal(h: &mut Histogram, r: &Rollout, w: f64) {
    let n = r.terminal.len() as f64;
    for &(x, y) in &r.terminal {
        h.add(f64::from(x), f64::from(y), w / n);
    }
}

/// Measures `sampled` episodes against `uniform` episodes of the same task (cells of `cell`).
pub fn proportionality(arena: &Arena, cell: f64, sampled: &[Rollout], uniform: &[Rollout]) -> Proportionality {
    let (mut target, mut uni, mut got) = (grid(arena, cell), grid(arena, cell), grid(arena, cell));
    for r in uniform {
        add_terminal(&mut target, r, f64::from(r.ret));
        add_terminal(&mut uni, r, 1.0);
    }
    for r in sampled {
        add_terminal(&mut got, r, 1.0);
    }
    let sum = |f: &dyn Fn(f64) -> f64| uniform.iter().map(|r| f(f64::from(r.ret))).sum::<f64>();
    Proportionality {
        sampled: sampled.iter().map(|r| f64::from(r.ret)).sum::<f64>() / sampled.len().max(1) as f64,
        target: sum(&|r| r * r) / sum(&|r| r),
        uniform: sum(&|r| r) / uniform.len().max(1) as f64,
        tv: got.tv(&target),
        uniform_tv: uni.tv(&target),
        grids: [target.normalized(), got.normalized(), uni.normalized()],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn training_keys_are_set_other_keys_left_to_the_caller_and_bad_values_refused() {
        let mut cfg = TrainConfig::default();
        for (k, v) in [("hidden", "128x128"), ("objective", "tb"), ("inflow", "edge"), ("k_hat", "255"), ("seed", "7"), ("observed", "0")] {
            assert_eq!(set_train_key(&mut cfg, k, v), Ok(true), "{k}={v}");
        }
        assert_eq!(cfg.hidden, [128, 128]);
        assert_eq!((cfg.objective, cfg.inflow, cfg.k_hat, cfg.seed, cfg.include_observed), (Objective::TrajectoryBalance, Inflow::ObservedEdge, 255, 7, false));
        assert_eq!(set_train_key(&mut cfg, "rounds", "3"), Ok(false));
        assert!(set_train_key(&mut cfg, "objective", "db").unwrap_err().contains("fm or tb"));
        assert!(set_train_key(&mut cfg, "hidden", "64xx").is_err());
        assert_eq!(cfg.hidden, [128, 128], "a refused value changes nothing");
    }
}
