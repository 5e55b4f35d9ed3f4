//! The paper's sensor model (Eq. 13), Bs = N·S·(Bg + z), inverted: B̂ = S⁻¹N⁻¹Bs − z,
//! with N upper unit triangular (the rotation that magnitudes cannot see is fixed by
//! putting the x axis on the sensor's x axis and y in its x–y plane).

use serde::{Deserialize, Serialize};

use super::ellipsoid::{fit_ellipsoid, rejected};
use super::{
    check_training, Calibrator, Corrected, Correction, EllipsoidMode, Fitted, Method, Model,
    ParametricOptions, TrainingData, VectorModel,
};
use crate::error::{Error, Result};
use crate::linalg::{cholesky_upper, inverse, mul, mul_vec, norm, transpose, Mat3, Vec3};
use crate::lsq::{self, CorrelatedRows, Covariance};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Linear9Stderr {
    pub offset: Vec3,
    pub scale: Vec3,
    /// Standard errors of N's (xy, xz, yz) entries in place, zero elsewhere.
    pub nonorthogonality: Mat3,
    /// Where the residuals were correlated in row order: by how much, and whether the
    /// standard errors above come from blocks of consecutive rows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub correlated_rows: Option<CorrelatedRows>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Linear9Model {
    /// z, in the data's units (added to the true field before scaling).
    pub offset: Vec3,
    /// Diagonal of S.
    pub scale: Vec3,
    /// N: ones on the diagonal, zeros below.
    pub nonorthogonality: Mat3,
    pub stderr: Option<Linear9Stderr>,
    /// `reference`, or `unknown-field` when the magnitude was the ellipsoid's fitted F
    /// (the scale is then relative to F).
    pub mode: EllipsoidMode,
    pub field: f64,
    pub residual_rms: f64,
    /// The covariance of (z₁, z₂, z₃, s₁, s₂, s₃, N₁₂, N₁₃, N₂₃), from the fit: the
    /// standard errors above are its diagonal's roots. Absent where the fit had none,
    /// and in files written before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance: Option<Covariance>,
    /// On training rows whose residuals were correlated (its standard errors then come
    /// from blocks): the RMS of what the fit would miss on each block of consecutive rows
    /// were it fitted without the block and a margin either side
    /// ([`crate::lsq::LsqFit::held_out_rms`]). A new reading's noise in `b_std` is the
    /// larger of this and `residual_rms`. Absent on independent rows, and in files
    /// written before it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_out_rms: Option<f64>,
}

/// z (3), S's diagonal (3), N above its diagonal (3).
const PARAMETERS: usize = 9;

pub(super) fn n_matrix(p: &[f64]) -> Mat3 {
    [[1.0, p[0], p[1]], [0.0, 1.0, p[2]], [0.0, 0.0, 1.0]]
}

/// S⁻¹N⁻¹ for parameters (s₁, s₂, s₃, n_xy, n_xz, n_yz).
pub(super) fn inverse_gain(s: &[f64], n: &[f64]) -> Mat3 {
    // N⁻¹ of an upper unit triangular matrix, written out.
    let (a, b, c) = (n[0], n[1], n[2]);
    let ninv = [[1.0, -a, a * c - b], [0.0, 1.0, -c], [0.0, 0.0, 1.0]];
    std::array::from_fn(|i| std::array::from_fn(|j| ninv[i][j] / s[i]))
}

/// The gradient in (z, s, N₁₂, N₁₃, N₂₃) of a function of w = S⁻¹N⁻¹x − z whose gradient
/// in w is `dw`, at the reading x: with y = N⁻¹x, ∂wᵢ/∂zᵢ = −1, ∂wᵢ/∂sᵢ = −yᵢ/sᵢ², and
/// N⁻¹'s entries (above) give the rest.
pub(super) fn gradient_through_gain(dw: &Vec3, x: &Vec3, s: &[f64], n: &[f64]) -> [f64; 9] {
    let (a, b, c) = (n[0], n[1], n[2]);
    let y = [x[0] - a * x[1] + (a * c - b) * x[2], x[1] - c * x[2], x[2]];
    [
        -dw[0],
        -dw[1],
        -dw[2],
        -dw[0] * y[0] / (s[0] * s[0]),
        -dw[1] * y[1] / (s[1] * s[1]),
        -dw[2] * y[2] / (s[2] * s[2]),
        dw[0] * (c * x[2] - x[1]) / s[0],
        -dw[0] * x[2] / s[0],
        dw[0] * a * x[2] / s[0] - dw[1] * x[2] / s[1],
    ]
}

