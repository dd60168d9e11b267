//! The run directory's files written whole: a reader never sees half a file.

use crate::error::{Error, Result};

/// Writes `bytes` to `path` through a temporary file and a rename, so a reader
/// never sees a half-written file.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    let io = |source| Error::Io { path: path.display().to_string(), source };
    let tmp = path.with_extension(format!("{}.tmp", path.extension().and_then(|e| e.to_str()).unwrap_or("")));
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// Writes policy files as the agents load them, `<dir>/<folder>/agent_<i>.safetensors` for the
/// i-th of `files`, each atomically (`folder`: `weights`, or `untrained` for a fresh run's
/// networks before any update); returns their paths and bytes.
pub(crate) fn write_policy_files(dir: &std::path::Path, folder: &str, files: impl IntoIterator<Item = Vec<u8>>) -> Result<Vec<(std::path::PathBuf, Vec<u8>)>> {
    let folder = dir.join(folder);
    std::fs::create_dir_all(&folder).map_err(|source| Error::Io { path: folder.display().to_string(), source })?;
    files
        .into_iter()
        .enumerate()
        .map(|(i, bytes)| {
            let path = folder.join(format!("agent_{i}.safetensors"));
            write_atomic(&path, &bytes)?;
            Ok((path, bytes))
        })
        .collect()
}
