//! Learner checkpoints, for an exact resume: safetensors whose `__metadata__` holds "format" =
//! [`CHECKPOINT_FORMAT`], "format_version", the method, the config and the task (JSON), the
//! update count, the environment steps the replay had seen, the RNG (seed, stream, word
//! position) and every optimiser's Adam step count; tensors: every online and target network
//! (`actor{i}.`, `actor_target{i}.`, `critic{i}.`, `critic_target{i}.`, `mixer{k}.`,
//! `mixer_target{k}.`, then `l{l}.weight` / `.bias`) and every Adam moment
//! (`actor_opt{k}.adam_m` / `.adam_v`, `critic_opt{k}.*`).
//!
//! The replay is not in the file (tens of MB on the larger tasks): a resumed learner gets the
//! same episodes again, in the same order, through [`BaselineLearner::add_episode`], which
//! rebuilds the ring buffer exactly; [`BaselineLearner::env_steps`] must then equal
//! [`BaselineLearner::checkpoint_env_steps`] (the trainer checks it).

use std::collections::HashMap;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors};

use super::{BaselineLearner, TaskSpec};
use crate::config::BaselineConfig;
use crate::error::{Error, Result};
use macfn_flow::tensors::{mlp_tensors, read_mlp, write_tensors as write};

/// "format" metadata value of a baseline learner checkpoint.
pub const CHECKPOINT_FORMAT: &str = "macfn-baseline-checkpoint";
/// Its format version.
pub const CHECKPOINT_VERSION: u32 = 1;

fn json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

fn bad(part: impl Into<String>, problem: impl Into<String>) -> Error {
    Error::Checkpoint { part: part.into(), problem: problem.into() }
}

fn field<T: serde::de::DeserializeOwned>(meta: &HashMap<String, String>, name: &str) -> Result<T> {
    let raw = meta.get(name).ok_or_else(|| bad(format!("metadata field {name:?}"), "missing"))?;
    serde_json::from_str(raw).map_err(|e| bad(format!("metadata field {name:?}"), format!("{raw:?}: {e}")))
}

fn f32_tensor(name: String, xs: &[f32]) -> (String, Vec<usize>, Vec<u8>) {
    (name, vec![xs.len()], xs.iter().flat_map(|x| x.to_le_bytes()).collect())
}

fn read_vec(st: &SafeTensors<'_>, name: &str, len: usize) -> Result<Vec<f32>> {
    let t = st.tensor(name).map_err(|_| bad(format!("tensor {name:?}"), "missing"))?;
    if t.dtype() != Dtype::F32 || t.shape() != [len] {
        return Err(bad(format!("tensor {name:?}"), format!("expected F32 [{len}] (one per parameter), got {:?} {:?}", t.dtype(), t.shape())));
    }
    let v: Vec<f32> = t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(bad(format!("tensor {name:?}"), format!("value {i} is {}", v[i])));
    }
    Ok(v)
}

/// The method's name in a checkpoint's metadata, without reading the rest (None: not a baseline checkpoint).
pub fn checkpoint_method(bytes: &[u8]) -> Option<String> {
    let (_, header) = SafeTensors::read_metadata(bytes).ok()?;
    let meta = header.metadata().as_ref()?;
    (meta.get("format").map(String::as_str) == Some(CHECKPOINT_FORMAT)).then(|| meta.get("method").cloned()).flatten()
}

