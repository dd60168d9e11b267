//! Policy weights file: safetensors bytes whose tensors are the flow MLP's parameters
//! (`l{l}.weight` [out, in], `l{l}.bias` [out], F32 little-endian) and whose `__metadata__`
//! holds "format" = "macfn-policy", "format_version" = "1" and every [`PolicyMeta`] field
//! as a JSON-encoded value. Reading validates everything; a bad file is an [`Error`].

use std::collections::HashMap;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::error::{Error, Result};
use crate::flow_net::FlowNet;
use crate::mlp::Mlp;
use crate::policy::{Policy, PolicyMeta};

/// The "format" metadata value of a policy file.
pub const FORMAT: &str = "macfn-policy";
/// The weights-file format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// f32 slice to little-endian bytes.
pub(crate) fn f32_bytes(xs: &[f32]) -> Vec<u8> {
    xs.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Serialise named F32 tensors with metadata.
pub(crate) fn write_tensors(tensors: &[(String, Vec<usize>, Vec<u8>)], meta: HashMap<String, String>) -> Vec<u8> {
    let views: Vec<(String, TensorView<'_>)> =
        tensors.iter().filter_map(|(name, shape, data)| TensorView::new(Dtype::F32, shape.clone(), data).ok().map(|v| (name.clone(), v))).collect();
    debug_assert_eq!(views.len(), tensors.len(), "tensor byte lengths match their shapes by construction");
    // serialize only fails on invalid views or a header over 100 MB, neither possible here.
    safetensors::serialize(views, Some(meta)).unwrap_or_default()
}

/// Parse safetensors bytes and return (tensors, metadata map).
pub(crate) fn read_file(bytes: &[u8]) -> Result<(SafeTensors<'_>, HashMap<String, String>)> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| Error::NotSafetensors(e.to_string()))?;
    let st = SafeTensors::deserialize(bytes).map_err(|e| Error::NotSafetensors(e.to_string()))?;
    Ok((st, header.metadata().clone().unwrap_or_default()))
}

/// Check "format" and "format_version".
pub(crate) fn check_format(meta: &HashMap<String, String>, format: &'static str, version: u32) -> Result<()> {
    match meta.get("format") {
        Some(f) if f == format => {}
        Some(f) => return Err(Error::WrongFormat { expected: format, found: format!("{f:?}") }),
        None => return Err(Error::WrongFormat { expected: format, found: "missing".into() }),
    }
    match meta.get("format_version") {
        Some(v) if v.trim() == version.to_string() => Ok(()),
        Some(v) => Err(Error::FormatVersion { found: format!("{v:?}"), supported: version }),
        None => Err(Error::FormatVersion { found: "missing".into(), supported: version }),
    }
}

/// A JSON-encoded metadata field.
pub(crate) fn meta_field<T: serde::de::DeserializeOwned>(meta: &HashMap<String, String>, field: &str) -> Result<T> {
    let raw = meta.get(field).ok_or_else(|| Error::Meta { field: field.into(), value: String::new(), reason: "missing".into() })?;
    serde_json::from_str(raw).map_err(|e| Error::Meta { field: field.into(), value: raw.clone(), reason: e.to_string() })
}

/// A JSON-encoded metadata value.
pub(crate) fn json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

/// Read tensor `name` as F32 of exactly `shape`; `why` explains where the shape comes from.
pub(crate) fn read_f32(st: &SafeTensors<'_>, name: &str, shape: &[usize], why: &str) -> Result<Vec<f32>> {
    let t = st.tensor(name).map_err(|_| Error::MissingTensor { name: name.into() })?;
    if t.dtype() != Dtype::F32 || t.shape() != shape {
        return Err(Error::Tensor { name: name.into(), expected: format!("F32 {shape:?} ({why})"), got: format!("{:?} {:?}", t.dtype(), t.shape()) });
    }
    Ok(t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

/// Tensors of an MLP, with names prefixed by `prefix`.
pub(crate) fn mlp_tensors(mlp: &Mlp, prefix: &str) -> Vec<(String, Vec<usize>, Vec<u8>)> {
    mlp.tensor_layout().into_iter().map(|(name, shape, range)| (format!("{prefix}{name}"), shape, f32_bytes(&mlp.params()[range]))).collect()
}

/// Read an MLP of widths `sizes` stored under `prefix`.
pub(crate) fn read_mlp(st: &SafeTensors<'_>, prefix: &str, sizes: &[usize], why: &str) -> Result<Mlp> {
    let mut params = Vec::with_capacity(Mlp::count(sizes));
    let layout = Mlp::from_params(sizes.to_vec(), vec![0.0; Mlp::count(sizes)]).tensor_layout();
    for (name, shape, _) in layout {
        params.extend(read_f32(st, &format!("{prefix}{name}"), &shape, why)?);
    }
    Ok(Mlp::from_params(sizes.to_vec(), params))
}

impl Policy {
    /// The weights file (safetensors bytes).
    pub fn to_bytes(&self) -> Vec<u8> {
        let m = self.meta();
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("format_version".to_string(), FORMAT_VERSION.to_string());
        meta.insert("task".to_string(), json(&m.task));
        meta.insert("agent".to_string(), json(&m.agent));
        meta.insert("obs_dim".to_string(), json(&m.obs_dim));
        meta.insert("act_dim".to_string(), json(&m.act_dim));
        meta.insert("action_low".to_string(), json(&m.action_low));
        meta.insert("action_high".to_string(), json(&m.action_high));
        meta.insert("hidden".to_string(), json(&m.hidden));
        meta.insert("version".to_string(), json(&m.version));
        write_tensors(&mlp_tensors(&self.net().mlp, ""), meta)
    }

    /// Parse and validate a weights file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Policy> {
        let (st, meta) = read_file(bytes)?;
        check_format(&meta, FORMAT, FORMAT_VERSION)?;
        let m = PolicyMeta {
            format_version: FORMAT_VERSION,
            task: meta_field(&meta, "task")?,
            agent: meta_field(&meta, "agent")?,
            obs_dim: meta_field(&meta, "obs_dim")?,
            act_dim: meta_field(&meta, "act_dim")?,
            action_low: meta_field(&meta, "action_low")?,
            action_high: meta_field(&meta, "action_high")?,
            hidden: meta_field(&meta, "hidden")?,
            version: meta_field(&meta, "version")?,
        };
        if m.action_low.len() != m.act_dim || m.action_high.len() != m.act_dim {
            return Err(Error::Meta {
                field: "action_low/action_high".into(),
                value: format!("{:?} / {:?}", m.action_low, m.action_high),
                reason: format!("need act_dim = {} bounds each", m.act_dim),
            });
        }
        if m.obs_dim + m.act_dim == 0 || m.hidden.contains(&0) {
            return Err(Error::Meta { field: "hidden".into(), value: format!("{:?}", m.hidden), reason: "zero-width layer".into() });
        }
        let mut sizes = vec![m.obs_dim + m.act_dim];
        sizes.extend_from_slice(&m.hidden);
        sizes.push(1);
        let why = format!("from obs_dim {} + act_dim {}, hidden {:?}", m.obs_dim, m.act_dim, m.hidden);
        let mlp = read_mlp(&st, "", &sizes, &why)?;
        let expected = 2 * (sizes.len() - 1);
        if st.len() != expected {
            let extra = st.names().into_iter().find(|n| !n.starts_with('l')).unwrap_or("?").to_string();
            return Err(Error::Tensor { name: extra, expected: format!("{expected} tensors ({why})"), got: format!("{} tensors", st.len()) });
        }
        let net = FlowNet { obs_dim: m.obs_dim, act_dim: m.act_dim, mlp };
        Policy::new(m, net)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, RngCore, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn policy() -> Policy {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let net = FlowNet::new(3, 2, &[6, 5], &mut rng);
        let meta = PolicyMeta {
            format_version: FORMAT_VERSION,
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
        assert_eq!(p.meta(), q.meta());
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
