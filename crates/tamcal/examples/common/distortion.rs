//! Kinds of sensor non-linearity the simulator does not have, for the examples that
//! test methods against them.

use tamcal::linalg::mul_vec;
use tamcal::simulate::{Sample, Sensor};

pub const F: f64 = 50_000.0;

/// The true field `b` as a sensor with distortion `kind` of strength `a` takes it in,
/// before its gain (u = b/F): `cubic` adds a·F·uᵢ³ per axis (the simulator's K3),
/// `quad` a·F·uᵢ², `cross` a·F·uⱼuₖ (the other two axes), `tanh` saturates each axis
/// as s·tanh(bᵢ/s) with s = F/√a, `quint` adds a·F·uᵢ⁵, and `bump` a·F·exp(−d²/0.18)
/// along the field, d its distance from one direction; `none` leaves it.
pub fn distort(kind: &str, a: f64, b: &[f64; 3]) -> [f64; 3] {
    let u = b.map(|c| c / F);
    match kind {
        "none" => *b,
        "cubic" => std::array::from_fn(|i| b[i] + a * F * u[i].powi(3)),
        "quad" => std::array::from_fn(|i| b[i] + a * F * u[i] * u[i]),
        "cross" => [
            b[0] + a * F * u[1] * u[2],
            b[1] + a * F * u[0] * u[2],
            b[2] + a * F * u[0] * u[1],
        ],
        "tanh" => {
            let s = F / a.sqrt();
            b.map(|c| s * (c / s).tanh())
        }
        "quint" => std::array::from_fn(|i| b[i] + a * F * u[i].powi(5)),
        "bump" => {
            let d = (u[0] - 0.6).powi(2) + u[1].powi(2) + (u[2] - 0.8).powi(2);
            let g = a * F * (-d / 0.18).exp();
            std::array::from_fn(|i| b[i] + g * u[i])
        }
        other => panic!("unknown kind {other}: none, cubic, quad, cross, tanh, quint or bump"),
    }
}

/// The readings of `sensor`'s `rows` with the distortion added before its gain.
pub fn distorted_readings(sensor: &Sensor, kind: &str, a: f64, rows: &[Sample]) -> Vec<[f64; 3]> {
    let gain = sensor.gain();
    rows.iter()
        .map(|p| {
            let h = distort(kind, a, &p.truth);
            let extra = mul_vec(&gain, &std::array::from_fn(|i| h[i] - p.truth[i]));
            std::array::from_fn(|i| p.measured[i] + extra[i])
        })
        .collect()
}
