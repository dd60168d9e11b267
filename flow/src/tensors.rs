//! Safetensors with named F32 tensors and a string `__metadata__` map: the container of every
//! file this project writes for networks (policy files of every method, learner checkpoints).
//! Writing cannot fail; reading validates every name, dtype and shape and names what is wrong.

use std::collections::HashMap;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::error::{Error, Result};
use crate::mlp::Mlp;

/// One named tensor to write: name, shape, F32 little-endian bytes.
pub type NamedTensor = (String, Vec<usize>, Vec<u8>);

/// f32 slice to little-endian bytes.
pub fn f32_bytes(xs: &[f32]) -> Vec<u8> {
    xs.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Serialises named F32 tensors with metadata.
pub fn write_tensors(tensors: &[NamedTensor], meta: HashMap<String, String>) -> Vec<u8> {
    let views: Vec<(String, TensorView<'_>)> =
        tensors.iter().filter_map(|(name, shape, data)| TensorView::new(Dtype::F32, shape.clone(), data).ok().map(|v| (name.clone(), v))).collect();
    debug_assert_eq!(views.len(), tensors.len(), "tensor byte lengths match their shapes by construction");
    // serialize only fails on invalid views or a header over 100 MB, neither possible here.
    safetensors::serialize(views, Some(meta)).unwrap_or_default()
}

/// Parses safetensors bytes: the tensors and the metadata map.
pub fn read_file(bytes: &[u8]) -> Result<(SafeTensors<'_>, HashMap<String, String>)> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| Error::NotSafetensors(e.to_string()))?;
    let st = SafeTensors::deserialize(bytes).map_err(|e| Error::NotSafetensors(e.to_string()))?;
    Ok((st, header.metadata().clone().unwrap_or_default()))
}

/// The metadata map alone (the tensors are not checked).
pub fn read_metadata(bytes: &[u8]) -> Result<HashMap<String, String>> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| Error::NotSafetensors(e.to_string()))?;
    Ok(header.metadata().clone().unwrap_or_default())
}

/// Checks the metadata's "format" and "format_version".
pub fn check_format(meta: &HashMap<String, String>, format: &'static str, version: u32) -> Result<()> {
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
pub fn meta_field<T: serde::de::DeserializeOwned>(meta: &HashMap<String, String>, field: &str) -> Result<T> {
    let raw = meta.get(field).ok_or_else(|| Error::Meta { field: field.into(), value: String::new(), reason: "missing".into() })?;
    serde_json::from_str(raw).map_err(|e| Error::Meta { field: field.into(), value: raw.clone(), reason: e.to_string() })
}

/// A metadata value as JSON.
pub fn json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

/// Tensor `name` as F32 of exactly `shape`; `why` says where the shape comes from.
pub fn read_f32(st: &SafeTensors<'_>, name: &str, shape: &[usize], why: &str) -> Result<Vec<f32>> {
    let t = st.tensor(name).map_err(|_| Error::MissingTensor { name: name.into() })?;
    if t.dtype() != Dtype::F32 || t.shape() != shape {
        return Err(Error::Tensor { name: name.into(), expected: format!("F32 {shape:?} ({why})"), got: format!("{:?} {:?}", t.dtype(), t.shape()) });
    }
    Ok(t.data().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect())
}

/// The tensors of an MLP, their names prefixed by `prefix`.
pub fn mlp_tensors(mlp: &Mlp, prefix: &str) -> Vec<NamedTensor> {
    mlp.tensor_layout().into_iter().map(|(name, shape, range)| (format!("{prefix}{name}"), shape, f32_bytes(&mlp.params()[range]))).collect()
}

/// The MLP of widths `sizes` stored under `prefix`, every parameter finite.
pub fn read_mlp(st: &SafeTensors<'_>, prefix: &str, sizes: &[usize], why: &str) -> Result<Mlp> {
    let mut params = Vec::with_capacity(Mlp::count(sizes));
    let layout = Mlp::from_params(sizes.to_vec(), vec![0.0; Mlp::count(sizes)]).tensor_layout();
    for (name, shape, _) in layout {
        let full = format!("{prefix}{name}");
        let values = read_f32(st, &full, &shape, why)?;
        if let Some(index) = values.iter().position(|x| !x.is_finite()) {
            return Err(Error::NonFinite { what: format!("tensor {full:?}"), index, value: values[index] });
        }
        params.extend(values);
    }
    Ok(Mlp::from_params(sizes.to_vec(), params))
}

/// Error unless the file holds exactly the `2 * layers` tensors of MLPs of `layers` layers in
/// all (a weight and a bias each): nothing unread rides along.
pub fn check_tensor_count(st: &SafeTensors<'_>, layers: usize, why: &str) -> Result<()> {
    let expected = 2 * layers;
    if st.len() == expected {
        return Ok(());
    }
    let mut names = st.names();
    names.sort();
    Err(Error::Tensor { name: names.join(", "), expected: format!("{expected} tensors ({why})"), got: format!("{} tensors", st.len()) })
}
