//! The Rust twins by the task they reproduce: [`twin`] finds the sim of an announced task, if
//! there is one and it is exactly that task (names, dimensions, boxes, episode length). The one
//! place in Rust that knows tasks by name; everything else reads the task from its `TaskInfo`.

use macfn_msgs::Task;

use crate::{
    modes::Modes,
    mpe::{FoodCollection, PredatorPrey},
    nav::Nav,
    sim::Sim,
};

/// The twin of `task`, when one reproduces it exactly.
pub fn twin(task: &Task) -> Option<Box<dyn Sim>> {
    let n = task.n_agents;
    let sim: Box<dyn Sim> = match task.task.as_str() {
        "robot-navigation-sparse" => Box::new(Nav::new(n)),
        "point-robot" if n == 1 => Box::new(Nav::point_robot()),
        "robot-modes-sparse" => Box::new(Modes::new(n)),
        "food-collection-sparse" => Box::new(FoodCollection::new(n)),
        "predator-prey-sparse" => Box::new(PredatorPrey::new(n)),
        _ => return None,
    };
    let mut info = sim.info();
    info.seed = task.seed;
    let own = Task::try_from(info).ok()?;
    own.difference(task).is_none().then_some(sim)
}

/// The parent oracle of `task`'s twin, where the twin has one: `(agent, o_next, action) -> o`.
pub fn parent_oracle(task: &Task) -> Option<macfn_trainer::ParentOracle> {
    let sim = twin(task)?;
    let probe = vec![0.0; task.obs_dims[0]];
    let action: Vec<f32> = task.action_low[0].iter().map(|&x| x as f32).collect();
    sim.parent(0, &probe, &action)?;
    Some(Box::new(move |agent, o_next, action| sim.parent(agent, o_next, action)))
}
