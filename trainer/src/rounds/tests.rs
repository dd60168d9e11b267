//! The round loop driven by in-memory fakes of the world: a collector that writes synthetic
//! bags (`macfn_bags::testing`) and a deployer that checks what it is handed.

use std::{cell::RefCell, rc::Rc};

use macfn_bags::testing::{SyntheticEpisode, SyntheticRun};
use macfn_flow::Policy;
use macfn_msgs::{payload::Diversity, Task};

use super::*;
use crate::{
    metrics::{read_rows, UpdateRow},
    TrainConfig, Trainer,
};

#[derive(Clone, Debug, PartialEq)]
enum Event {
    Collect { episodes: usize, mode: ActMode, label: String },
    Deploy { version: u64 },
}

type Log = Rc<RefCell<Vec<Event>>>;

/// Writes one synthetic bag per flow-sampled command; greedy commands return `greedy`.
struct FakeCollect {
    dir: PathBuf,
    log: Log,
    commands: u64,
    steps: usize,
    greedy: Vec<f64>,
    fail_on: Option<u64>,
}

impl Collect for FakeCollect {
    fn collect(&mut self, episodes: usize, mode: ActMode, label: &str) -> std::result::Result<Collected, External> {
        self.log.borrow_mut().push(Event::Collect { episodes, mode, label: label.into() });
        self.commands += 1;
        if self.fail_on == Some(self.commands) {
            return Err("the bridge made no progress for 120 s".into());
        }
        if mode == ActMode::Greedy {
            return Ok(Collected { returns: self.greedy.clone(), files: Vec::new() });
        }
        let mut run = SyntheticRun::new(2, vec![SyntheticEpisode::complete(self.steps); episodes]);
        run.command = self.commands;
        let path = self.dir.join(format!("run_{:03}.mcap", self.commands));
        let written = run.write(&path)?;
        Ok(Collected { returns: written.iter().map(|e| e.rewards.iter().sum()).collect(), files: vec![path] })
    }
}

/// Checks that agent i gets its own weights of the announced version.
struct FakeDeploy {
    log: Log,
}

impl Deploy for FakeDeploy {
    fn deploy(&mut self, version: u64, weights: &[(PathBuf, Vec<u8>)]) -> std::result::Result<(), External> {
        assert_eq!(weights.len(), 2);
        for (i, (path, bytes)) in weights.iter().enumerate() {
            assert_eq!(&std::fs::read(path)?, bytes, "{} is not what was deployed", path.display());
            let p = Policy::from_bytes(bytes)?;
            assert_eq!((p.header().agent, p.header().version), (i, version));
        }
        self.log.borrow_mut().push(Event::Deploy { version });
        Ok(())
    }
}

/// Interrupts after `after` updates.
struct StopAfter {
    after: usize,
    seen: usize,
}

impl Progress for StopAfter {
    fn update(&mut self, _loss: f32) {
        self.seen += 1;
    }
    fn interrupted(&self) -> bool {
        self.seen >= self.after
    }
}

struct Fixture {
    dir: PathBuf,
    log: Log,
}

impl Fixture {
    fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("macfn-rounds-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(dir.join("bags")).unwrap();
        Self { dir, log: Rc::default() }
    }

    fn trainer(&self) -> (Trainer, bool) {
        self.trainer_with(None)
    }

    /// The trainer on the synthetic task with the diversity rule `d`.
    fn trainer_with(&self, d: Option<Diversity>) -> (Trainer, bool) {
        let task = Task::try_from(macfn_bags::testing::synthetic_task(2)).unwrap().with_diversity(d).unwrap();
        let cfg = TrainConfig { hidden: vec![8], inverse_hidden: vec![8], inverse_pretrain_updates: 2, batch_episodes: 4, k_hat: 3, ..TrainConfig::default() };
        Trainer::open(task, cfg, &self.dir).unwrap()
    }

