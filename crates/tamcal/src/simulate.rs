//! The paper's sensor error model (Eq. 13), `Bs = N·S·(Bg + z) + η`, with Table 1 as the
//! default sensor.

use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::linalg::{mul_vec, norm, Mat3, Vec3};

/// Field strength at which the cubic non-linearity is defined, so that `k3` describes the
/// sensor and not the field it happens to be in.
pub const NONLINEAR_REFERENCE_FIELD: f64 = 50_000.0;

/// A simulated sensor: its parameters, independent of the field and of the attitudes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sensor {
    /// Zero offset z.
    pub offset: Vec3,
    /// Diagonal of the scale-factor matrix S.
    pub scale: Vec3,
    /// Upper off-diagonal entries of N: (xy, xz, yz); N has ones on its diagonal.
    pub nonorthogonality: Vec3,
    /// Standard deviation of the per-axis noise η.
    pub noise: f64,
    /// Per-axis cubic error coefficient: adds `k3·F·(Bg/F)³`, F = 50 000.
    pub k3: f64,
}

impl Default for Sensor {
    /// Table 1 of the paper, with σ = 1 nT.
    fn default() -> Self {
        Sensor {
            offset: [40.0, -9.0, 194.0],
            scale: [1.005, 1.005, 0.999],
            nonorthogonality: [-0.0088, -0.0031, 0.0171],
            noise: 1.0,
            k3: 0.0,
        }
    }
}

impl Sensor {
    /// N·S as a matrix.
    pub fn gain(&self) -> Mat3 {
        let [xy, xz, yz] = self.nonorthogonality;
        let n = [[1.0, xy, xz], [0.0, 1.0, yz], [0.0, 0.0, 1.0]];
        let mut m = [[0.0; 3]; 3];
        for (i, row) in m.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = n[i][j] * self.scale[j];
            }
        }
        m
    }

    /// The noise-free reading of true field `bg`.
    pub fn read(&self, bg: &Vec3) -> Vec3 {
        let f = NONLINEAR_REFERENCE_FIELD;
        let h: Vec3 =
            std::array::from_fn(|i| bg[i] + self.k3 * f * (bg[i] / f).powi(3) + self.offset[i]);
        mul_vec(&self.gain(), &h)
    }
}

/// The field the sensor is rotated in.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Field {
    Constant(f64),
    /// A different strength on every row, uniform in [lo, hi].
    Uniform(f64, f64),
}

/// One simulated reading.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub measured: Vec3,
    pub reference: f64,
    pub truth: Vec3,
}

/// `samples` readings of `sensor` in `field` at attitudes uniform on the sphere. The
/// attitudes and the noise depend on `seed` only, and the field strengths of
/// [`Field::Uniform`] come from their own stream, so that the same seed gives the same
/// attitudes and noise in any field.
pub fn simulate(sensor: &Sensor, field: Field, samples: usize, seed: u64) -> Vec<Sample> {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut field_rng = StdRng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    (0..samples)
        .map(|_| {
            let dir = loop {
                let v: Vec3 = std::array::from_fn(|_| rng.sample(StandardNormal));
                let n = norm(&v);
                if n > 1e-9 {
                    break v.map(|c| c / n);
                }
            };
            let noise: Vec3 =
                std::array::from_fn(|_| sensor.noise * rng.sample::<f64, _>(StandardNormal));
            let strength = match field {
                Field::Constant(f) => f,
                Field::Uniform(lo, hi) => {
                    if hi > lo {
                        field_rng.random_range(lo..hi)
                    } else {
                        lo
                    }
                }
            };
            let truth = dir.map(|c| c * strength);
            let clean = sensor.read(&truth);
            Sample {
                measured: std::array::from_fn(|i| clean[i] + noise[i]),
                reference: strength,
                truth,
            }
        })
        .collect()
}

/// `samples` readings of `sensor` in a field of `strength` as it is turned along a slow
/// spiral from one pole to the other in `turns` turns, as a logger records a hand-turned
/// sensor; its noise is AR(1) on each axis, eᵢ = ρeᵢ₋₁ + √(1 − ρ²)zᵢ, of standard
/// deviation `sensor.noise`, so that neighbouring rows share it as they do in a recording
/// taken faster than the noise changes. The rows of [`simulate`] are independent in
/// every respect; these are not, and are what the allowances for correlated rows are
/// measured on. The noise is drawn from `rng`, three numbers per row.
pub fn along_spiral(
    sensor: &Sensor,
    strength: f64,
    samples: usize,
    turns: f64,
    rho: f64,
    rng: &mut StdRng,
) -> Vec<Sample> {
    let innovation = (1.0 - rho * rho).sqrt();
    let mut e = [0.0f64; 3];
    (0..samples)
        .map(|t| {
            let s = (t as f64 + 0.5) / samples as f64;
            let z = 1.0 - 2.0 * s;
            let r = (1.0 - z * z).sqrt();
            let phi = 2.0 * std::f64::consts::PI * turns * s;
            let truth = [
                strength * r * phi.cos(),
                strength * r * phi.sin(),
                strength * z,
            ];
            let clean = sensor.read(&truth);
            let measured = std::array::from_fn(|a| {
                let z: f64 = rng.sample(StandardNormal);
                e[a] = rho * e[a] + innovation * z;
                clean[a] + sensor.noise * e[a]
            });
            Sample {
                measured,
                reference: strength,
                truth,
            }
        })
        .collect()
}

/// The samples as CSV text: `bx,by,bz,b_ref,tx,ty,tz`, after a `#` line saying what made them.
pub fn to_csv(samples: &[Sample], comment: &str) -> String {
    let mut s = String::with_capacity(samples.len() * 96 + 128);
    s.push_str("# ");
    s.push_str(&comment.replace('\n', " "));
    s.push_str("\nbx,by,bz,b_ref,tx,ty,tz\n");
    for x in samples {
        use std::fmt::Write;
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{}",
            x.measured[0],
            x.measured[1],
            x.measured[2],
            x.reference,
            x.truth[0],
            x.truth[1],
            x.truth[2]
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_free_reading_follows_equation_13() {
        let s = Sensor::default();
        // Bg along x: N·S·(Bg + z) = N·(1.005·50040, 1.005·(−9), 0.999·194).
        let r = s.read(&[50_000.0, 0.0, 0.0]);
        let h = [1.005 * 50_040.0, 1.005 * -9.0, 0.999 * 194.0];
        let expect = [
            h[0] - 0.0088 * h[1] - 0.0031 * h[2],
            h[1] + 0.0171 * h[2],
            h[2],
        ];
        for i in 0..3 {
            assert!((r[i] - expect[i]).abs() < 1e-9);
        }
    }

    #[test]
    fn same_seed_same_attitudes_in_any_field() {
        let s = Sensor::default();
        let a = simulate(&s, Field::Constant(50_000.0), 50, 3);
        let b = simulate(&s, Field::Uniform(45_000.0, 55_000.0), 50, 3);
        for (x, y) in a.iter().zip(&b) {
            let (na, nb) = (norm(&x.truth), norm(&y.truth));
            assert!((nb - y.reference).abs() < 1e-6);
            for i in 0..3 {
                assert!((x.truth[i] / na - y.truth[i] / nb).abs() < 1e-12);
            }
        }
        assert!(b
            .iter()
            .all(|x| (45_000.0..55_000.0).contains(&x.reference)));
        assert_eq!(a, simulate(&s, Field::Constant(50_000.0), 50, 3));
    }
}