impl Linear9Model {
    pub fn apply(&self, r: &Vec3) -> Vec3 {
        let n = &self.nonorthogonality;
        let t = inverse_gain(&self.scale, &[n[0][1], n[0][2], n[1][2]]);
        let v = mul_vec(&t, r);
        std::array::from_fn(|i| v[i] - self.offset[i])
    }

    /// The gradient of |B̂| at a reading in the parameters of [`Linear9Model::covariance`].
    pub fn magnitude_gradient(&self, r: &Vec3) -> [f64; 9] {
        let v = self.apply(r);
        let m = norm(&v);
        let n = &self.nonorthogonality;
        gradient_through_gain(
            &v.map(|c| c / m),
            r,
            &self.scale,
            &[n[0][1], n[0][2], n[1][2]],
        )
    }
}

impl VectorModel for Linear9Model {
    /// The offset, S's diagonal and N's three entries above it (with an unknown field, F
    /// comes from an ellipsoid fit beforehand).
    fn parameter_count(&self) -> usize {
        PARAMETERS
    }

    fn field(&self) -> f64 {
        self.field
    }

    fn residual_rms(&self) -> f64 {
        self.residual_rms
    }

    /// Eq. 13 itself: N·S·(v + z).
    fn reading_at(&self, v: &Vec3) -> Vec3 {
        let scaled = std::array::from_fn(|i| self.scale[i] * (v[i] + self.offset[i]));
        mul_vec(&self.nonorthogonality, &scaled)
    }

    /// F is held: the gains carry the overall scale.
    fn relative_magnitude_variance(&self, r: &Vec3) -> Option<f64> {
        let c = self.covariance.as_ref()?;
        Some(c.variance_along(&self.magnitude_gradient(r)) / (self.field * self.field))
    }

    fn correct_vectors(&self, readings: &[Vec3]) -> Vec<Vec3> {
        readings.iter().map(|r| self.apply(r)).collect()
    }

    fn has_covariance(&self) -> bool {
        self.covariance.is_some()
    }

    fn held_out_rms(&self) -> Option<f64> {
        self.held_out_rms
    }
}

impl Correction for Linear9Model {
    fn correct(&self, readings: &[Vec3]) -> Result<Corrected> {
        Ok(Corrected::by_vector_model(self, readings))
    }
}

#[derive(Clone, Debug, Default)]
pub struct Linear9Calibrator {
    pub options: ParametricOptions,
}

