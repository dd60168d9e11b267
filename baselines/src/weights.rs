//! Baseline policy files, in the flow policy file's style (`macfn_flow::weights`): safetensors
//! whose `__metadata__` holds "format" = "macfn-policy", "format_version" = "1", "kind"
//! ([`KIND_ACTOR`] or [`KIND_UTILITY`]) and every [`BaselineMeta`] field JSON-encoded (a
//! utility file also "cem"); tensors `actor.l{l}.weight` / `.bias` or `utility.l{l}.*` (F32).
//! The prefixed names make a flow-only reader refuse a baseline file ("missing tensor
//! l0.weight") instead of running a utility as a flow. [`AgentPolicy::from_bytes`] dispatches on
//! "kind": none or "flow" is a flow file (`Policy::from_bytes`), anything else unknown is refused.

use std::collections::HashMap;

use macfn_flow::mlp::Mlp;
use macfn_flow::Policy;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::config::{CemConfig, Method};
use crate::error::{Error, Result};
use crate::nets::{widths, Actor, QNet};
use crate::policy::{ActorPolicy, AgentPolicy, BaselineMeta, UtilityPolicy, KIND_ACTOR, KIND_FLOW, KIND_UTILITY};

/// The "format" value shared with flow policy files.
pub const FORMAT: &str = macfn_flow::weights::FORMAT;
/// The format version of baseline files.
pub const FORMAT_VERSION: u32 = 1;

fn json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

fn field<T: serde::de::DeserializeOwned>(meta: &HashMap<String, String>, name: &str) -> Result<T> {
    let raw = meta.get(name).ok_or_else(|| Error::File(format!("metadata field {name:?} is missing")))?;
    serde_json::from_str(raw).map_err(|e| Error::File(format!("metadata field {name:?} = {raw:?}: {e}")))
}