    fn world(&self, commands: u64) -> (FakeCollect, FakeDeploy) {
        let collect = FakeCollect { dir: self.dir.join("bags"), log: self.log.clone(), commands, steps: 3, greedy: vec![1.0, 2.0], fail_on: None };
        (collect, FakeDeploy { log: self.log.clone() })
    }

    fn events(&self) -> Vec<Event> {
        std::mem::take(&mut self.log.borrow_mut())
    }

    fn rows(&self) -> Vec<RoundRow> {
        read_rows(&self.dir.join("rounds.csv")).unwrap()
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.dir).ok();
    }
}

fn config(rounds: usize) -> LoopConfig {
    LoopConfig {
        rounds,
        episodes_per_round: 4,
        first_round_episodes: None,
        updates_per_round: Some(5),
        eval_episodes: 2,
        eval_every: 2,
        distinct_threshold: None,
        valid_return: None,
        contract: Contract::default(),
    }
}

fn collect(episodes: usize, mode: ActMode, label: &str) -> Event {
    Event::Collect { episodes, mode, label: label.into() }
}

#[test]
fn a_fresh_run_collects_trains_deploys_and_evaluates_on_schedule() {
    let fx = Fixture::new("fresh");
    let (mut trainer, resumed) = fx.trainer();
    assert!(!resumed);
    let (mut c, mut d) = fx.world(0);
    let out = run_rounds(&mut trainer, false, &config(3), &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet).unwrap();

    use ActMode::{Greedy, Sample};
    assert_eq!(
        fx.events(),
        [
            collect(2, Greedy, "eval before"),
            collect(4, Sample, "collect 1/3"),
            Event::Deploy { version: 5 },
            collect(4, Sample, "collect 2/3"),
            Event::Deploy { version: 10 },
            collect(2, Greedy, "eval 2/3"),
            collect(4, Sample, "collect 3/3"),
            Event::Deploy { version: 15 },
            collect(2, Greedy, "eval 3/3"),
        ]
    );
    let rows = fx.rows();
    assert_eq!(
        rows.iter().map(|r| (r.round, r.version, r.episodes_seen, r.transitions_seen, r.updates)).collect::<Vec<_>>(),
        [(1, 5, 4, 12, 5), (2, 10, 8, 24, 5), (3, 15, 12, 36, 5)]
    );
    // Greedy only where evaluated; the sampled return is the collected episodes' mean.
    assert!(rows[0].greedy_return_mean.is_nan());
    assert_eq!((rows[1].greedy_return_mean, rows[2].greedy_return_mean), (1.5, 1.5));
    assert!(rows.iter().all(|r| r.sample_return_mean.is_finite() && r.sample_return_mean > 0.0));
    let Outcome::Finished(s) = out else { panic!("not finished: {out:?}") };
    assert_eq!((s.first_round, s.rounds, s.updates, s.episodes_seen, s.transitions_seen), (1, 3, 15, 12, 36));
    assert_eq!((s.greedy_returns_before.clone(), s.greedy_return_after), (vec![1.0, 2.0], 1.5));
    assert_eq!(s.weights, [fx.dir.join("weights/agent_0.safetensors"), fx.dir.join("weights/agent_1.safetensors")]);
    assert_eq!(trainer.bags().len(), 3, "every collected bag is remembered for a resume");
    for f in ["summary.json", "returns.png", "distinct.png", "loss.png", "updates.csv"] {
        assert!(fx.dir.join(f).is_file(), "{f} missing");
    }
    let summary: serde_json::Value = serde_json::from_slice(&std::fs::read(fx.dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["updates"], 15);
    assert_eq!(summary["greedy_return_after"], 1.5);
}

#[test]
fn the_first_round_of_a_fresh_run_can_collect_more_episodes() {
    let fx = Fixture::new("first");
    let (mut trainer, _) = fx.trainer();
    let (mut c, mut d) = fx.world(0);
    run_rounds(&mut trainer, false, &LoopConfig { first_round_episodes: Some(7), ..config(2) }, &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet)
        .unwrap();
    let collected: Vec<Event> = fx.events().into_iter().filter(|e| matches!(e, Event::Collect { mode: ActMode::Sample, .. })).collect();
    assert_eq!(collected, [collect(7, ActMode::Sample, "collect 1/2"), collect(4, ActMode::Sample, "collect 2/2")]);
    assert_eq!(fx.rows().iter().map(|r| r.episodes_seen).collect::<Vec<_>>(), [7, 11]);
}

#[test]
fn the_flows_default_updates_per_round_are_one_per_two_steps() {
    let fx = Fixture::new("default-updates");
    let (trainer, _) = fx.trainer();
    let steps = trainer.task.episode_len;
    assert_eq!(RoundLearner::default_updates(&trainer, 4), 4 * steps / 2);
    assert_eq!(RoundLearner::default_updates(&trainer, 0), 1);
}

#[test]
fn a_resumed_run_deploys_its_checkpoint_first_and_continues_its_curves() {
    let fx = Fixture::new("resume");
    let (mut trainer, _) = fx.trainer();
    let (mut c, mut d) = fx.world(0);
    run_rounds(&mut trainer, false, &config(2), &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet).unwrap();
    // Trained on after the last checkpoint, then lost in a crash: a row and 5 updates.
    trainer.train(5, |_, _| true).unwrap();
    let mut lost = fx.rows()[1].clone();
    (lost.round, lost.version) = (3, 15);
    CsvLog::open(&fx.dir.join("rounds.csv")).unwrap().row(&lost).unwrap();
    drop(trainer);
    fx.events();

    let (mut trainer, resumed) = fx.trainer();
    assert!(resumed);
    assert_eq!(trainer.version(), 10);
    let (mut c, mut d) = fx.world(c.commands);
    c.greedy = vec![7.0, 9.0];
    let Outcome::Finished(s) = run_rounds(&mut trainer, true, &config(1), &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet).unwrap() else {
        panic!()
    };
    assert_eq!((s.greedy_return_before, s.greedy_return_at_resume), (1.5, Some(8.0)), "the return before training is kept from the first call");
    let events = fx.events();
    assert_eq!(events[0], Event::Deploy { version: 10 }, "the resumed policies go out before anything is collected: {events:?}");
    assert_eq!(events[1], collect(2, ActMode::Greedy, "eval before"));
    assert_eq!(events[2], collect(4, ActMode::Sample, "collect 3/3"));
    let rows = fx.rows();
    assert_eq!(rows.iter().map(|r| (r.round, r.version, r.episodes_seen)).collect::<Vec<_>>(), [(1, 5, 4), (2, 10, 8), (3, 15, 12)]);
    assert_eq!((s.first_round, s.resumed, s.episodes_seen, s.updates), (3, true, 12, 15));
    assert_eq!(trainer.bags().len(), 3, "re-read bags are not listed twice");
    let updates: Vec<u64> = read_rows::<UpdateRow>(&fx.dir.join("updates.csv")).unwrap().iter().map(|r| r.update).collect();
    assert_eq!(updates, (1..=15).collect::<Vec<_>>(), "updates.csv is one continuous curve");
}

#[test]
fn an_interrupted_round_is_dropped_and_the_resumed_run_trains_on_the_same_budget() {
    let fx = Fixture::new("interrupt");
    let (mut trainer, _) = fx.trainer();
    let (mut c, mut d) = fx.world(0);
    // Round 1 trains 5 updates; round 2 is interrupted after its 2nd.
    let out = run_rounds(&mut trainer, false, &config(3), &mut Parts { collect: &mut c, deploy: &mut d }, &mut StopAfter { after: 7, seen: 0 }).unwrap();
    assert_eq!(out, Outcome::Interrupted { version: 5 }, "the checkpoint on disk is round 1's");
    assert!(!fx.events().iter().any(|e| matches!(e, Event::Deploy { version: 7 })));
    drop(trainer);
    let (mut trainer, resumed) = fx.trainer();
    assert!(resumed);
    assert_eq!(trainer.version(), 5, "the interrupted round's 2 updates are not in the checkpoint");
    assert_eq!(fx.rows().len(), 1, "the interrupted round writes no row");
    assert_eq!(trainer.bags().len(), 1, "nor is its collection trained on");

    // Resumed for the two rounds left: the rows, episodes and updates of a straight run.
    let (mut c, mut d) = fx.world(c.commands);
    let Outcome::Finished(s) = run_rounds(&mut trainer, true, &config(2), &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet).unwrap() else {
        panic!("not finished")
    };
    let rows = fx.rows();
    assert_eq!(rows.iter().map(|r| (r.round, r.version, r.episodes_seen)).collect::<Vec<_>>(), [(1, 5, 4), (2, 10, 8), (3, 15, 12)]);
    assert_eq!((s.first_round, s.episodes_seen, s.updates), (2, 12, 15));
    assert_eq!(trainer.bags().len(), 3);
    let updates: Vec<u64> = read_rows::<UpdateRow>(&fx.dir.join("updates.csv")).unwrap().iter().map(|r| r.update).collect();
    assert_eq!(updates, (1..=15).collect::<Vec<_>>(), "updates.csv is one continuous curve");
}

#[test]
fn a_run_stopped_after_a_rounds_policies_went_out_but_before_its_row_redoes_that_round() {
    let fx = Fixture::new("no-row");
    let (mut trainer, _) = fx.trainer();
    let (mut c, mut d) = fx.world(0);
    // Round 2's greedy evaluation fails (the 4th call: eval before, collect 1/2, collect 2/2,
    // eval 2/2): after its training, its policy files and their deployment.
    c.fail_on = Some(4);
    assert!(run_rounds(&mut trainer, false, &config(2), &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet).is_err());
    assert!(fx.events().iter().any(|e| matches!(e, Event::Deploy { version: 10 })), "{:?}", fx.events());
    drop(trainer);
    let (trainer, resumed) = fx.trainer();
    assert!(resumed);
    assert_eq!((trainer.version(), trainer.bags().len(), fx.rows().len()), (5, 1, 1), "the checkpoint is round 1's, as its row");
}

#[test]
fn a_checkpoint_saved_in_the_middle_of_a_round_is_refused_rather_than_trained_past_its_budget() {
    let fx = Fixture::new("mid-round");
    let (mut trainer, _) = fx.trainer();
    let (mut c, mut d) = fx.world(0);
    run_rounds(&mut trainer, false, &config(1), &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet).unwrap();
    // What an older macfn left when interrupted while training: 2 more updates checkpointed.
    trainer.train(2, |_, _| true).unwrap();
    trainer.save().unwrap();
    drop(trainer);
    fx.events();
    let (mut trainer, resumed) = fx.trainer();
    assert!(resumed);
    let (mut c, mut d) = fx.world(c.commands);
    let e = run_rounds(&mut trainer, true, &config(1), &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet).unwrap_err().to_string();
    assert!(e.contains("the checkpoint (version 7) is ahead of rounds.csv's last finished round (version 5)") && e.contains("delete the run directory"), "{e}");
    assert!(fx.events().is_empty(), "nothing deployed or collected: {:?}", fx.events());
}

#[test]
fn a_failing_world_is_reported_with_the_phase() {
    let fx = Fixture::new("fail");
    let (mut trainer, _) = fx.trainer();
    let (mut c, mut d) = fx.world(0);
    c.fail_on = Some(2);
    let e = run_rounds(&mut trainer, false, &config(1), &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet).unwrap_err().to_string();
    assert_eq!(e, "collecting episodes: the bridge made no progress for 120 s");
    // Bags of another task are refused, not trained on.
    let fx = Fixture::new("other-task");
    let (mut trainer, _) = fx.trainer();
    let mut run = SyntheticRun::new(3, vec![SyntheticEpisode::complete(3); 2]);
    run.command = 1;
    let path = fx.dir.join("bags/other.mcap");
    run.write(&path).unwrap();
    struct Other(PathBuf);
    impl Collect for Other {
        fn collect(&mut self, _: usize, _: ActMode, _: &str) -> std::result::Result<Collected, External> {
            Ok(Collected { returns: vec![0.0], files: vec![self.0.clone()] })
        }
    }
    let e = run_rounds(&mut trainer, false, &config(1), &mut Parts { collect: Other(path), deploy: FakeDeploy { log: fx.log.clone() } }, &mut Quiet)
        .unwrap_err()
        .to_string();
    assert!(e.contains("n_agents is 3 in the bags, 2 in the trainer"), "{e}");
    assert_eq!(trainer.replay_len(), 0);
}

#[test]
fn only_valid_flow_sampled_episodes_count_as_distinctive_with_the_task_rule_unless_overridden() {
    // Every round writes episodes 0..4 again (returns 1.5, 4.5, 7.5, 10.5; states 1000 apart
    // between episodes, equal across rounds), so 4 are distinct if validity is ignored.
    let run = |d: Option<Diversity>, distance: Option<f64>, valid_return: Option<f64>| {
        let fx = Fixture::new("valid");
        let (mut trainer, _) = fx.trainer_with(d);
        let (mut c, mut dep) = fx.world(0);
        let cfg = LoopConfig { distinct_threshold: distance, valid_return, ..config(3) };
        let Outcome::Finished(s) = run_rounds(&mut trainer, false, &cfg, &mut Parts { collect: &mut c, deploy: &mut dep }, &mut Quiet).unwrap() else {
            panic!("not finished")
        };
        let rows = fx.rows();
        (s, rows.iter().map(|r| r.distinct_trajectories).collect::<Vec<_>>())
    };
    let (s, per_round) = run(None, None, None);
    assert_eq!((s.distinct_trajectories, s.valid_trajectories, s.distinct_threshold, s.valid_return), (4, 12, 1.0, None));
    assert_eq!(per_round, [4, 4, 4]);
    // The task's rule: valid from 5.0 (episodes 2 and 3 of each round).
    let rule = Some(Diversity { valid_return: 5.0, distance: 1.0 });
    let (s, per_round) = run(rule, None, None);
    assert_eq!((s.distinct_trajectories, s.valid_trajectories, s.valid_return), (2, 6, Some(5.0)));
    assert_eq!(per_round, [2, 2, 2]);
    // The caller's overrides win: validity from 8.0; a distance beyond 1000 merges every episode.
    let (s, _) = run(rule, None, Some(8.0));
    assert_eq!((s.distinct_trajectories, s.valid_trajectories), (1, 3));
    let (s, _) = run(rule, Some(5000.0), None);
    assert_eq!((s.distinct_trajectories, s.valid_trajectories, s.distinct_threshold), (1, 6, 5000.0));
}

/// Checks that agent i gets its own baseline policy file (`method`'s kind) of the announced version.
struct BaselineDeploy {
    log: Log,
    method: macfn_baselines::Method,
}

impl Deploy for BaselineDeploy {
    fn deploy(&mut self, version: u64, weights: &[(PathBuf, Vec<u8>)]) -> std::result::Result<(), External> {
        assert_eq!(weights.len(), 2);
        for (i, (path, bytes)) in weights.iter().enumerate() {
            assert_eq!(&std::fs::read(path)?, bytes, "{} is not what was deployed", path.display());
            let p = macfn_baselines::BaselinePolicy::from_bytes(bytes)?;
            let kind = if self.method.has_actor() { macfn_baselines::KIND_ACTOR } else { macfn_baselines::KIND_UTILITY };
            assert_eq!((p.meta().header.agent, p.meta().header.version, p.meta().method, p.kind()), (i, version, self.method, kind));
        }
        self.log.borrow_mut().push(Event::Deploy { version });
        Ok(())
    }
}

impl Fixture {
    /// A baseline trainer of `method` (small networks) on the synthetic task.
    fn baseline(&self, method: macfn_baselines::Method) -> crate::Result<(crate::BaselineTrainer, bool)> {
        let task = Task::try_from(macfn_bags::testing::synthetic_task(2)).unwrap();
        let mut cfg = macfn_baselines::BaselineConfig::reference(method);
        cfg.hidden = vec![8];
        cfg.batch_episodes = 2;
        if let Some(c) = cfg.cem.as_mut() {
            (c.samples, c.elites) = (8, 2);
        }
        crate::BaselineTrainer::open(task, cfg, &format!("# the {} config\n", method.name()), 3, &self.dir)
    }

    fn baseline_world(&self, commands: u64, method: macfn_baselines::Method) -> (FakeCollect, BaselineDeploy) {
        let (c, _) = self.world(commands);
        (c, BaselineDeploy { log: self.log.clone(), method })
    }
}

#[test]
fn a_baseline_trains_in_the_same_loop_deploys_its_policies_and_resumes_exactly() {
    use macfn_baselines::Method;
    for method in [Method::Maddpg, Method::Comix] {
        let fx = Fixture::new(&format!("baseline-{}", method.name()));
        let (mut t, resumed) = fx.baseline(method).unwrap();
        assert!(!resumed);
        assert_eq!(std::fs::read_to_string(fx.dir.join("baseline_config.toml")).unwrap(), format!("# the {} config\n", method.name()));
        let (mut c, mut d) = fx.baseline_world(0, method);
        let Outcome::Finished(s) = run_rounds(&mut t, false, &config(2), &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet).unwrap() else {
            panic!("not finished")
        };
        use ActMode::{Greedy, Sample};
        assert_eq!(
            fx.events(),
            [
                collect(2, Greedy, "eval before"),
                collect(4, Sample, "collect 1/2"),
                Event::Deploy { version: 5 },
                collect(4, Sample, "collect 2/2"),
                Event::Deploy { version: 10 },
                collect(2, Greedy, "eval 2/2"),
            ]
        );
        assert_eq!((s.method.as_str(), s.updates, s.env_steps, s.episodes_seen), (method.name(), 10, 24, 8));
        let rows = fx.rows();
        assert_eq!(rows.iter().map(|r| (r.round, r.version, r.env_steps, r.transitions_seen)).collect::<Vec<_>>(), [(1, 5, 12, 12), (2, 10, 24, 24)]);
        assert!(rows.iter().all(|r| r.loss_mean.is_finite() && r.loss_mean > 0.0), "{rows:?}");
        for i in 0..2 {
            let read = |folder: &str| std::fs::read(fx.dir.join(format!("{folder}/agent_{i}.safetensors"))).unwrap();
            let untrained = macfn_baselines::BaselinePolicy::from_bytes(&read("untrained")).unwrap();
            assert_eq!((untrained.kind(), untrained.meta().header.version), (macfn_baselines::BaselinePolicy::from_bytes(&read("weights")).unwrap().kind(), 0));
            assert_ne!(read("untrained"), read("weights"), "agent {i}: the networks before any update are kept apart");
        }
        // The inputs (synthetic values up to a few thousand) are scaled into [-1, 1].
        let spec = t.learner().expect("built from the first bag").task().clone();
        assert!(spec.state_scale.iter().all(|&d| d >= 1.0) && spec.state_scale.iter().any(|&d| d > 100.0), "{:?}", spec.state_scale);
        drop(t);

        // Resumed for a third round: the same weights as a straight run of three rounds.
        let (mut t, resumed) = fx.baseline(method).unwrap();
        assert!(resumed && t.version() == 10);
        let (mut c, mut d) = fx.baseline_world(c.commands, method);
        let Outcome::Finished(s) = run_rounds(&mut t, true, &config(1), &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet).unwrap() else {
            panic!("not finished")
        };
        assert_eq!(fx.events()[0], Event::Deploy { version: 10 }, "the resumed policies go out first");
        assert_eq!((s.first_round, s.updates, s.env_steps), (3, 15, 36));
        assert_eq!(fx.rows().iter().map(|r| (r.round, r.env_steps)).collect::<Vec<_>>(), [(1, 12), (2, 24), (3, 36)]);
        let updates: Vec<u64> = read_rows::<crate::baseline::BaselineUpdateRow>(&fx.dir.join("updates.csv")).unwrap().iter().map(|r| r.update).collect();
        assert_eq!(updates, (1..=15).collect::<Vec<_>>(), "updates.csv is one continuous curve");
        let straight = Fixture::new(&format!("baseline-straight-{}", method.name()));
        let (mut t2, _) = straight.baseline(method).unwrap();
        let (mut c2, mut d2) = straight.baseline_world(0, method);
        run_rounds(&mut t2, false, &config(3), &mut Parts { collect: &mut c2, deploy: &mut d2 }, &mut Quiet).unwrap();
        for i in 0..2 {
            // (The files' metadata is a hash map, written in no fixed order: compare the networks.)
            let w = |f: &Fixture| {
                let p = macfn_baselines::BaselinePolicy::from_bytes(&std::fs::read(f.dir.join(format!("weights/agent_{i}.safetensors"))).unwrap()).unwrap();
                match p {
                    macfn_baselines::BaselinePolicy::Actor(a) => a.actor.mlp.params().to_vec(),
                    macfn_baselines::BaselinePolicy::Utility(u) => u.q.mlp.params().to_vec(),
                }
            };
            assert!(w(&fx) == w(&straight), "{method:?} agent {i}: the resumed run's networks differ from the straight run's");
        }

        // A run of one method does not resume as another, nor as the flows (and the reverse).
        let e = Fixture::baseline(&fx, if method == Method::Maddpg { Method::Iddpg } else { Method::Covdn }).err().expect("refused").to_string();
        assert!(e.contains(&format!("a {} run", method.name())), "{e}");
        let e = fx.trainer_result().err().expect("refused").to_string();
        assert!(e.contains("cannot resume it as MACFN"), "{e}");
        let e = Fixture::baseline(&straight_flow(), method).err().expect("refused").to_string();
        assert!(e.contains("not a baseline checkpoint"), "{e}");
    }
}

impl Fixture {
    fn trainer_result(&self) -> crate::Result<(Trainer, bool)> {
        let task = Task::try_from(macfn_bags::testing::synthetic_task(2)).unwrap();
        Trainer::open(task, TrainConfig { hidden: vec![8], inverse_hidden: vec![8], ..TrainConfig::default() }, &self.dir)
    }
}

/// A run directory with a flow checkpoint.
fn straight_flow() -> Fixture {
    let fx = Fixture::new("flow-ckpt");
    let (mut trainer, _) = fx.trainer();
    let (mut c, mut d) = fx.world(0);
    run_rounds(&mut trainer, false, &config(1), &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet).unwrap();
    fx
}

/// The flows' objective (`TrainConfig.objective`) reaches their learner through the loop's
/// `RoundLearner`: the synthetic bags reward every step, which flow matching trains on (the tests
/// above) and trajectory balance refuses.
#[test]
fn the_flows_objective_reaches_their_learner_through_the_round_loop() {
    let fx = Fixture::new("objective-tb");
    let task = Task::try_from(macfn_bags::testing::synthetic_task(2)).unwrap();
    let cfg = TrainConfig {
        hidden: vec![8],
        inverse_hidden: vec![8],
        inverse_pretrain_updates: 2,
        batch_episodes: 4,
        k_hat: 3,
        objective: macfn_flow::Objective::TrajectoryBalance,
        ..TrainConfig::default()
    };
    let (mut t, _) = Trainer::open(task, cfg, &fx.dir).unwrap();
    let (mut c, mut d) = fx.world(0);
    let e = match run_rounds(&mut t, false, &config(1), &mut Parts { collect: &mut c, deploy: &mut d }, &mut Quiet) {
        Ok(_) => panic!("a trajectory-balance trainer trained on rewards along the way: the objective did not reach the learner"),
        Err(e) => e.to_string(),
    };
    assert!(e.contains("trajectory balance needs the reward at the last step only"), "{e}");
}
