//! Every kernel's analytic θ-gradient against central finite differences.

use gp::{Inputs, Kernel};
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

const SPECS: &[&str] = &[
    "const",
    "rbf",
    "rbf-ard",
    "matern12",
    "matern32",
    "matern52",
    "rq",
    "gamma-exp",
    "linear",
    "poly2",
    "poly4",
    "white",
    "rbf+linear",
    "rbf+poly4",
    "matern32*linear",
    "rbf*rq+white",
    "rbf-ard+matern52*gamma-exp",
];

/// Central differences in log space with step h: truncation error ~h²·k'''/6 ≈ 1e-10 and
/// rounding error ~ε·k/h ≈ 1e-11, both far below the 1e-6 tolerance. Relative errors are
/// taken against max(|g|, 1e-3) so that a derivative that is zero does not divide by zero.
fn check_gradient(kernel: &Kernel, a: &[f64], b: &[f64], same: bool) {
    let p = kernel.n_params();
    let theta = kernel.theta();
    let mut grad = vec![0.0; p];
    let value = kernel.eval_with_gradient(a, b, same, &mut grad);
    assert!((value - kernel.eval(a, b, same)).abs() <= 1e-14 * value.abs().max(1.0));
    let h = 1e-5;
    for j in 0..p {
        let mut k = kernel.clone();
        let mut t = theta.clone();
        t[j] += h;
        k.set_theta(&t).unwrap();
        let up = k.eval(a, b, same);
        t[j] -= 2.0 * h;
        k.set_theta(&t).unwrap();
        let down = k.eval(a, b, same);
        let fd = (up - down) / (2.0 * h);
        let rel = (grad[j] - fd).abs() / grad[j].abs().max(1e-3);
        assert!(
            rel < 1e-6,
            "{}: ∂k/∂{} analytic {} vs finite difference {} (rel {rel:e})",
            kernel.spec(),
            kernel.param_names()[j],
            grad[j],
            fd
        );
    }
}

#[test]
fn every_kernel_gradient_matches_finite_differences() {
    let mut rng = StdRng::seed_from_u64(7);
    for spec in SPECS {
        for _ in 0..20 {
            let mut kernel = Kernel::from_spec(spec).unwrap().for_input_dim(3);
            let theta: Vec<f64> = kernel
                .theta_bounds()
                .iter()
                .map(|&(lo, hi)| {
                    rng.random_range(lo.max(-1.5)..hi.min(1.5).max(lo.max(-1.5) + 1e-9))
                })
                .collect();
            kernel.set_theta(&theta).unwrap();
            let a: Vec<f64> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
            let b: Vec<f64> = (0..3).map(|_| rng.random_range(-1.0..1.0)).collect();
            check_gradient(&kernel, &a, &b, false);
            check_gradient(&kernel, &a, &a, true);
        }
    }
}

#[test]
fn kernel_matrix_gradients_match_elementwise_ones() {
    let kernel = Kernel::from_spec("rbf-ard*rq+linear")
        .unwrap()
        .for_input_dim(2);
    let x = Inputs::from_rows(&[[0.0, 0.1], [0.4, -0.3], [1.0, 0.7], [0.2, 0.2]]);
    let (k, grads) = kernel.matrix_with_gradient(&x);
    let mut g = vec![0.0; kernel.n_params()];
    for i in 0..4 {
        for j in 0..4 {
            let v = kernel.eval_with_gradient(x.row(i), x.row(j), i == j, &mut g);
            assert_eq!(k[(i, j)], v);
            assert_eq!(k[(i, j)], k[(j, i)]);
            for (m, gv) in grads.iter().zip(&g) {
                assert_eq!(m[(i, j)], *gv);
            }
        }
    }
}

