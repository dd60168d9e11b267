//! A flow policy file ([`crate::header`], kind [`KIND_FLOW`]): the flow MLP's parameters as
//! tensors `l{l}.weight` [out, in] and `l{l}.bias` [out] (F32 little-endian), nothing else.
//! Reading validates everything; a bad file is an [`Error`].

use crate::error::{Error, Result};
use crate::flow_net::FlowNet;
use crate::header::{kind_of, PolicyHeader, KIND_FLOW};
use crate::policy::Policy;
use crate::tensors::{check_tensor_count, mlp_tensors, read_file, read_mlp, write_tensors};

impl Policy {
    /// The weights file (safetensors bytes).
    pub fn to_bytes(&self) -> Vec<u8> {
        write_tensors(&mlp_tensors(&self.net().mlp, ""), self.header().to_meta(KIND_FLOW))
    }

    /// Parses and validates a flow weights file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Policy> {
        let (st, meta) = read_file(bytes)?;
        let h = PolicyHeader::from_meta(&meta)?;
        let kind = kind_of(&meta);
        if kind != KIND_FLOW {
            return Err(Error::Meta { field: "kind".into(), value: kind.to_string(), reason: format!("not a {KIND_FLOW} policy file") });
        }
        let mut sizes = vec![h.obs_dim + h.act_dim];
        sizes.extend_from_slice(&h.hidden);
        sizes.push(1);
        let why = format!("from obs_dim {} + act_dim {}, hidden {:?}", h.obs_dim, h.act_dim, h.hidden);
        let mlp = read_mlp(&st, "", &sizes, &why)?;
        check_tensor_count(&st, sizes.len() - 1, &why)?;
        let net = FlowNet { obs_dim: h.obs_dim, act_dim: h.act_dim, mlp };
        Policy::new(h, net)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensors::read_file;
    use rand::{Rng, RngCore, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn policy() -> Policy {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let net = FlowNet::new(3, 2, &[6, 5], &mut rng);
        let meta = PolicyHeader {
            task: "line".into(),
            agent: 1,
            obs_dim: 3,
            act_dim: 2,
            action_low: vec![-1.0, 0.1],
            action_high: vec![1.0, 0.7],
            hidden: vec![6, 5],
            version: 42,
        };
        Policy::new(meta, net).unwrap()
    }

    fn with_meta(p: &Policy, key: &str, value: Option<&str>) -> Vec<u8> {
        let (st, mut meta) = read_file(&p.to_bytes()).map(|(s, m)| (s.names().len(), m)).unwrap();
        let _ = st;
        match value {
            Some(v) => meta.insert(key.into(), v.into()),
            None => meta.remove(key),
        };
        write_tensors(&mlp_tensors(&p.net().mlp, ""), meta)
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let p = policy();
        let bytes = p.to_bytes();
        let q = Policy::from_bytes(&bytes).unwrap();
        assert_eq!(p.header(), q.header());
        let bits = |p: &Policy| p.net().mlp.params().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&p), bits(&q));
        // (File bytes themselves may differ: safetensors writes the metadata map in HashMap order.)
    }

    #[test]
    fn each_bad_file_gives_its_error() {
        let p = policy();
        let good = p.to_bytes();
        assert!(matches!(Policy::from_bytes(b"hello"), Err(Error::NotSafetensors(_))));
        assert!(matches!(Policy::from_bytes(&[]), Err(Error::NotSafetensors(_))));
        // Every truncation fails cleanly.
        for cut in 0..good.len() {
            assert!(Policy::from_bytes(&good[..cut]).is_err(), "cut {cut}");
        }
        // Random bytes, and random bytes behind a plausible header length.
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        for len in [1usize, 8, 9, 64, 1000] {
            for _ in 0..50 {
                let mut b = vec![0u8; len];
                rng.fill_bytes(&mut b);
                if len > 8 && rng.gen_bool(0.5) {
                    b[..8].copy_from_slice(&((len - 8) as u64).to_le_bytes());
                }
                assert!(Policy::from_bytes(&b).is_err());
            }
        }
        // Flipped bytes anywhere: error or a valid policy, never a panic.
        for i in 0..good.len() {
            let mut b = good.clone();
            b[i] ^= 0x5a;
            let _ = Policy::from_bytes(&b);
        }
        let e = Policy::from_bytes(&with_meta(&p, "format", Some("other"))).unwrap_err();
        assert!(matches!(e, Error::WrongFormat { .. }), "{e}");
        let e = Policy::from_bytes(&with_meta(&p, "format", None)).unwrap_err();
        assert!(e.to_string().contains("missing"), "{e}");
        let e = Policy::from_bytes(&with_meta(&p, "format_version", Some("2"))).unwrap_err();
        assert_eq!(e.to_string(), "unknown format_version \"2\" (this build reads 1)");
        let e = Policy::from_bytes(&with_meta(&p, "agent", Some("\"one\""))).unwrap_err();
        assert!(e.to_string().starts_with("metadata field \"agent\""), "{e}");
        let e = Policy::from_bytes(&with_meta(&p, "task", None)).unwrap_err();
        assert!(e.to_string().contains("\"task\": missing"), "{e}");
        let e = Policy::from_bytes(&with_meta(&p, "obs_dim", Some("4"))).unwrap_err();
        assert!(e.to_string().contains("l0.weight") && e.to_string().contains("obs_dim 4"), "{e}");
        let e = Policy::from_bytes(&with_meta(&p, "hidden", Some("[6,5,4]"))).unwrap_err();
        assert!(matches!(e, Error::MissingTensor { ref name } if name == "l2.bias") || matches!(e, Error::Tensor { .. }), "{e}");
        let e = Policy::from_bytes(&with_meta(&p, "action_low", Some("[0.0]"))).unwrap_err();
        assert!(e.to_string().contains("act_dim = 2"), "{e}");
        let e = Policy::from_bytes(&with_meta(&p, "action_low", Some("[2.0, 0.1]"))).unwrap_err();
        assert!(matches!(e, Error::BadBox { index: 0, .. }), "{e}");
        // Missing and mis-shaped tensors.
        let (_, meta) = read_file(&good).unwrap();
        let mut ts = mlp_tensors(&p.net().mlp, "");
        ts.remove(1);
        let e = Policy::from_bytes(&write_tensors(&ts, meta.clone())).unwrap_err();
        assert_eq!(e.to_string(), "missing tensor \"l0.bias\"");
        let mut ts = mlp_tensors(&p.net().mlp, "");
        ts[2] = ("l1.weight".into(), vec![6, 5], ts[2].2.clone());
        let e = Policy::from_bytes(&write_tensors(&ts, meta)).unwrap_err();
        assert!(e.to_string().contains("\"l1.weight\": expected F32 [5, 6]"), "{e}");
    }
}
