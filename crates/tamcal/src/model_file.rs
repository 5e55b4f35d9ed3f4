//! Model files: versioned JSON holding the method, its parameters, and what it was
//! trained on.

use std::ops::Range;

use serde::{Deserialize, Serialize};

use crate::calibrate::{Method, Model};
use crate::coverage::Coverage;
use crate::dataset::{Dataset, RowRange, VectorColumns};
use crate::error::{Error, Result};
use crate::linalg::Vec3;
use crate::metrics::BeforeAfter;

pub const FORMAT: &str = "tamcal-model";
pub const VERSION: u32 = 1;

/// What the model was trained on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingSummary {
    pub source: String,
    pub rows: usize,
    pub row_range: String,
    /// `column b_ref`, `constant F` (from `--field`), or `none` (unknown constant fitted).
    pub reference: String,
    /// The reference column's name, which `evaluate` and `report` then look for too.
    /// Absent in files written before tamcal read other reference columns.
    #[serde(default)]
    pub reference_column: Option<String>,
    pub reference_min: Option<f64>,
    pub reference_max: Option<f64>,
    /// The smallest and largest |Bs| of the training rows as read, which `apply`,
    /// `evaluate` and `report` hold new readings against (absent in files written before
    /// they did).
    #[serde(default)]
    pub magnitude_min: Option<f64>,
    #[serde(default)]
    pub magnitude_max: Option<f64>,
    /// [`readings_digest`] of the training rows, by which `evaluate` and `report`
    /// recognise them in a data file whatever its name (absent in files written before
    /// they did).
    #[serde(default)]
    pub readings_digest: Option<String>,
}

impl TrainingSummary {
    /// `(magnitude_min, magnitude_max)`, where the file records them.
    pub fn magnitude_range(&self) -> Option<(f64, f64)> {
        Some((self.magnitude_min?, self.magnitude_max?))
    }

    /// `(reference_min, reference_max)`, where the model was fitted against a reference.
    pub fn reference_range(&self) -> Option<(f64, f64)> {
        Some((self.reference_min?, self.reference_max?))
    }

    /// Where the model's training rows are in `ds`: at `row_range`, if the readings
    /// there are the ones the model was fitted on. A file without a digest falls back
    /// on the file's name, as typed.
    pub fn rows_in(&self, ds: &Dataset) -> Option<Range<usize>> {
        let range: RowRange = self.row_range.parse().ok()?;
        let rows = range.resolve(ds.len(), &ds.path).ok()?;
        let same = match &self.readings_digest {
            Some(digest) => *digest == readings_digest(&ds.readings[rows.clone()]),
            None => self.source == ds.path,
        };
        same.then_some(rows)
    }
}

/// A fingerprint of readings, in order: FNV-1a (64 bits) of their values' bits. It
/// tells the training rows from other rows, not a deliberate forgery.
pub fn readings_digest(readings: &[Vec3]) -> String {
    let bytes = readings
        .iter()
        .flatten()
        .flat_map(|v| v.to_bits().to_le_bytes());
    format!("fnv1a64:{:016x}", fnv1a64(bytes))
}

fn fnv1a64(bytes: impl IntoIterator<Item = u8>) -> u64 {
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    bytes.into_iter().fold(0xcbf2_9ce4_8422_2325, |hash, byte| {
        (hash ^ u64::from(byte)).wrapping_mul(PRIME)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a64_gives_the_published_test_vectors() {
        // From the FNV reference's test suite (and a Python one-liner of the same
        // definition).
        assert_eq!(fnv1a64(*b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(*b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a64(*b"foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn the_digest_tells_the_training_rows_from_any_other() {
        let rows = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]];
        let digest = readings_digest(&rows);
        assert_eq!(digest, readings_digest(&rows.clone()));
        // One bit of one value, the rows' order, or one row fewer.
        let nudged = [[1.0, 2.0, f64::from_bits(3.0f64.to_bits() + 1)], rows[1]];
        for other in [&nudged[..], &[rows[1], rows[0]], &rows[..1]] {
            assert_ne!(digest, readings_digest(other), "{other:?}");
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ModelFile {
    pub format: String,
    pub version: u32,
    pub tamcal_version: String,
    pub method: Method,
    pub kernel: Option<String>,
    /// The vector columns the model reads.
    pub input_columns: VectorColumns,
    pub training: TrainingSummary,
    pub coverage: Coverage,
    /// Metrics on the training rows (absent without a reference).
    pub training_metrics: Option<BeforeAfter>,
    pub log_marginal_likelihood: Option<f64>,
    pub warnings: Vec<String>,
    /// Rows of the training file (0-based data rows) that `--robust` set aside.
    pub rejected_rows: Vec<usize>,
    pub params: serde_json::Value,
}

impl ModelFile {
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("model files serialise")
    }

    /// Reads a model file's text; `path` is for messages.
    pub fn from_json(text: &str, path: &str) -> Result<(ModelFile, Model)> {
        let err = |message: String| Error::Model {
            path: path.to_string(),
            message,
        };
        let value: serde_json::Value = serde_json::from_str(text).map_err(|e| {
            err(format!(
                "line {}, column {}: not a readable model file ({e}); was it truncated? refit with `tamcal fit`",
                e.line(),
                e.column()
            ))
        })?;
        match value.get("format").and_then(|f| f.as_str()) {
            Some(FORMAT) => {}
            Some(other) => {
                return Err(err(format!(
                    "format `{other}` is not a tamcal model (expected `{FORMAT}`)"
                )))
            }
            None => {
                return Err(err(format!(
                    "not a tamcal model: no \"format\": \"{FORMAT}\" field"
                )))
            }
        }
        match value.get("version").and_then(|v| v.as_u64()) {
            Some(v) if v == u64::from(VERSION) => {}
            Some(v) => {
                return Err(err(format!(
                    "model file version {v}; this tamcal ({}) reads version {VERSION}: refit the model with this version",
                    env!("CARGO_PKG_VERSION")
                )))
            }
            None => return Err(err("no model file version".into())),
        }
        let file: ModelFile = serde_json::from_value(value).map_err(|e| err(format!("{e}")))?;
        let model = Model::from_params(file.method, file.params.clone()).map_err(|m| {
            err(format!(
                "{m}; was the file edited? refit it with `tamcal fit`"
            ))
        })?;
        Ok((file, model))
    }

    pub fn load(path: &str) -> Result<(ModelFile, Model)> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_json(&text, path)
    }
}