impl BaselineLearner {
    /// Every network, target and Adam moment, the RNG and the counters (the module doc).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut tensors = Vec::new();
        let nets = |tensors: &mut Vec<_>, name: &str, mlps: Vec<&macfn_flow::mlp::Mlp>| {
            for (k, m) in mlps.into_iter().enumerate() {
                tensors.extend(mlp_tensors(m, &format!("{name}{k}.")));
            }
        };
        nets(&mut tensors, "actor", self.actors.iter().map(|a| &a.mlp).collect());
        nets(&mut tensors, "actor_target", self.actors_target.iter().map(|a| &a.mlp).collect());
        nets(&mut tensors, "critic", self.critics.iter().map(|c| &c.mlp).collect());
        nets(&mut tensors, "critic_target", self.critics_target.iter().map(|c| &c.mlp).collect());
        nets(&mut tensors, "mixer", super::mixer_mlps(&self.mixer));
        nets(&mut tensors, "mixer_target", super::mixer_mlps(&self.mixer_target));
        // (A BTreeMap: the JSON text is then the same for the same steps.)
        let mut steps: std::collections::BTreeMap<&str, Vec<u64>> = std::collections::BTreeMap::new();
        for (name, opt) in [("actor_opt", self.actor_opt.as_ref()), ("critic_opt", Some(&self.critic_opt))] {
            let Some(opt) = opt else { continue };
            for (k, a) in opt.adams.iter().enumerate() {
                tensors.push(f32_tensor(format!("{name}{k}.adam_m"), &a.m));
                tensors.push(f32_tensor(format!("{name}{k}.adam_v"), &a.v));
            }
            steps.insert(name, opt.adams.iter().map(|a| a.t).collect());
        }
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), CHECKPOINT_FORMAT.to_string());
        meta.insert("format_version".to_string(), CHECKPOINT_VERSION.to_string());
        meta.insert("method".to_string(), self.config.method.name().to_string());
        meta.insert("config".to_string(), json(&self.config));
        meta.insert("task".to_string(), json(&self.task));
        meta.insert("version".to_string(), json(&self.version));
        meta.insert("env_steps".to_string(), json(&self.replay.pushed()));
        meta.insert("adam_steps".to_string(), json(&steps));
        meta.insert("rng_seed".to_string(), json(&self.rng.get_seed()));
        meta.insert("rng_stream".to_string(), json(&self.rng.get_stream()));
        meta.insert("rng_word_pos".to_string(), json(&self.rng.get_word_pos().to_string()));
        write(&tensors, meta)
    }

    /// A learner restored from [`BaselineLearner::to_bytes`], with an empty replay (add the
    /// same episodes again); a truncated, damaged or foreign file is an [`Error::Checkpoint`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| bad("file", format!("not a safetensors file: {e}")))?;
        let meta = header.metadata().clone().unwrap_or_default();
        match meta.get("format") {
            Some(f) if f == CHECKPOINT_FORMAT => {}
            other => return Err(bad("metadata field \"format\"", format!("{other:?}, not {CHECKPOINT_FORMAT:?}"))),
        }
        match meta.get("format_version") {
            Some(v) if v.trim() == CHECKPOINT_VERSION.to_string() => {}
            other => return Err(bad("metadata field \"format_version\"", format!("{other:?}: this build reads {CHECKPOINT_VERSION}"))),
        }
        let st = SafeTensors::deserialize(bytes).map_err(|e| bad("file", format!("not a safetensors file: {e}")))?;
        let config: BaselineConfig = field(&meta, "config")?;
        let task: TaskSpec = field(&meta, "task")?;
        let method: String = meta.get("method").cloned().unwrap_or_default();
        if method != config.method.name() {
            return Err(bad("metadata field \"method\"", format!("{method:?} does not fit its config's {:?}", config.method.name())));
        }
        // The shapes from the config and task; every value from the file.
        let mut l = BaselineLearner::new(task, config, 0).map_err(|e| bad("metadata fields \"config\" and \"task\"", e.to_string()))?;
        let mut count = 0usize;
        let mut load = |name: &str, mlps: Vec<&mut macfn_flow::mlp::Mlp>| -> Result<()> {
            for (k, m) in mlps.into_iter().enumerate() {
                let sizes = m.sizes().to_vec();
                *m =
                    read_mlp(&st, &format!("{name}{k}."), &sizes, "from its config and task").map_err(|e| bad(format!("networks {name}{k}"), e.to_string()))?;
                count += 2 * (sizes.len() - 1);
            }
            Ok(())
        };
        load("actor", l.actors.iter_mut().map(|a| &mut a.mlp).collect())?;
        load("actor_target", l.actors_target.iter_mut().map(|a| &mut a.mlp).collect())?;
        load("critic", l.critics.iter_mut().map(|c| &mut c.mlp).collect())?;
        load("critic_target", l.critics_target.iter_mut().map(|c| &mut c.mlp).collect())?;
        load("mixer", l.mixer.as_mut().map(|m| m.mlps_mut()).unwrap_or_default())?;
        load("mixer_target", l.mixer_target.as_mut().map(|m| m.mlps_mut()).unwrap_or_default())?;
        let steps: HashMap<String, Vec<u64>> = field(&meta, "adam_steps")?;
        for (name, opt) in [("actor_opt", l.actor_opt.as_mut()), ("critic_opt", Some(&mut l.critic_opt))] {
            let Some(opt) = opt else { continue };
            let t = steps.get(name).ok_or_else(|| bad("metadata field \"adam_steps\"", format!("no {name:?}")))?;
            if t.len() != opt.adams.len() {
                return Err(bad("metadata field \"adam_steps\"", format!("{name:?} has {} entries, the networks need {}", t.len(), opt.adams.len())));
            }
            for (k, (a, &t)) in opt.adams.iter_mut().zip(t).enumerate() {
                let n = a.m.len();
                a.m = read_vec(&st, &format!("{name}{k}.adam_m"), n)?;
                a.v = read_vec(&st, &format!("{name}{k}.adam_v"), n)?;
                a.t = t;
                count += 2;
            }
        }
        if st.len() != count {
            return Err(bad("tensors", format!("{} of them, the config's networks and optimisers have {count}", st.len())));
        }
        l.version = field(&meta, "version")?;
        l.checkpoint_env_steps = Some(field(&meta, "env_steps")?);
        let seed: [u8; 32] = field(&meta, "rng_seed")?;
        let stream: u64 = field(&meta, "rng_stream")?;
        let pos: String = field(&meta, "rng_word_pos")?;
        let pos: u128 = pos.parse().map_err(|_| bad("metadata field \"rng_word_pos\"", format!("{pos:?} is not an integer")))?;
        l.rng = ChaCha8Rng::from_seed(seed);
        l.rng.set_stream(stream);
        l.rng.set_word_pos(pos);
        Ok(l)
    }

    /// The environment steps the replay had seen when the checkpoint this learner was
    /// restored from was written (None for a fresh learner).
    pub fn checkpoint_env_steps(&self) -> Option<u64> {
        self.checkpoint_env_steps
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{learner, random_episode, task, tiny_config};
    use super::*;
    use crate::config::Method;

    /// The file's metadata (a hash map, written in no fixed order: compared as a map).
    fn metadata(b: &[u8]) -> HashMap<String, String> {
        SafeTensors::read_metadata(b).unwrap().1.metadata().clone().unwrap_or_default()
    }

    fn bits(l: &BaselineLearner) -> Vec<u32> {
        tensor_bits(&l.to_bytes())
    }

    /// Every tensor's bits, by name.
    fn tensor_bits(b: &[u8]) -> Vec<u32> {
        let st = SafeTensors::deserialize(b).unwrap();
        let mut names: Vec<String> = st.names().into_iter().map(str::to_owned).collect();
        names.sort();
        names
            .iter()
            .flat_map(|n| st.tensor(n).unwrap().data().chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect::<Vec<_>>())
            .collect()
    }

    #[test]
    fn a_restored_learner_with_its_episodes_continues_bit_for_bit() {
        for method in Method::ALL {
            let t = task();
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let eps: Vec<_> = (0..4).map(|_| random_episode(&mut rng, &t)).collect();
            let mut a = BaselineLearner::new(t.clone(), tiny_config(method), 3).unwrap();
            for (e, s) in &eps {
                a.add_episode(e, s).unwrap();
            }
            a.train(3).unwrap();
            let saved = a.to_bytes();
            let mut b = BaselineLearner::from_bytes(&saved).unwrap();
            assert_eq!((b.version(), b.checkpoint_env_steps(), b.replay_len()), (3, Some(12), 0), "{method:?}");
            for (e, s) in &eps {
                b.add_episode(e, s).unwrap();
            }
            assert_eq!(b.env_steps(), 12);
            let again = b.to_bytes();
            assert_eq!(metadata(&again), metadata(&saved), "{method:?}: the restored learner's checkpoint metadata differs");
            assert_eq!(tensor_bits(&again), tensor_bits(&saved), "{method:?}: the restored learner does not write the same tensors");
            let (sa, sb) = (a.train(4).unwrap(), b.train(4).unwrap());
            assert_eq!(sa.critic_loss.to_bits(), sb.critic_loss.to_bits(), "{method:?}");
            assert_eq!(bits(&a), bits(&b), "{method:?}: the next updates differ after a restore");
            let (pa, pb) = (a.policy(1).unwrap().to_bytes(), b.policy(1).unwrap().to_bytes());
            assert_eq!((metadata(&pa), tensor_bits(&pa)), (metadata(&pb), tensor_bits(&pb)), "{method:?}: the policies differ");
            // A learner restored without the RNG position would not follow: the test can fail.
            let mut c = BaselineLearner::from_bytes(&saved).unwrap();
            c.rng = ChaCha8Rng::seed_from_u64(0);
            for (e, s) in &eps {
                c.add_episode(e, s).unwrap();
            }
            c.train(4).unwrap();
            assert_ne!(bits(&a), bits(&c), "{method:?}");
        }
    }

    #[test]
    fn damaged_and_foreign_checkpoints_are_refused() {
        let l = learner(Method::Comix, 2);
        let good = l.to_bytes();
        assert_eq!(checkpoint_method(&good).as_deref(), Some("comix"));
        assert_eq!(checkpoint_method(b"junk"), None);
        for cut in (0..good.len()).step_by(97) {
            let e = BaselineLearner::from_bytes(&good[..cut]).err().unwrap_or_else(|| panic!("cut at {cut} accepted"));
            assert!(matches!(e, Error::Checkpoint { .. }), "{e}");
        }
        let e = BaselineLearner::from_bytes(&l.policy(0).unwrap().to_bytes()).unwrap_err().to_string();
        assert!(e.contains("macfn-baseline-checkpoint") && e.contains("macfn-policy"), "{e}");
        // A checkpoint whose tensors do not fit its config (another width) is refused by name.
        let mut other = tiny_config(Method::Comix);
        other.hidden = vec![6, 4];
        let mut wider = BaselineLearner::new(task(), other, 2).unwrap().to_bytes();
        let (_, header) = SafeTensors::read_metadata(&good).unwrap();
        let cfg = header.metadata().as_ref().unwrap()["config"].clone();
        let st = SafeTensors::deserialize(&wider).unwrap();
        let (_, h2) = SafeTensors::read_metadata(&wider).unwrap();
        let mut meta = h2.metadata().clone().unwrap();
        meta.insert("config".into(), cfg);
        let tensors: Vec<(String, Vec<usize>, Vec<u8>)> =
            st.tensors().into_iter().map(|(n, t)| (n.to_string(), t.shape().to_vec(), t.data().to_vec())).collect();
        wider = write(&tensors, meta);
        let e = BaselineLearner::from_bytes(&wider).unwrap_err().to_string();
        assert!(e.contains("actor") || e.contains("critic0.l0.weight"), "{e}");
    }
}
