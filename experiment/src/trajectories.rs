//! One picture of flow-sampled trajectories per planar task (in the grids' report): a few
//! flow-sampled episodes of a MACFN run's last recorded round, read back from its bags,
//! one panel per episode, every agent's path on the field.
//!
//! Planar: every agent's observation labels contain `x` and `y` (the tasks of the point
//! robots and of MPE; MaMuJoCo's do not, and get no picture). Other entities are drawn
//! where the observations show them: a label pair `<name>_dx`, `<name>_dy` (with
//! `<name>_seen` where the task has partial observability) is an entity at the observing
//! agent's position plus (dx, dy), e.g. food collection's foods and predator-prey's prey and
//! landmarks; `other<k>_*` (the other agents) are already drawn as agents. Nothing is
//! interpolated: an entity no agent sees at a step has no point there.

use std::path::Path;

use macfn_bags::{bag_files, read_dataset_with, Episode, ReadOptions};
use macfn_msgs::{
    contract::Contract,
    payload::{ActMode, TaskInfo},
};
use macfn_trainer::plot::save_png;
use plotters::prelude::*;

use crate::{bands::PALETTE, Error, Result};

/// The indices of `x` and `y` in every agent's observation, if the task is planar.
pub fn planar(task: &TaskInfo) -> Option<Vec<[usize; 2]>> {
    let at = |labels: &[String], l: &str| labels.iter().position(|x| x == l);
    task.obs_labels.iter().map(|labels| Some([at(labels, "x")?, at(labels, "y")?])).collect::<Option<Vec<_>>>().filter(|v| !v.is_empty())
}

/// An entity an agent observes relative to itself: its name and the indices of dx, dy and
/// (partial observability) the `seen` flag in that agent's observation.
#[derive(Clone, Debug, PartialEq)]
struct Entity {
    name: String,
    dx: usize,
    dy: usize,
    seen: Option<usize>,
}

fn entities(labels: &[String]) -> Vec<Entity> {
    let at = |l: &str| labels.iter().position(|x| x == l);
    labels
        .iter()
        .filter_map(|l| l.strip_suffix("_dx"))
        .filter(|name| !name.starts_with("other"))
        .filter_map(|name| {
            Some(Entity { name: name.to_owned(), dx: at(&format!("{name}_dx"))?, dy: at(&format!("{name}_dy"))?, seen: at(&format!("{name}_seen")) })
        })
        .collect()
}

/// What one panel draws: every agent's path, and per entity its observed positions by step.
#[derive(Clone, Debug, PartialEq)]
pub struct Panel {
    pub episode: u64,
    pub ret: f64,
    pub agents: Vec<Vec<(f64, f64)>>,
    pub entities: Vec<(String, Vec<(f64, f64)>)>,
}

/// The panel of `ep` on a planar task (`xy` from [`planar`]); `None` where an observation
/// is shorter than the labels say (the bag reader checks lengths, so only a foreign file).
pub fn panel(task: &TaskInfo, xy: &[[usize; 2]], ep: &Episode) -> Option<Panel> {
    let agents: Vec<Vec<(f64, f64)>> =
        xy.iter().zip(&ep.obs).map(|(&[x, y], obs)| obs.iter().map(|o| Some((*o.get(x)?, *o.get(y)?))).collect::<Option<Vec<_>>>()).collect::<Option<_>>()?;
    let seen_by: Vec<Vec<Entity>> = task.obs_labels.iter().map(|l| entities(l)).collect();
    let mut found: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for e in seen_by.iter().flatten() {
        if !found.iter().any(|(n, _)| *n == e.name) {
            found.push((e.name.clone(), Vec::new()));
        }
    }
    for (name, points) in &mut found {
        for t in 0..ep.states.len() {
            // The first agent that sees the entity at step t places it.
            let place = seen_by.iter().enumerate().find_map(|(i, ents)| {
                let e = ents.iter().find(|e| e.name == *name)?;
                let o = ep.obs.get(i)?.get(t)?;
                if e.seen.is_some_and(|s| o.get(s).is_none_or(|v| *v < 0.5)) {
                    return None;
                }
                let (px, py) = *agents.get(i)?.get(t)?;
                Some((px + *o.get(e.dx)?, py + *o.get(e.dy)?))
            });
            points.extend(place);
        }
    }
    found.retain(|(_, p)| !p.is_empty());
    Some(Panel { episode: ep.episode, ret: ep.ret, agents, entities: found })
}

