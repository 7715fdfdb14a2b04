//! Versioned safetensors files. Safetensors writes its metadata map in hash order; we rewrite
//! the header with sorted keys so that the same content always gives the same bytes.

pub mod demos;
pub mod policy;
pub mod record;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use std::collections::HashMap;

/// Serialises f32 tensors and string metadata with a canonical (sorted) header.
pub fn write_f32_tensors(
    tensors: &[(&str, Vec<usize>, &[f32])],
    metadata: &[(&str, String)],
) -> Result<Vec<u8>, safetensors::SafeTensorError> {
    let bytes: Vec<Vec<u8>> =
        tensors.iter().map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect()).collect();
    let views = tensors
        .iter()
        .zip(&bytes)
        .map(|((name, shape, _), b)| Ok((*name, TensorView::new(Dtype::F32, shape.clone(), b)?)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()?;
    let meta: HashMap<String, String> = metadata.iter().map(|(k, v)| (k.to_string(), v.clone())).collect();
    let raw = safetensors::serialize(views, Some(meta))?;
    Ok(canonical_header(raw))
}

/// Re-emits the JSON header with its keys sorted (serde_json's map is ordered), padded to the
/// same length, so the byte layout no longer depends on hash-map iteration order.
fn canonical_header(mut raw: Vec<u8>) -> Vec<u8> {
    let n = u64::from_le_bytes(raw[..8].try_into().expect("8-byte length prefix")) as usize;
    let header = &raw[8..8 + n];
    let Ok(value) = serde_json::from_slice::<serde_json::Value>(header) else { return raw };
    let Ok(mut sorted) = serde_json::to_vec(&value) else { return raw };
    if sorted.len() > n {
        return raw;
    }
    sorted.resize(n, b' ');
    raw[8..8 + n].copy_from_slice(&sorted);
    raw
}

/// Parses a safetensors file and its metadata map (empty when absent).
pub(crate) fn open(bytes: &[u8]) -> Result<(SafeTensors<'_>, HashMap<String, String>), String> {
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| e.to_string())?;
    let st = SafeTensors::deserialize(bytes).map_err(|e| e.to_string())?;
    Ok((st, meta.metadata().clone().unwrap_or_default()))
}

/// Says, for people, what a file's metadata names instead of the `expected` format: the
/// other acssil file it is, a format of someone else's, or nothing.
pub fn foreign_format(expected: &str, found: Option<&str>) -> String {
    let kind = |format: &str| match format {
        "acssil-demos" => Some("a demo file"),
        "acssil-policy" => Some("a policy file"),
        "acssil-checkpoint" => Some("a training checkpoint"),
        "acssil-surrol-record" => Some("a SurRoL recording"),
        _ => None,
    };
    match found {
        None => format!("its metadata has no 'format' entry (an acssil file says \"{expected}\")"),
        Some(f) => match kind(f) {
            Some(k) => format!("it is {k} (format \"{f}\"), expected \"{expected}\""),
            None => format!("its metadata names the format \"{f}\", expected \"{expected}\""),
        },
    }
}

/// The task a file's metadata names, if it is a safetensors file that names one.
pub fn named_task(bytes: &[u8]) -> Option<crate::env::Task> {
    open(bytes).ok()?.1.get("task")?.parse().ok()
}

/// Why a file's metadata does not name the expected kind of file.
pub(crate) enum HeaderProblem {
    Format(Option<String>),
    Version(String),
    Task(String),
}

/// The checks every acssil file gets: its format name, its format version, its task.
pub(crate) fn check_header(
    md: &HashMap<String, String>,
    format: &str,
    version: u32,
    task: crate::env::Task,
) -> Result<(), HeaderProblem> {
    let found = md.get("format").cloned();
    if found.as_deref() != Some(format) {
        return Err(HeaderProblem::Format(found));
    }
    let v = md.get("format_version").cloned().unwrap_or_default();
    if v != version.to_string() {
        return Err(HeaderProblem::Version(v));
    }
    let t = md.get("task").cloned().unwrap_or_default();
    if t != task.name() {
        return Err(HeaderProblem::Task(t));
    }
    Ok(())
}

/// Reads a tensor's f32 values, checking its dtype, its shape and that every value is finite.
pub fn read_f32(st: &SafeTensors<'_>, name: &str, expected_shape: &[usize]) -> Result<Vec<f32>, TensorError> {
    let view = st.tensor(name).map_err(|_| TensorError::Missing(name.to_string()))?;
    if view.dtype() != Dtype::F32 {
        return Err(TensorError::Dtype { name: name.to_string(), found: format!("{:?}", view.dtype()) });
    }
    if view.shape() != expected_shape {
        return Err(TensorError::Shape {
            name: name.to_string(),
            expected: expected_shape.to_vec(),
            found: view.shape().to_vec(),
        });
    }
    let values: Vec<f32> =
        view.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4-byte chunk"))).collect();
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(TensorError::NotFinite { name: name.to_string(), index: i });
    }
    Ok(values)
}

/// What can be wrong with one tensor.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TensorError {
    #[error("tensor '{0}' is missing")]
    Missing(String),
    #[error("tensor '{name}' has dtype {found}, expected F32")]
    Dtype { name: String, found: String },
    #[error("tensor '{name}' has shape {found:?}, expected {expected:?}")]
    Shape { name: String, expected: Vec<usize>, found: Vec<usize> },
    #[error("tensor '{name}' holds a NaN or infinite value at flat index {index}")]
    NotFinite { name: String, index: usize },
}