pub(crate) fn fit_linear9(
    readings: &[Vec3],
    reference: Option<&[f64]>,
    robust: bool,
) -> Result<(Linear9Model, Vec<usize>)> {
    let m = readings.len();
    let ell = fit_ellipsoid(readings, reference, false, robust)?.model;
    // Start: the upper-triangular R with RᵀR = AᵀA is S⁻¹N⁻¹ up to a rotation, and z = R b.
    let a = ell.matrix;
    let r = cholesky_upper(&mul(&transpose(&a), &a)).ok_or_else(|| {
        Error::Unsupported("the readings do not determine the 9-parameter model: rotate the sensor through more attitudes".into())
    })?;
    let s0: Vec3 = std::array::from_fn(|i| 1.0 / r[i][i]);
    let sr: Mat3 = std::array::from_fn(|i| std::array::from_fn(|j| s0[i] * r[i][j]));
    let n0 =
        inverse(&sr).ok_or_else(|| Error::Unsupported("degenerate start for linear9".into()))?;
    let z0 = mul_vec(&r, &ell.offset);
    let field = ell.field;
    let refs: Vec<f64> = match reference {
        Some(r) => r.to_vec(),
        None => vec![field; m],
    };
    let x0 = vec![
        z0[0], z0[1], z0[2], s0[0], s0[1], s0[2], n0[0][1], n0[0][2], n0[1][2],
    ];
    let residuals = |p: &[f64], out: &mut [f64]| {
        let t = inverse_gain(&p[3..6], &p[6..9]);
        for (i, (x, o)) in readings.iter().zip(out.iter_mut()).enumerate() {
            let v = mul_vec(&t, x);
            *o = norm(&[v[0] - p[0], v[1] - p[1], v[2] - p[2]]) - refs[i];
        }
    };
    let zs = field.abs().max(f64::MIN_POSITIVE) * 1e-3;
    let scale = [zs, zs, zs, 1.0, 1.0, 1.0, 1e-2, 1e-2, 1e-2];
    let lsq = lsq::fit(&residuals, m, &x0, &scale, robust);
    let p = &lsq.params;
    if !p.iter().all(|v| v.is_finite()) || p[3..6].iter().any(|s| !(*s > 0.0)) {
        return Err(Error::Unsupported(
            "the 9-parameter fit did not converge: rotate the sensor through more attitudes".into(),
        ));
    }
    let se = lsq.stderr();
    let model = Linear9Model {
        offset: [p[0], p[1], p[2]],
        scale: [p[3], p[4], p[5]],
        nonorthogonality: n_matrix(&p[6..9]),
        stderr: lsq.covariance.as_ref().map(|_| Linear9Stderr {
            offset: [se[0], se[1], se[2]],
            scale: [se[3], se[4], se[5]],
            nonorthogonality: [[0.0, se[6], se[7]], [0.0, 0.0, se[8]], [0.0, 0.0, 0.0]],
            correlated_rows: lsq.correlated_rows(),
        }),
        mode: if reference.is_some() {
            EllipsoidMode::Reference
        } else {
            EllipsoidMode::UnknownField
        },
        field,
        residual_rms: lsq.residual_rms(),
        covariance: lsq.parameter_covariance(),
        held_out_rms: lsq.held_out_rms,
    };
    Ok((model, rejected(&lsq)))
}

impl Calibrator for Linear9Calibrator {
    fn method(&self) -> Method {
        Method::Linear9
    }

    fn fit(&self, data: &TrainingData) -> Result<Fitted> {
        let (coverage, warnings, low) = check_training(
            data,
            10,
            Method::Linear9,
            self.options.allow_low_coverage,
            self.options.robust,
        )?;
        debug_assert!(!low);
        let (model, rejected_rows) =
            fit_linear9(data.readings, data.reference, self.options.robust)?;
        let model = Model::Linear9(model);
        Ok(Fitted {
            notes: model.correlation_note().into_iter().collect(),
            model,
            coverage,
            warnings,
            rejected_rows,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simulate::{simulate, Field, Sensor};

    #[test]
    fn recovers_table_1_parameters() {
        let sensor = Sensor::default();
        let samples = simulate(&sensor, Field::Constant(50_000.0), 96, 1);
        let readings: Vec<Vec3> = samples.iter().map(|s| s.measured).collect();
        let refs: Vec<f64> = samples.iter().map(|s| s.reference).collect();
        let (m, _) = fit_linear9(&readings, Some(&refs), false).unwrap();
        let se = m.stderr.as_ref().unwrap();
        for i in 0..3 {
            assert!(
                (m.offset[i] - sensor.offset[i]).abs() < 2.0,
                "z{i} {}",
                m.offset[i]
            );
            assert!(
                (m.scale[i] - sensor.scale[i]).abs() < 2e-4,
                "s{i} {}",
                m.scale[i]
            );
            // The standard errors must describe the actual errors (within 4σ).
            assert!((m.offset[i] - sensor.offset[i]).abs() < 4.0 * se.offset[i]);
        }
        let n = sensor.nonorthogonality;
        let got = [
            m.nonorthogonality[0][1],
            m.nonorthogonality[0][2],
            m.nonorthogonality[1][2],
        ];
        for k in 0..3 {
            assert!((got[k] - n[k]).abs() < 2e-4, "n{k} {} vs {}", got[k], n[k]);
        }
    }
}