/// The last `want` flow-sampled episodes of the bags in `bag_dir` (recorded under the
/// namespace `ns`), read from the newest files back until there are enough, with their task.
pub fn last_sampled(bag_dir: &Path, ns: &str, want: usize) -> Result<(TaskInfo, Vec<Episode>)> {
    let files = bag_files(bag_dir).map_err(|e| Error::Parse { path: bag_dir.display().to_string(), detail: e.to_string() })?;
    let contract = Contract::new(ns).map_err(|e| Error::Parse { path: bag_dir.display().to_string(), detail: e.to_string() })?;
    let options = ReadOptions { contract, modes: Some(vec![ActMode::Sample]) };
    let mut k = 1;
    loop {
        let tail = files[files.len().saturating_sub(k)..].to_vec();
        let data = read_dataset_with(&tail, &options).map_err(|e| Error::Parse { path: bag_dir.display().to_string(), detail: e.to_string() })?;
        if data.episodes.len() >= want || k >= files.len() {
            let skip = data.episodes.len().saturating_sub(want);
            return Ok((data.task.info().clone(), data.episodes.into_iter().skip(skip).collect()));
        }
        k += 1;
    }
}

/// Draws `panels` in a grid of two columns into a PNG at `path`, on one square field for all.
pub fn trajectory_plot(path: &Path, title: &str, panels: &[Panel]) -> Result<()> {
    let err = |e: String| Error::Plot { path: path.display().to_string(), detail: e };
    let rows = panels.len().div_ceil(2).max(1);
    save_png(path, (900, 440 * rows as u32 + 40), err, |root| {
        let root = root.titled(title, ("sans-serif", 20)).map_err(|e| err(e.to_string()))?;
        let all = panels.iter().flat_map(|p| p.agents.iter().flatten().chain(p.entities.iter().flat_map(|e| &e.1)));
        let (lo, hi) = all.fold((f64::MAX, f64::MIN), |(lo, hi), &(x, y)| (lo.min(x).min(y), hi.max(x).max(y)));
        if panels.is_empty() || lo > hi {
            root.draw(&Text::new("no flow-sampled episodes", (20, 40), ("sans-serif", 18))).map_err(|e| err(e.to_string()))?;
            return Ok(());
        }
        let pad = ((hi - lo) * 0.05).max(0.05);
        let (lo, hi) = (lo - pad, hi + pad);
        for (area, p) in root.split_evenly((rows, 2)).iter().zip(panels) {
            let mut chart = ChartBuilder::on(area)
                .caption(format!("episode {}: return {:.3}", p.episode, p.ret), ("sans-serif", 16))
                .margin(10)
                .x_label_area_size(30)
                .y_label_area_size(40)
                .build_cartesian_2d(lo..hi, lo..hi)
                .map_err(|e| err(e.to_string()))?;
            chart.configure_mesh().x_desc("x").y_desc("y").draw().map_err(|e| err(e.to_string()))?;
            let grey = RGBColor(110, 110, 110);
            for (name, pts) in &p.entities {
                chart.draw_series(LineSeries::new(pts.clone(), grey.mix(0.5).stroke_width(1))).map_err(|e| err(e.to_string()))?;
                let last = *pts.last().expect("entities without points were dropped");
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(last.0 - pad * 0.3, last.1 - pad * 0.3), (last.0 + pad * 0.3, last.1 + pad * 0.3)],
                        grey.filled(),
                    )))
                    .map_err(|e| err(e.to_string()))?;
                chart.draw_series(std::iter::once(Text::new(name.clone(), last, ("sans-serif", 12)))).map_err(|e| err(e.to_string()))?;
            }
            for (i, path) in p.agents.iter().enumerate() {
                let c = PALETTE[(i + 1) % PALETTE.len()];
                let series = chart.draw_series(LineSeries::new(path.clone(), c.stroke_width(2))).map_err(|e| err(e.to_string()))?;
                series.label(format!("agent {i}")).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2)));
                if let (Some(&a), Some(&b)) = (path.first(), path.last()) {
                    chart.draw_series([Circle::new(a, 5, c.stroke_width(2)), Circle::new(b, 5, c.filled())]).map_err(|e| err(e.to_string()))?;
                }
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| err(e.to_string()))?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labels(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn finds_positions_and_relative_entities_but_not_other_agents() {
        let food = labels(&["vx", "vy", "x", "y", "food0_seen", "food0_dx", "food0_dy", "other0_seen", "other0_dx", "other0_dy", "t"]);
        assert_eq!(entities(&food), vec![Entity { name: "food0".into(), dx: 5, dy: 6, seen: Some(4) }]);
        let prey = labels(&["vx", "vy", "x", "y", "landmark0_dx", "landmark0_dy", "prey_dx", "prey_dy", "prey_vx", "prey_vy", "t"]);
        let names: Vec<String> = entities(&prey).into_iter().map(|e| e.name).collect();
        assert_eq!(names, ["landmark0", "prey"]);
        assert!(entities(&prey).iter().all(|e| e.seen.is_none()));
    }

    /// Two agents on food collection's layout, one food: agent 1 sees it at t = 0 only,
    /// agent 0 at t = 1 only; the food is placed from whoever sees it, nowhere at t = 2.
    #[test]
    fn a_panel_places_agents_and_seen_entities_only() {
        let obs = labels(&["vx", "vy", "x", "y", "food0_seen", "food0_dx", "food0_dy", "t"]);
        let task = TaskInfo {
            task: "food-collection-sparse".into(),
            n_agents: 2,
            obs_dims: vec![8, 8],
            action_dims: vec![2, 2],
            action_low: vec![vec![0.0; 2]; 2],
            action_high: vec![vec![1.0; 2]; 2],
            state_dim: 1,
            episode_len: 2,
            seed: 0,
            obs_labels: vec![obs.clone(), obs],
            action_labels: vec![labels(&["a", "b"]); 2],
            arena: None,
            diversity: None,
        };
        let o = |x: f64, y: f64, seen: f64, dx: f64, dy: f64| vec![0.0, 0.0, x, y, seen, dx, dy, 0.0];
        let ep = Episode {
            file: "x.mcap".into(),
            episode: 7,
            command: 0,
            seed: 0,
            mode: ActMode::Sample,
            states: vec![vec![0.0]; 3],
            obs: vec![
                vec![o(0.0, 0.0, 0.0, 9.0, 9.0), o(0.1, 0.0, 1.0, 0.4, 0.5), o(0.2, 0.0, 0.0, 9.0, 9.0)],
                vec![o(1.0, 1.0, 1.0, -0.5, -0.5), o(1.0, 0.9, 0.0, 9.0, 9.0), o(1.0, 0.8, 0.0, 9.0, 9.0)],
            ],
            actions: vec![vec![vec![0.0; 2]; 2]; 2],
            rewards: vec![0.0, 1.5],
            ret: 1.5,
        };
        let xy = planar(&task).expect("planar");
        assert_eq!(xy, vec![[2, 3], [2, 3]]);
        let p = panel(&task, &xy, &ep).expect("panel");
        assert_eq!(p.agents[0], vec![(0.0, 0.0), (0.1, 0.0), (0.2, 0.0)]);
        assert_eq!(p.agents[1], vec![(1.0, 1.0), (1.0, 0.9), (1.0, 0.8)]);
        assert_eq!(p.entities, vec![("food0".to_string(), vec![(0.5, 0.5), (0.5, 0.5)])]);
        let mut mujoco = task.clone();
        mujoco.obs_labels = vec![labels(&["s0", "s1"]); 2];
        assert_eq!(planar(&mujoco), None);
        let dir = tempfile::tempdir().expect("tempdir");
        let png = dir.path().join("t.png");
        trajectory_plot(&png, "test", &[p]).expect("plot");
        assert!(std::fs::metadata(&png).expect("png written").len() > 1000);
    }
}