pub(crate) fn mlp_tensors(mlp: &Mlp, prefix: &str) -> Vec<(String, Vec<usize>, Vec<u8>)> {
    mlp.tensor_layout()
        .into_iter()
        .map(|(name, shape, range)| (format!("{prefix}{name}"), shape, mlp.params()[range].iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect()
}

pub(crate) fn write(tensors: &[(String, Vec<usize>, Vec<u8>)], meta: HashMap<String, String>) -> Vec<u8> {
    let views: Vec<(String, TensorView<'_>)> =
        tensors.iter().filter_map(|(n, s, d)| TensorView::new(Dtype::F32, s.clone(), d).ok().map(|v| (n.clone(), v))).collect();
    debug_assert_eq!(views.len(), tensors.len(), "byte lengths match shapes by construction");
    safetensors::serialize(views, Some(meta)).unwrap_or_default()
}

/// Read an MLP of widths `sizes` under `prefix`, every tensor F32 of its exact shape and finite.
pub(crate) fn read_mlp(st: &SafeTensors<'_>, prefix: &str, sizes: &[usize]) -> Result<Mlp> {
    let mut mlp = Mlp::new(sizes, &mut ChaCha8Rng::seed_from_u64(0));
    let layout = mlp.tensor_layout();
    for (name, shape, range) in layout {
        let full = format!("{prefix}{name}");
        let t = st.tensor(&full).map_err(|_| Error::File(format!("missing tensor {full:?}")))?;
        if t.dtype() != Dtype::F32 || t.shape() != shape.as_slice() {
            return Err(Error::File(format!("tensor {full:?}: expected F32 {shape:?} (widths {sizes:?}), got {:?} {:?}", t.dtype(), t.shape())));
        }
        for (dst, b) in mlp.params_mut()[range].iter_mut().zip(t.data().chunks_exact(4)) {
            *dst = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
    }
    if let Some(i) = mlp.params().iter().position(|x| !x.is_finite()) {
        return Err(Error::File(format!("tensor under {prefix:?}: parameter {i} is {}", mlp.params()[i])));
    }
    Ok(mlp)
}

fn base_meta(m: &BaselineMeta, kind: &str) -> HashMap<String, String> {
    let mut meta = HashMap::new();
    meta.insert("format".into(), FORMAT.into());
    meta.insert("format_version".into(), FORMAT_VERSION.to_string());
    meta.insert("kind".into(), kind.into());
    meta.insert("task".into(), json(&m.task));
    meta.insert("agent".into(), json(&m.agent));
    meta.insert("obs_dim".into(), json(&m.obs_dim));
    meta.insert("act_dim".into(), json(&m.act_dim));
    meta.insert("action_low".into(), json(&m.action_low));
    meta.insert("action_high".into(), json(&m.action_high));
    meta.insert("hidden".into(), json(&m.hidden));
    meta.insert("version".into(), json(&m.version));
    meta.insert("method".into(), json(&m.method));
    meta.insert("explore".into(), json(&m.explore));
    meta.insert("obs_scale".into(), json(&m.obs_scale));
    meta
}

fn read_meta(meta: &HashMap<String, String>) -> Result<BaselineMeta> {
    match meta.get("format_version") {
        Some(v) if v.trim() == FORMAT_VERSION.to_string() => {}
        other => return Err(Error::File(format!("format_version {other:?}: this build reads {FORMAT_VERSION}"))),
    }
    let m = BaselineMeta {
        task: field(meta, "task")?,
        agent: field(meta, "agent")?,
        obs_dim: field(meta, "obs_dim")?,
        act_dim: field(meta, "act_dim")?,
        action_low: field(meta, "action_low")?,
        action_high: field(meta, "action_high")?,
        hidden: field(meta, "hidden")?,
        version: field(meta, "version")?,
        method: field(meta, "method")?,
        explore: field(meta, "explore")?,
        obs_scale: field(meta, "obs_scale")?,
    };
    if !m.obs_scale.is_empty() && (m.obs_scale.len() != m.obs_dim || m.obs_scale.iter().any(|x| !(x.is_finite() && *x > 0.0))) {
        return Err(Error::File(format!("obs_scale {:?}: need obs_dim = {} finite divisors > 0, or none", m.obs_scale, m.obs_dim)));
    }
    if m.action_low.len() != m.act_dim || m.action_high.len() != m.act_dim {
        return Err(Error::File(format!("action box {:?}..{:?} needs act_dim = {} bounds each", m.action_low, m.action_high, m.act_dim)));
    }
    macfn_flow::sample::check_box(&m.action_low, &m.action_high)?;
    if m.obs_dim == 0 || m.act_dim == 0 || m.hidden.is_empty() || m.hidden.contains(&0) {
        return Err(Error::File(format!("obs_dim {}, act_dim {}, hidden {:?}: no zero widths allowed", m.obs_dim, m.act_dim, m.hidden)));
    }
    if let crate::policy::Explore::Gaussian { std } = m.explore {
        if !(std.is_finite() && std >= 0.0) {
            return Err(Error::File(format!("explore std {std} must be finite and >= 0")));
        }
    }
    Ok(m)
}

fn check_count(st: &SafeTensors<'_>, sizes: &[usize]) -> Result<()> {
    let expected = 2 * (sizes.len() - 1);
    if st.len() != expected {
        return Err(Error::File(format!("{} tensors, expected {expected} (widths {sizes:?})", st.len())));
    }
    Ok(())
}

impl ActorPolicy {
    /// The policy file.
    pub fn to_bytes(&self) -> Vec<u8> {
        write(&mlp_tensors(&self.actor.mlp, "actor."), base_meta(&self.meta, KIND_ACTOR))
    }
}

impl UtilityPolicy {
    /// The policy file.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut meta = base_meta(&self.meta, KIND_UTILITY);
        meta.insert("cem".into(), json(&self.cem));
        write(&mlp_tensors(&self.q.mlp, "utility."), meta)
    }
}

impl AgentPolicy {
    /// The policy file of any kind.
    pub fn to_bytes(&self) -> Vec<u8> {
        match self {
            AgentPolicy::Flow(p) => p.to_bytes(),
            AgentPolicy::Actor(p) => p.to_bytes(),
            AgentPolicy::Utility(p) => p.to_bytes(),
        }
    }

    /// Parse and validate a policy file of any kind (see the module doc).
    pub fn from_bytes(bytes: &[u8]) -> Result<AgentPolicy> {
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| Error::File(format!("not a safetensors file: {e}")))?;
        let meta = header.metadata().clone().unwrap_or_default();
        match meta.get("format") {
            Some(f) if f == FORMAT => {}
            other => return Err(Error::File(format!("not a {FORMAT} file: metadata field \"format\" is {other:?}"))),
        }
        let kind = meta.get("kind").map(String::as_str).unwrap_or(KIND_FLOW);
        if kind == KIND_FLOW {
            return Ok(AgentPolicy::Flow(Policy::from_bytes(bytes)?));
        }
        if kind != KIND_ACTOR && kind != KIND_UTILITY {
            return Err(Error::UnknownKind { found: kind.to_string() });
        }
        let st = SafeTensors::deserialize(bytes).map_err(|e| Error::File(format!("not a safetensors file: {e}")))?;
        let m = read_meta(&meta)?;
        if m.method.has_actor() != (kind == KIND_ACTOR) {
            return Err(Error::File(format!("kind {kind:?} does not fit method {:?}", m.method.name())));
        }
        if kind == KIND_ACTOR {
            let sizes = widths(m.obs_dim, &m.hidden, m.act_dim);
            let mlp = read_mlp(&st, "actor.", &sizes)?;
            check_count(&st, &sizes)?;
            let actor = Actor { low: m.action_low.clone(), high: m.action_high.clone(), mlp };
            return Ok(AgentPolicy::Actor(ActorPolicy { meta: m, actor }));
        }
        let cem: CemConfig = field(&meta, "cem")?;
        if cem.samples < 2 || cem.elites < 2 || cem.elites > cem.samples || cem.iterations == 0 || cem.samples > 1 << 16 {
            return Err(Error::File(format!("cem {cem:?}: need 2 <= elites <= samples <= 65536 and iterations >= 1")));
        }
        let sizes = widths(m.obs_dim + m.act_dim, &m.hidden, 1);
        let mlp = read_mlp(&st, "utility.", &sizes)?;
        check_count(&st, &sizes)?;
        let q = QNet { x_dim: m.obs_dim, act_dim: m.act_dim, mlp };
        Ok(AgentPolicy::Utility(UtilityPolicy { meta: m, q, cem }))
    }
}

/// The metadata of an actor or utility policy for `agent`, from the learner's state.
#[allow(clippy::too_many_arguments)]
pub(crate) fn meta_for(
    task: &str,
    agent: usize,
    obs_dim: usize,
    low: &[f32],
    high: &[f32],
    hidden: &[usize],
    version: u64,
    method: Method,
    explore: crate::policy::Explore,
    obs_scale: Vec<f32>,
) -> BaselineMeta {
    BaselineMeta {
        task: task.into(),
        agent,
        obs_dim,
        act_dim: low.len(),
        action_low: low.to_vec(),
        action_high: high.to_vec(),
        hidden: hidden.to_vec(),
        version,
        method,
        explore,
        obs_scale,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::Explore;
    use macfn_flow::{AgentSpec, FlowNet, Mode};
    use rand::{Rng, RngCore};

    fn actor_policy() -> ActorPolicy {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let actor = Actor::new(3, &[-1.0, 0.0], &[1.0, 2.0], &[6, 5], &mut rng);
        let meta = meta_for("nav", 1, 3, &[-1.0, 0.0], &[1.0, 2.0], &[6, 5], 9, Method::Maddpg, Explore::Gaussian { std: 0.1 }, vec![2.0, 1.0, 0.5]);
        ActorPolicy { meta, actor }
    }

    fn utility_policy() -> UtilityPolicy {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let q = QNet::new(3, 2, &[6, 5], &mut rng);
        let meta = meta_for("nav", 0, 3, &[-1.0, 0.0], &[1.0, 2.0], &[6, 5], 4, Method::Comix, Explore::Uniform, Vec::new());
        UtilityPolicy { meta, q, cem: CemConfig { samples: 64, elites: 6, iterations: 2 } }
    }

    fn flow_policy() -> Policy {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let spec = AgentSpec { obs_dim: 3, act_dim: 2, action_low: vec![-1.0, 0.0], action_high: vec![1.0, 2.0] };
        Policy::for_agent("nav", 1, &spec, FlowNet::new(3, 2, &[6, 5], &mut rng), 7).unwrap()
    }

    fn with_meta(bytes: &[u8], key: &str, value: Option<&str>) -> Vec<u8> {
        let st = SafeTensors::deserialize(bytes).unwrap();
        let (_, header) = SafeTensors::read_metadata(bytes).unwrap();
        let mut meta = header.metadata().clone().unwrap();
        match value {
            Some(v) => meta.insert(key.into(), v.into()),
            None => meta.remove(key),
        };
        let tensors: Vec<(String, Vec<usize>, Vec<u8>)> =
            st.tensors().into_iter().map(|(n, t)| (n.to_string(), t.shape().to_vec(), t.data().to_vec())).collect();
        write(&tensors, meta)
    }

    #[test]
    fn every_kind_round_trips_bit_exact_and_acts_the_same() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let obs = [0.2, -0.4, 0.5];
        let a = AgentPolicy::Actor(actor_policy());
        let u = AgentPolicy::Utility(utility_policy());
        let f = AgentPolicy::Flow(flow_policy());
        for p in [a, u, f] {
            let q = AgentPolicy::from_bytes(&p.to_bytes()).unwrap();
            assert_eq!(q.kind(), p.kind());
            assert_eq!((q.task(), q.agent(), q.version(), q.dims()), (p.task(), p.agent(), p.version(), p.dims()));
            // Same weights: the same decisions from the same random stream.
            for mode in [Mode::Greedy, Mode::Sample] {
                let seed = rng.next_u64();
                let x = p.act(&obs, 50, mode, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
                let y = q.act(&obs, 50, mode, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
                assert_eq!(x, y, "{} {mode:?}", p.kind());
                assert!((-1.0..=1.0).contains(&x[0]) && (0.0..=2.0).contains(&x[1]), "{x:?}");
            }
            p.check_matches("nav", p.agent(), 3, 2).unwrap();
            let e = p.check_matches("nav", 5, 3, 2).unwrap_err().to_string();
            assert!(e.contains("agent") && e.contains('5'), "{e}");
            assert!(p.check_matches("food", p.agent(), 3, 2).unwrap_err().to_string().contains("task"));
            assert!(p.check_matches("nav", p.agent(), 4, 2).unwrap_err().to_string().contains("obs_dim"));
            assert!(p.act(&[0.0, f32::NAN, 0.0], 10, Mode::Greedy, &mut rng).is_err());
            assert!(p.act(&[0.0; 2], 10, Mode::Greedy, &mut rng).is_err());
        }
        if let AgentPolicy::Actor(p) = AgentPolicy::from_bytes(&actor_policy().to_bytes()).unwrap() {
            assert_eq!(p, actor_policy());
        } else {
            panic!("actor file read as another kind");
        }
    }

    #[test]
    fn greedy_actor_is_noise_free_and_sample_explores_inside_the_box() {
        let p = actor_policy();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let obs = [1.0, 2.0, 0.5];
        let g = p.act(&obs, false, &mut rng).unwrap();
        let mut moved = 0;
        for _ in 0..200 {
            assert_eq!(p.act(&obs, false, &mut rng).unwrap(), g);
            let s = p.act(&obs, true, &mut rng).unwrap();
            assert!((-1.0..=1.0).contains(&s[0]) && (0.0..=2.0).contains(&s[1]));
            moved += usize::from(s != g);
            // std 0.1 of the half-width: never further than 6 sigma.
            assert!((s[0] - g[0]).abs() <= 0.6 && (s[1] - g[1]).abs() <= 0.6, "{s:?} vs {g:?}");
        }
        assert!(moved > 190, "exploration moved only {moved} of 200 actions");
    }

    #[test]
    fn foreign_and_corrupt_files_are_refused() {
        let good = actor_policy().to_bytes();
        assert!(AgentPolicy::from_bytes(b"hello").unwrap_err().to_string().contains("not a safetensors file"));
        for cut in (0..good.len()).step_by(7) {
            assert!(AgentPolicy::from_bytes(&good[..cut]).is_err(), "cut {cut}");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for len in [1usize, 9, 64, 1000] {
            for _ in 0..30 {
                let mut b = vec![0u8; len];
                rng.fill_bytes(&mut b);
                if len > 8 && rng.gen_bool(0.5) {
                    b[..8].copy_from_slice(&((len - 8) as u64).to_le_bytes());
                }
                assert!(AgentPolicy::from_bytes(&b).is_err());
            }
        }
        for i in 0..good.len() {
            let mut b = good.clone();
            b[i] ^= 0x5a;
            let _ = AgentPolicy::from_bytes(&b);
        }
        let e = AgentPolicy::from_bytes(&with_meta(&good, "kind", Some("sac-actor"))).unwrap_err();
        assert!(matches!(e, Error::UnknownKind { ref found } if found == "sac-actor"), "{e}");
        let e = AgentPolicy::from_bytes(&with_meta(&good, "format", Some("other"))).unwrap_err().to_string();
        assert!(e.contains("\"format\""), "{e}");
        let e = AgentPolicy::from_bytes(&with_meta(&good, "format_version", Some("2"))).unwrap_err().to_string();
        assert!(e.contains("format_version"), "{e}");
        let e = AgentPolicy::from_bytes(&with_meta(&good, "obs_dim", Some("4"))).unwrap_err().to_string();
        assert!(e.contains("obs_scale") && e.contains("obs_dim = 4"), "{e}");
        let wider = with_meta(&with_meta(&good, "obs_dim", Some("4")), "obs_scale", Some("[]"));
        let e = AgentPolicy::from_bytes(&wider).unwrap_err().to_string();
        assert!(e.contains("actor.l0.weight") && e.contains("[6, 4]"), "{e}");
        let e = AgentPolicy::from_bytes(&with_meta(&good, "method", Some("\"covdn\""))).unwrap_err().to_string();
        assert!(e.contains("does not fit"), "{e}");
        let e = AgentPolicy::from_bytes(&with_meta(&good, "action_low", Some("[-1.0]"))).unwrap_err().to_string();
        assert!(e.contains("act_dim = 2"), "{e}");
        let e = AgentPolicy::from_bytes(&with_meta(&good, "obs_scale", Some("[1.0, 0.0, 1.0]"))).unwrap_err().to_string();
        assert!(e.contains("obs_scale"), "{e}");
        let e = AgentPolicy::from_bytes(&with_meta(&good, "task", None)).unwrap_err().to_string();
        assert!(e.contains("\"task\" is missing"), "{e}");
        // Missing "kind" means a flow file: an actor's tensors are not a flow net's.
        assert!(AgentPolicy::from_bytes(&with_meta(&good, "kind", None)).is_err());
        let ub = utility_policy().to_bytes();
        let e = AgentPolicy::from_bytes(&with_meta(&ub, "cem", Some("{\"samples\":4,\"elites\":9,\"iterations\":1}"))).unwrap_err().to_string();
        assert!(e.contains("elites"), "{e}");
        // A flow-only reader refuses baseline files rather than running a utility as a flow.
        assert!(Policy::from_bytes(&ub).is_err());
        assert!(Policy::from_bytes(&good).is_err());
    }
}
