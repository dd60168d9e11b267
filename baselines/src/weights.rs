//! Baseline policy files ([`macfn_flow::header`]: the format, the header and the "kind" every
//! policy file has), kind [`KIND_ACTOR`] or [`KIND_UTILITY`], with the [`BaselineMeta`] fields
//! JSON-encoded (a utility file also "cem"); tensors `actor.l{l}.weight` / `.bias` or
//! `utility.l{l}.*` (F32). The prefixed names keep a file of one kind from ever reading as another.

use std::collections::HashMap;

use macfn_flow::header::{kind_of, PolicyHeader};
use macfn_flow::tensors::{check_tensor_count, json, meta_field, mlp_tensors, read_file, read_mlp, write_tensors};
use safetensors::SafeTensors;

use crate::config::{CemConfig, Method};
use crate::error::{Error, Result};
use crate::nets::{widths, Actor, QNet};
use crate::policy::{ActorPolicy, BaselineMeta, BaselinePolicy, Explore, UtilityPolicy, KIND_ACTOR, KIND_UTILITY};

fn to_meta(m: &BaselineMeta, kind: &str) -> HashMap<String, String> {
    let mut meta = m.header.to_meta(kind);
    meta.insert("method".into(), json(&m.method));
    meta.insert("explore".into(), json(&m.explore));
    meta.insert("obs_scale".into(), json(&m.obs_scale));
    meta
}

/// The file's tensors and its metadata, read as a baseline file of `kind`.
fn read_meta<'a>(bytes: &'a [u8], kind: &'static str) -> Result<(SafeTensors<'a>, HashMap<String, String>, BaselineMeta)> {
    let (st, meta) = read_file(bytes)?;
    let header = PolicyHeader::from_meta(&meta)?;
    let found = kind_of(&meta);
    if found != kind {
        return Err(Error::WrongKind { expected: kind, found: found.to_string() });
    }
    let m = BaselineMeta { header, method: meta_field(&meta, "method")?, explore: meta_field(&meta, "explore")?, obs_scale: meta_field(&meta, "obs_scale")? };
    let h = &m.header;
    if !m.obs_scale.is_empty() && (m.obs_scale.len() != h.obs_dim || m.obs_scale.iter().any(|x| !(x.is_finite() && *x > 0.0))) {
        return Err(Error::ObsScale { obs_dim: h.obs_dim, scale: m.obs_scale.clone() });
    }
    if h.obs_dim == 0 || h.hidden.is_empty() {
        return Err(Error::Widths { obs_dim: h.obs_dim, act_dim: h.act_dim, hidden: h.hidden.clone() });
    }
    if let Explore::Gaussian { std } = m.explore {
        if !(std.is_finite() && std >= 0.0) {
            return Err(Error::ExploreStd { std });
        }
    }
    if m.method.has_actor() != (kind == KIND_ACTOR) {
        return Err(Error::KindOfMethod { kind, method: m.method });
    }
    Ok((st, meta, m))
}

impl ActorPolicy {
    /// The policy file.
    pub fn to_bytes(&self) -> Vec<u8> {
        write_tensors(&mlp_tensors(&self.actor.mlp, "actor."), to_meta(&self.meta, KIND_ACTOR))
    }

    /// Parses and validates an actor file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let (st, _, m) = read_meta(bytes, KIND_ACTOR)?;
        let h = &m.header;
        let sizes = widths(h.obs_dim, &h.hidden, h.act_dim);
        let why = format!("widths {sizes:?}");
        let mlp = read_mlp(&st, "actor.", &sizes, &why)?;
        check_tensor_count(&st, sizes.len() - 1, &why)?;
        let actor = Actor { low: h.action_low.clone(), high: h.action_high.clone(), mlp };
        Ok(ActorPolicy { meta: m, actor })
    }
}

impl UtilityPolicy {
    /// The policy file.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut meta = to_meta(&self.meta, KIND_UTILITY);
        meta.insert("cem".into(), json(&self.cem));
        write_tensors(&mlp_tensors(&self.q.mlp, "utility."), meta)
    }

    /// Parses and validates a utility file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let (st, meta, m) = read_meta(bytes, KIND_UTILITY)?;
        let cem: CemConfig = meta_field(&meta, "cem")?;
        if cem.samples < 2 || cem.elites < 2 || cem.elites > cem.samples || cem.iterations == 0 || cem.samples > 1 << 16 {
            return Err(Error::Cem { cem });
        }
        let h = &m.header;
        let sizes = widths(h.obs_dim + h.act_dim, &h.hidden, 1);
        let why = format!("widths {sizes:?}");
        let mlp = read_mlp(&st, "utility.", &sizes, &why)?;
        check_tensor_count(&st, sizes.len() - 1, &why)?;
        let q = QNet { x_dim: h.obs_dim, act_dim: h.act_dim, mlp };
        Ok(UtilityPolicy { meta: m, q, cem })
    }
}

impl BaselinePolicy {
    /// The policy file.
    pub fn to_bytes(&self) -> Vec<u8> {
        match self {
            BaselinePolicy::Actor(p) => p.to_bytes(),
            BaselinePolicy::Utility(p) => p.to_bytes(),
        }
    }