#[test]
fn specs_round_trip_and_serialise() {
    for spec in SPECS {
        let k = Kernel::from_spec(spec).unwrap().for_input_dim(3);
        let again = Kernel::from_spec(&k.spec()).unwrap().for_input_dim(3);
        assert_eq!(k.spec(), again.spec());
        let json = serde_json::to_string(&k).unwrap();
        let back: Kernel = serde_json::from_str(&json).unwrap();
        assert_eq!(k, back);
    }
    assert!(Kernel::from_spec("rbf+banana").is_err());
    // Names identify hyperparameters: a term's that an earlier term has too carry its
    // number.
    let k = Kernel::from_spec("rbf+linear+poly3+rbf").unwrap();
    assert_eq!(
        k.param_names(),
        [
            "const.value",
            "rbf.length",
            "term2.const.value",
            "term2.linear.sigma0_sq",
            "term3.const.value",
            "term4.const.value",
            "term4.rbf.length"
        ]
    );
    // Degrees 2–9 only: poly1 would be `linear` less its σ0², and higher degrees take a
    // kernel whose inputs reach a few units beyond any useful range.
    for bad in ["poly", "poly1", "poly10", "poly-2", "polyx"] {
        assert!(Kernel::from_spec(bad).is_err(), "{bad}");
    }
}

#[test]
fn closed_forms_at_known_distances() {
    // r = 1, ℓ = 1: the textbook values.
    let (a, b) = ([0.0], [1.0]);
    let rbf = Kernel::rbf(1.0);
    assert!((rbf.eval(&a, &b, false) - (-0.5f64).exp()).abs() < 1e-15);
    let m32 = Kernel::matern(gp::MaternNu::ThreeHalves, 1.0);
    let s3 = 3f64.sqrt();
    assert!((m32.eval(&a, &b, false) - (1.0 + s3) * (-s3).exp()).abs() < 1e-15);
    let m52 = Kernel::matern(gp::MaternNu::FiveHalves, 1.0);
    let s5 = 5f64.sqrt();
    assert!((m52.eval(&a, &b, false) - (1.0 + s5 + 5.0 / 3.0) * (-s5).exp()).abs() < 1e-15);
    let rq = Kernel::rational_quadratic(1.0, 2.0);
    assert!((rq.eval(&a, &b, false) - 1.25f64.powf(-2.0)).abs() < 1e-15);
    let ge = Kernel::gamma_exponential(2.0, 1.0);
    assert!((ge.eval(&a, &b, false) - (-0.5f64).exp()).abs() < 1e-15);
    let lin = Kernel::linear(0.5);
    assert!((lin.eval(&[2.0, 3.0], &[4.0, -1.0], false) - 5.5).abs() < 1e-15);
    // (2·4 − 3·1)³ = 125.
    let cubic = Kernel::polynomial(3);
    assert_eq!(cubic.eval(&[2.0, 3.0], &[4.0, -1.0], false), 125.0);
    assert_eq!(cubic.n_params(), 0);
    // A product of linear kernels with σ0² → 0 is the polynomial kernel written out.
    let mut squared = Kernel::from_spec("linear*linear").unwrap();
    squared.set_theta(&[0.0, -40.0, -40.0]).unwrap();
    let poly2 = Kernel::polynomial(2);
    let (p, q) = ([0.3, -1.2, 0.7], [1.1, 0.4, -0.9]);
    assert!((squared.eval(&p, &q, false) - poly2.eval(&p, &q, false)).abs() < 1e-15);
    // On the unit sphere, (u·u')⁴ is the zonal kernel of the harmonics of degree 4, 2
    // and 0: at u·u' = cos θ it equals their Legendre polynomials in the weights of
    // cos⁴θ = (8 P₄ + 20 P₂ + 7 P₀) / 35.
    let quartic = Kernel::polynomial(4);
    for c in [-0.9f64, -0.2, 0.0, 0.4, 1.0] {
        let (s, u) = (1.0 - c * c, [0.0, 0.0, 1.0]);
        let v = [s.sqrt(), 0.0, c];
        let p2 = (3.0 * c * c - 1.0) / 2.0;
        let p4 = (35.0 * c.powi(4) - 30.0 * c * c + 3.0) / 8.0;
        let want = (8.0 * p4 + 20.0 * p2 + 7.0) / 35.0;
        assert!((quartic.eval(&u, &v, false) - want).abs() < 1e-15, "{c}");
    }
}
