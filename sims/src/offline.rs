//! Algorithm 1 without ROS, over a [`Sim`]: rounds of E flow-sampled episodes with the current
//! policies (uniform actions before the first training), added to a [`Trainer`], then
//! `train(updates)`, the way `macfn train` runs it over the bridge; plus the measures of
//! reward-proportional sampling (sampled return against the target sampler's, terminal-position
//! TV to the target against the uniform policy's). For tuning runs and learning tests; the
//! stack's own loop is `macfn_trainer::rounds::run_rounds`.

use std::path::Path;

use macfn_flow::{Inflow, Mode, Objective, Policy};
use macfn_msgs::payload::Arena;
use macfn_trainer::{terminal::Histogram, TrainConfig, Trainer};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::{rollout, uniform, Rollout, Sim};

/// Sets the [`TrainConfig`] key `key` of the tuning examples' `key=value` arguments (`hidden`,
/// `inv_hidden` as `64x64`, `lr`, `inv_lr`, `batch`, `k_hat`, `eps`, `pretrain`, `replay`,
/// `seed`, `observed` 0/1, `objective` fm | tb, `inflow` parents | edge | pedges). `Ok(false)`:
/// not a training key (the caller's own); `Err`: a training key with a value it cannot take.
pub fn set_train_key(cfg: &mut TrainConfig, key: &str, v: &str) -> Result<bool, String> {
    fn num<T: std::str::FromStr>(key: &str, v: &str) -> Result<T, String> {
        v.parse().map_err(|_| format!("bad value {v:?} for {key}"))
    }
    let widths = |v: &str| v.split('x').map(|w| num(key, w)).collect::<Result<Vec<usize>, _>>();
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
                "pedges" => Inflow::ParentEdges,
                _ => return Err(format!("inflow is parents, edge or pedges, got {v}")),
            }
        }
        _ => return Ok(false),
    }
    Ok(true)
}

/// Budget of an offline run.
#[derive(Debug, Clone)]
pub struct Budget {
    pub rounds: usize,
    /// Episodes collected per round.
    pub episodes: usize,
    /// Updates per round.
    pub updates: usize,
    /// Greedy and sampled episodes of each round's evaluation.
    pub eval: usize,
    /// Candidates per decision (the agents' K).
    pub k: usize,
}

/// One round's returns.
#[derive(Debug, Clone, Copy)]
pub struct RoundReport {
    pub round: usize,
    /// Mean return of the episodes collected for training this round.
    pub collected: f32,
    pub greedy: f32,
    pub sampled: f32,
    pub mean_loss: f32,
}

/// The outcome: the untrained networks' greedy return, the rounds, the final policies.
pub struct Outcome {
    pub untrained_greedy: f32,
    pub rounds: Vec<RoundReport>,
    pub policies: Vec<Policy>,
}

/// Mean of `v` (NaN when empty).
pub fn mean(v: &[f32]) -> f32 {
    if v.is_empty() {
        f32::NAN
    } else {
        v.iter().sum::<f32>() / v.len() as f32
    }
}

/// One episode of `sim` with `policies` (None: uniform actions).
pub fn episode(sim: &mut dyn Sim, policies: Option<&[Policy]>, k: usize, mode: Mode, rng: &mut ChaCha8Rng) -> Rollout {
    let info = sim.info();
    rollout(sim, rng, |i, o, rng| match policies {
        Some(p) => p[i].act(o, k, mode, rng).expect("the policy fits the task it was trained on"),
        None => uniform(&info, i, rng),
    })
}

/// Returns of `n` episodes.
pub fn returns(sim: &mut dyn Sim, policies: Option<&[Policy]>, k: usize, mode: Mode, n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..n).map(|_| episode(sim, policies, k, mode, rng).ret).collect()
}

/// Runs Algorithm 1 on `sim` with trainer config `cfg` in run directory `dir`; `on_round` sees
/// every round as it ends.
pub fn train(sim: &mut dyn Sim, cfg: TrainConfig, budget: &Budget, dir: &Path, mut on_round: impl FnMut(&RoundReport)) -> macfn_trainer::Result<Outcome> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_add(1000));
    let task = sim.info().try_into().map_err(|e| macfn_trainer::Error::Mismatch(format!("the sim's task does not validate: {e}")))?;
    let mut trainer = Trainer::new(task, cfg, dir)?;
    let untrained = trainer.policies()?;
    let untrained_greedy = mean(&returns(sim, Some(&untrained), budget.k, Mode::Greedy, budget.eval, &mut rng));
    let mut policies: Option<Vec<Policy>> = None;
    let mut rounds = Vec::new();
    for round in 1..=budget.rounds {
        let collected: Vec<Rollout> = (0..budget.episodes).map(|_| episode(sim, policies.as_deref(), budget.k, Mode::Sample, &mut rng)).collect();
        let collected_mean = mean(&collected.iter().map(|r| r.ret).collect::<Vec<_>>());
        trainer.add_episodes(collected.into_iter().map(|r| r.data).collect());
        let stats = trainer.train(budget.updates, |_, _| true)?;
        let p = trainer.policies()?;
        let report = RoundReport {
            round,
            collected: collected_mean,
            greedy: mean(&returns(sim, Some(&p), budget.k, Mode::Greedy, budget.eval, &mut rng)),
            sampled: mean(&returns(sim, Some(&p), budget.k, Mode::Sample, budget.eval, &mut rng)),
            mean_loss: stats.mean_loss,
        };
        on_round(&report);
        rounds.push(report);
        policies = Some(p);
    }
    let policies = policies.map_or_else(|| trainer.policies(), Ok)?;
    Ok(Outcome { untrained_greedy, rounds, policies })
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