    /// Parses and validates a policy file of either baseline kind.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        match kind_of(&macfn_flow::tensors::read_metadata(bytes)?) {
            KIND_UTILITY => Ok(BaselinePolicy::Utility(UtilityPolicy::from_bytes(bytes)?)),
            _ => Ok(BaselinePolicy::Actor(ActorPolicy::from_bytes(bytes)?)),
        }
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
        header: PolicyHeader {
            task: task.into(),
            agent,
            obs_dim,
            act_dim: low.len(),
            action_low: low.to_vec(),
            action_high: high.to_vec(),
            hidden: hidden.to_vec(),
            version,
        },
        method,
        explore,
        obs_scale,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use macfn_flow::{tensors::write_tensors, Policy};
    use rand::{Rng, RngCore, SeedableRng};
    use rand_chacha::ChaCha8Rng;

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

    fn with_meta(bytes: &[u8], key: &str, value: Option<&str>) -> Vec<u8> {
        let (st, mut meta) = read_file(bytes).unwrap();
        match value {
            Some(v) => meta.insert(key.into(), v.into()),
            None => meta.remove(key),
        };
        let tensors: Vec<(String, Vec<usize>, Vec<u8>)> =
            st.tensors().into_iter().map(|(n, t)| (n.to_string(), t.shape().to_vec(), t.data().to_vec())).collect();
        write_tensors(&tensors, meta)
    }

    #[test]
    fn both_kinds_round_trip_bit_exact_and_act_the_same() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let obs = [0.2, -0.4, 0.5];
        let a = actor_policy();
        assert_eq!(ActorPolicy::from_bytes(&a.to_bytes()).unwrap(), a);
        let u = utility_policy();
        let v = UtilityPolicy::from_bytes(&u.to_bytes()).unwrap();
        assert_eq!(v, u);
        for explore in [false, true] {
            let seed = rng.next_u64();
            let x = u.act(&obs, explore, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
            assert_eq!(x, v.act(&obs, explore, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap());
            assert!((-1.0..=1.0).contains(&x[0]) && (0.0..=2.0).contains(&x[1]), "{x:?}");
        }
        assert!(a.act(&[0.0, f32::NAN, 0.0], false, &mut rng).is_err());
        assert!(u.act(&[0.0; 2], false, &mut rng).is_err());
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
        assert!(ActorPolicy::from_bytes(b"hello").unwrap_err().to_string().contains("not a safetensors file"));
        for cut in (0..good.len()).step_by(7) {
            assert!(ActorPolicy::from_bytes(&good[..cut]).is_err(), "cut {cut}");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for len in [1usize, 9, 64, 1000] {
            for _ in 0..30 {
                let mut b = vec![0u8; len];
                rng.fill_bytes(&mut b);
                if len > 8 && rng.gen_bool(0.5) {
                    b[..8].copy_from_slice(&((len - 8) as u64).to_le_bytes());
                }
                assert!(ActorPolicy::from_bytes(&b).is_err());
            }
        }
        for i in 0..good.len() {
            let mut b = good.clone();
            b[i] ^= 0x5a;
            let _ = ActorPolicy::from_bytes(&b);
        }
        let e = ActorPolicy::from_bytes(&with_meta(&good, "kind", Some("sac-actor"))).unwrap_err();
        assert!(matches!(e, Error::WrongKind { ref found, .. } if found == "sac-actor"), "{e}");
        let e = ActorPolicy::from_bytes(&with_meta(&good, "format", Some("other"))).unwrap_err().to_string();
        assert!(e.contains("\"format\""), "{e}");
        let e = ActorPolicy::from_bytes(&with_meta(&good, "format_version", Some("2"))).unwrap_err().to_string();
        assert!(e.contains("format_version"), "{e}");
        let e = ActorPolicy::from_bytes(&with_meta(&good, "obs_dim", Some("4"))).unwrap_err().to_string();
        assert!(e.contains("obs_scale") && e.contains("obs_dim = 4"), "{e}");
        let wider = with_meta(&with_meta(&good, "obs_dim", Some("4")), "obs_scale", Some("[]"));
        let e = ActorPolicy::from_bytes(&wider).unwrap_err().to_string();
        assert!(e.contains("actor.l0.weight") && e.contains("[6, 4]"), "{e}");
        let e = ActorPolicy::from_bytes(&with_meta(&good, "method", Some("\"covdn\""))).unwrap_err().to_string();
        assert!(e.contains("does not fit"), "{e}");
        let e = ActorPolicy::from_bytes(&with_meta(&good, "action_low", Some("[-1.0]"))).unwrap_err().to_string();
        assert!(e.contains("act_dim = 2"), "{e}");
        let e = ActorPolicy::from_bytes(&with_meta(&good, "obs_scale", Some("[1.0, 0.0, 1.0]"))).unwrap_err().to_string();
        assert!(e.contains("obs_scale"), "{e}");
        let e = ActorPolicy::from_bytes(&with_meta(&good, "task", None)).unwrap_err().to_string();
        assert!(e.contains("\"task\": missing"), "{e}");
        // A file without "kind" is a flow file, never an actor.
        assert!(matches!(ActorPolicy::from_bytes(&with_meta(&good, "kind", None)), Err(Error::WrongKind { .. })));
        let ub = utility_policy().to_bytes();
        let e = UtilityPolicy::from_bytes(&with_meta(&ub, "cem", Some("{\"samples\":4,\"elites\":9,\"iterations\":1}"))).unwrap_err().to_string();
        assert!(e.contains("elites"), "{e}");
        // A NaN weight is refused, naming the tensor.
        let mut bad = actor_policy();
        bad.actor.mlp.params_mut()[3] = f32::NAN;
        let e = ActorPolicy::from_bytes(&bad.to_bytes()).unwrap_err().to_string();
        assert!(e.contains("actor.l0.weight") && e.contains("not finite"), "{e}");
        // Readers of one kind refuse the others' files rather than run them.
        assert!(Policy::from_bytes(&ub).is_err());
        assert!(Policy::from_bytes(&good).is_err());
        assert!(matches!(UtilityPolicy::from_bytes(&good), Err(Error::WrongKind { .. })));
        assert!(matches!(ActorPolicy::from_bytes(&ub), Err(Error::WrongKind { .. })));
    }
}
