//! Exact Gaussian process regression.
//!
//! - [`Kernel`]: covariance functions with hyperparameters in log space (θ), bounds, and
//!   analytic gradients; sums and products; a short text form (`"rbf+linear"`).
//! - [`GaussianProcess::fit`]: K + σn²I factorised by Cholesky (the crate's own
//!   register-blocked routines up to 200 points, faer above), jitter added in
//!   growing steps when that fails, hyperparameters by maximising the log marginal
//!   likelihood with bounded L-BFGS ([`optimize`]) from data-driven starts plus seeded
//!   random restarts.
//! - Prediction of mean, variance and full covariance, in parallel batches; closed-form
//!   leave-one-out predictions of the training targets
//!   ([`GaussianProcess::leave_one_out`]).
//! - [`SparseGp`]: Titsias' variational sparse GP with m inducing points, O(nm²) time
//!   and O(nm) memory, for data too large for the exact fit; the inducing points are
//!   chosen by k-means++ and can also be optimised ([`SparseSettings`]).
//! - Input scaling and target normalisation fitted on the training data and kept with
//!   the model; the whole model serialises to JSON and predicts the same numbers after.
//!
//! ```
//! use gp::{GaussianProcess, GpSettings, Inputs, Kernel};
//! let x = Inputs::from_rows(&[[0.0], [0.5], [1.0], [1.5], [2.0]]);
//! let y: Vec<f64> = (0..5).map(|i| (i as f64 * 0.5).sin()).collect();
//! let settings = GpSettings { kernel: Kernel::from_spec("rbf")?, ..GpSettings::default() };
//! let model = GaussianProcess::fit(&x, &y, &settings)?;
//! let p = model.predict(&Inputs::from_rows(&[[0.75]]), true)?;
//! assert!((p.mean[0] - 0.75f64.sin()).abs() < 0.05);
//! assert!(p.variance.unwrap()[0] >= 0.0);
//! # Ok::<(), gp::GpError>(())
//! ```

mod dense;
mod kernel;
mod model;
pub mod optimize;
mod pairs;
mod scaling;
mod sparse;

pub use kernel::{Hyperparameter, Kernel, MaternNu};
pub use model::{
    median_pairwise_distance, GaussianProcess, GpSettings, NoiseVariance, OptimizationReport,
    Prediction, SmootherResidual,
};
pub use optimize::{LbfgsbSettings, Termination};
pub use scaling::{InputScaler, InputScaling};
pub use sparse::{kmeans_pp, InducingOptimization, SparseGp, SparseSettings, KMM_JITTER};

use serde::{Deserialize, Serialize};

/// Errors of fitting and prediction.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GpError {
    #[error("no training points")]
    Empty,
    #[error("points have {got} coordinates, expected {expected}")]
    DimensionMismatch { expected: usize, got: usize },
    #[error("{inputs} input points but {targets} targets")]
    LengthMismatch { inputs: usize, targets: usize },
    #[error("{what} {index} is not a finite number")]
    NonFinite { what: &'static str, index: usize },
    #[error(
        "the kernel matrix is not positive definite even with jitter {jitter:e} on its diagonal"
    )]
    NotPositiveDefinite { jitter: f64 },
    #[error("unknown kernel `{name}` in `{spec}`: use rbf, rbf-ard, matern12, matern32, matern52, rq, gamma-exp, linear, poly2 … poly9, const, white, joined by + and *")]
    UnknownKernel { name: String, spec: String },
    #[error("every one of the {starts} optimiser starts failed to evaluate the likelihood")]
    OptimisationFailed { starts: usize },
    #[error("theta has {got} values, the model has {expected} hyperparameters")]
    ThetaLength { expected: usize, got: usize },
    #[error("invalid settings: {0}")]
    InvalidSettings(String),
}

/// Points in a d-dimensional input space, stored row by row.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Inputs {
    dim: usize,
    values: Vec<f64>,
}

impl Inputs {
    /// `values` holds the points one after the other, `dim` numbers each.
    pub fn new(values: Vec<f64>, dim: usize) -> Result<Self, GpError> {
        if dim == 0 || !values.len().is_multiple_of(dim) {
            return Err(GpError::DimensionMismatch {
                expected: dim,
                got: values.len(),
            });
        }
        Ok(Self { dim, values })
    }

    pub fn from_rows<R: AsRef<[f64]>>(rows: &[R]) -> Self {
        let dim = rows.first().map_or(1, |r| r.as_ref().len());
        let mut values = Vec::with_capacity(rows.len() * dim);
        for r in rows {
            assert_eq!(r.as_ref().len(), dim, "rows of different lengths");
            values.extend_from_slice(r.as_ref());
        }
        Self { dim, values }
    }

    pub fn len(&self) -> usize {
        self.values.len() / self.dim
    }
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }
    pub fn dim(&self) -> usize {
        self.dim
    }
    pub fn row(&self, i: usize) -> &[f64] {
        &self.values[i * self.dim..(i + 1) * self.dim]
    }
    pub fn values(&self) -> &[f64] {
        &self.values
    }
    /// The points at `indices`, in that order.
    pub fn select(&self, indices: &[usize]) -> Inputs {
        let mut values = Vec::with_capacity(indices.len() * self.dim);
        for &i in indices {
            values.extend_from_slice(self.row(i));
        }
        Inputs {
            dim: self.dim,
            values,
        }
    }

    pub(crate) fn check_finite(&self) -> Result<(), GpError> {
        match self.values.iter().position(|v| !v.is_finite()) {
            Some(i) => Err(GpError::NonFinite {
                what: "input point",
                index: i / self.dim,
            }),
            None => Ok(()),
        }
    }
}
