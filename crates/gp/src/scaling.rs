//! Affine input scaling fitted on the training points.

use serde::{Deserialize, Serialize};

use crate::Inputs;

/// How inputs are scaled before the kernel sees them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum InputScaling {
    None,
    /// Each coordinate to [0, 1] with the training minimum and maximum (the paper's Eq. 15).
    #[default]
    MinMax,
    /// Each coordinate to zero mean and unit standard deviation.
    Standardize,
}

/// x' = (x − offset) / scale, per coordinate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InputScaler {
    pub kind: InputScaling,
    pub offset: Vec<f64>,
    pub scale: Vec<f64>,
}

impl InputScaler {
    pub fn fit(kind: InputScaling, x: &Inputs) -> Self {
        let d = x.dim();
        let n = x.len();
        let mut offset = vec![0.0; d];
        let mut scale = vec![1.0; d];
        for j in 0..d {
            let col = (0..n).map(|i| x.row(i)[j]);
            match kind {
                InputScaling::None => {}
                InputScaling::MinMax => {
                    let (lo, hi) = col.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                        (lo.min(v), hi.max(v))
                    });
                    offset[j] = lo;
                    scale[j] = hi - lo;
                }
                InputScaling::Standardize => {
                    let mean = col.clone().sum::<f64>() / n as f64;
                    let var = col.map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
                    offset[j] = mean;
                    scale[j] = var.sqrt();
                }
            }
            // A coordinate that never varies carries no information; leave it unscaled
            // rather than divide by zero.
            if !(scale[j] > 0.0) || !scale[j].is_finite() {
                scale[j] = 1.0;
            }
        }
        Self {
            kind,
            offset,
            scale,
        }
    }

    pub fn transform(&self, x: &Inputs) -> Inputs {
        let d = x.dim();
        let mut values = x.values().to_vec();
        for row in values.chunks_mut(d) {
            for j in 0..d {
                row[j] = (row[j] - self.offset[j]) / self.scale[j];
            }
        }
        Inputs::new(values, d).expect("same shape")
    }
}
