//! Covariance functions with hyperparameters in log space and analytic gradients.
//!
//! Every hyperparameter is stored in its natural units (a length scale, a variance) with
//! bounds, and exposed to the optimiser as θ = ln(value), as scikit-learn does: the
//! likelihood surface is far better conditioned in log space, and positivity is free.
//! A kernel evaluates one pair of points together with ∂k/∂θ, so that kernel matrices,
//! their gradients and the likelihood's gradient contraction are all built from one
//! definition and can be checked against finite differences in one place.

use faer::Mat;
use serde::{Deserialize, Serialize};

use crate::{GpError, Inputs};

/// One positive hyperparameter: its value and the closed interval it may take.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Hyperparameter {
    pub value: f64,
    pub bounds: (f64, f64),
}

impl Hyperparameter {
    pub fn new(value: f64, bounds: (f64, f64)) -> Self {
        Self { value, bounds }
    }
    fn theta(&self) -> f64 {
        self.value.ln()
    }
    fn log_bounds(&self) -> (f64, f64) {
        (self.bounds.0.ln(), self.bounds.1.ln())
    }
}

/// Smoothness of a Matérn kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum MaternNu {
    /// ν = 1/2, the exponential kernel.
    Half,
    /// ν = 3/2.
    ThreeHalves,
    /// ν = 5/2.
    FiveHalves,
}

const LENGTH_BOUNDS: (f64, f64) = (1e-3, 1e3);
const VARIANCE_BOUNDS: (f64, f64) = (1e-5, 1e5);

/// A covariance function k(x, x').
///
/// Build one from a short description with [`Kernel::from_spec`]:
/// ```
/// let k = gp::Kernel::from_spec("rbf+linear").unwrap();
/// assert_eq!(k.spec(), "const*rbf+const*linear");
/// assert_eq!(k.n_params(), 4);
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kernel {
    /// k = c.
    Constant {
        value: Hyperparameter,
    },
    /// k = exp(−r²/2ℓ²), one length scale.
    Rbf {
        length: Hyperparameter,
    },
    /// k = exp(−½ Σ (dᵢ/ℓᵢ)²), one length scale per input dimension. An empty list is
    /// filled with one entry per dimension by [`Kernel::for_input_dim`].
    RbfArd {
        lengths: Vec<Hyperparameter>,
    },
    /// Matérn kernel of smoothness ν ∈ {1/2, 3/2, 5/2}.
    Matern {
        nu: MaternNu,
        length: Hyperparameter,
    },
    /// k = (1 + r²/(2αℓ²))^(−α).
    RationalQuadratic {
        length: Hyperparameter,
        alpha: Hyperparameter,
    },
    /// k = exp(−(r/ℓ)^γ), 0 < γ ≤ 2 (the "power exponential" kernel).
    GammaExponential {
        length: Hyperparameter,
        gamma: Hyperparameter,
    },
    /// k = σ0² + x·x'.
    Linear {
        sigma0_sq: Hyperparameter,
    },
    /// k = (x·x')^degree, the homogeneous polynomial kernel: Bayesian regression on
    /// the monomials of the inputs of that degree. On the unit sphere it spans the
    /// spherical harmonics of degree `degree`, `degree − 2`, …, and nothing finer. It
    /// has no hyperparameter of its own (its amplitude is its `const` factor's); the
    /// inhomogeneous (σ0² + x·x')^d is a sum of these and lower degrees, each with its
    /// own amplitude, e.g. `poly3+poly2+linear`.
    Polynomial {
        degree: u32,
    },
    /// k = σ² where the two points are the same training point, else 0.
    White {
        noise: Hyperparameter,
    },
    Sum(Box<Kernel>, Box<Kernel>),
    Product(Box<Kernel>, Box<Kernel>),
}

/// e^(−x) for x ≥ 0 (and moderately negative x), flushed to zero below e^(−700) ≈
/// 1e-304: left alone, values between e^(−745) and e^(−708) come out subnormal, and
/// arithmetic on subnormals is ~100× slower (it made the sparse gradient pass 8× slower
/// when a trial length scale was short).
///
/// Written out rather than calling `f64::exp` so that loops over many pairs are
/// vectorised: libm's exp is an opaque call per number, and was a quarter of a
/// likelihood evaluation at n = 96. The method is the usual one: x = k·ln 2 + r with
/// |r| ≤ ½ ln 2, e^r by its Taylor series to degree 13 (truncation below 1e-17
/// relative), and 2^k put in the exponent bits. A test holds it within 2 ulp of
/// `f64::exp` over [−50, 700].
#[inline(always)]
pub(crate) fn exp_neg(x: f64) -> f64 {
    // Rounds to the nearest integer by the 1.5·2⁵² trick, which vectorises where
    // `round` does not.
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    // ln 2 split so that k·LN2_HI is exact for |k| < 2¹¹ (fdlibm's constants).
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // Not `min`, which would turn NaN into 709.
    let z = if -x > 709.0 { 709.0 } else { -x };
    let shifted = z * std::f64::consts::LOG2_E + SHIFT;
    let k = shifted - SHIFT;
    let r = (z - k * LN2_HI) - k * LN2_LO;
    let mut p: f64 = 1.0 / 6_227_020_800.0;
    for c in [
        1.0 / 479_001_600.0,
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        // A fused multiply-add where the CPU has one (this workspace builds for the host
        // CPU); without it `mul_add` would be a slow library call.
        p = if cfg!(target_feature = "fma") {
            p.mul_add(r, c)
        } else {
            p * r + c
        };
    }
    // k sits in the low bits of `shifted`: integer arithmetic on them, unlike `as i64`,
    // vectorises.
    let scale = f64::from_bits(
        shifted
            .to_bits()
            .wrapping_sub(SHIFT.to_bits())
            .wrapping_add(1023)
            << 52,
    );
    if x > 700.0 {
        0.0
    } else {
        p * scale
    }
}

/// A Matérn kernel at r = distance/ℓ, and its derivative with respect to ln ℓ (for a
/// function of u = c·r, that is −u·dk/du).
#[inline(always)]
pub(crate) fn matern(nu: MaternNu, r: f64) -> (f64, f64) {
    match nu {
        MaternNu::Half => {
            let k = exp_neg(r);
            (k, r * k)
        }
        MaternNu::ThreeHalves => {
            let u = 3f64.sqrt() * r;
            let e = exp_neg(u);
            ((1.0 + u) * e, u * u * e)
        }
        MaternNu::FiveHalves => {
            let u = 5f64.sqrt() * r;
            let e = exp_neg(u);
            ((1.0 + u + u * u / 3.0) * e, u * u * (1.0 + u) / 3.0 * e)
        }
    }
}

fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

impl Kernel {
    pub fn constant(value: f64) -> Self {
        Kernel::Constant {
            value: Hyperparameter::new(value, VARIANCE_BOUNDS),
        }
    }
    pub fn rbf(length: f64) -> Self {
        Kernel::Rbf {
            length: Hyperparameter::new(length, LENGTH_BOUNDS),
        }
    }
    pub fn rbf_ard(lengths: &[f64]) -> Self {
        Kernel::RbfArd {
            lengths: lengths
                .iter()
                .map(|&l| Hyperparameter::new(l, LENGTH_BOUNDS))
                .collect(),
        }
    }
    pub fn matern(nu: MaternNu, length: f64) -> Self {
        Kernel::Matern {
            nu,
            length: Hyperparameter::new(length, LENGTH_BOUNDS),
        }
    }
    pub fn rational_quadratic(length: f64, alpha: f64) -> Self {
        Kernel::RationalQuadratic {
            length: Hyperparameter::new(length, LENGTH_BOUNDS),
            alpha: Hyperparameter::new(alpha, (1e-3, 1e3)),
        }
    }
    pub fn gamma_exponential(length: f64, gamma: f64) -> Self {
        Kernel::GammaExponential {
            length: Hyperparameter::new(length, LENGTH_BOUNDS),
            // Below ~0.1 the kernel is numerically a constant plus white noise.
            gamma: Hyperparameter::new(gamma, (0.1, 2.0)),
        }
    }
    pub fn linear(sigma0_sq: f64) -> Self {
        Kernel::Linear {
            sigma0_sq: Hyperparameter::new(sigma0_sq, VARIANCE_BOUNDS),
        }
    }
    pub fn polynomial(degree: u32) -> Self {
        Kernel::Polynomial { degree }
    }
    pub fn white(noise: f64) -> Self {
        Kernel::White {
            noise: Hyperparameter::new(noise, (1e-10, 1e5)),
        }
    }
    pub fn plus(self, other: Kernel) -> Self {
        Kernel::Sum(Box::new(self), Box::new(other))
    }
    pub fn times(self, other: Kernel) -> Self {
        Kernel::Product(Box::new(self), Box::new(other))
    }

    /// Parses a kernel description: terms joined by `+`, factors by `*`, from
    /// `rbf`, `rbf-ard`, `matern12` (or `exponential`), `matern32`, `matern52`, `rq`,
    /// `gamma-exp` (or `power-exp`), `linear`, `poly2` … `poly9` (the homogeneous
    /// polynomial kernel of that degree), `const`, `white`. A term that has no
    /// `const` factor gets one, so that every term has its own amplitude: `rbf` means
    /// `const*rbf`. Whitespace is ignored.
    pub fn from_spec(spec: &str) -> Result<Kernel, GpError> {
        let cleaned: String = spec.chars().filter(|c| !c.is_whitespace()).collect();
        let mut terms = Vec::new();
        for term in cleaned.split('+') {
            let mut factors = Vec::new();
            for name in term.split('*') {
                factors.push(Self::atom(name, spec)?);
            }
            let has_amplitude = factors.iter().any(|f| {
                matches!(f, Kernel::Constant { .. })
                    || matches!(f, Kernel::White { .. }) && factors.len() == 1
            });
            let mut product = if has_amplitude {
                None
            } else {
                Some(Kernel::constant(1.0))
            };
            for f in factors {
                product = Some(match product {
                    None => f,
                    Some(p) => p.times(f),
                });
            }
            terms.push(product.expect("split yields at least one factor"));
        }
        let mut iter = terms.into_iter();
        let first = iter.next().expect("split yields at least one term");
        Ok(iter.fold(first, Kernel::plus))
    }

    fn atom(name: &str, whole: &str) -> Result<Kernel, GpError> {
        Ok(match name.to_ascii_lowercase().as_str() {
            "rbf" | "se" | "gaussian" => Kernel::rbf(1.0),
            "rbf-ard" | "ard" => Kernel::RbfArd {
                lengths: Vec::new(),
            },
            "matern12" | "exponential" | "exp" => Kernel::matern(MaternNu::Half, 1.0),
            "matern32" => Kernel::matern(MaternNu::ThreeHalves, 1.0),
            "matern52" => Kernel::matern(MaternNu::FiveHalves, 1.0),
            "rq" | "rational-quadratic" => Kernel::rational_quadratic(1.0, 1.0),
            "gamma-exp" | "gammaexp" | "power-exp" | "powexp" => {
                Kernel::gamma_exponential(1.0, 1.5)
            }
            "linear" | "dot" => Kernel::linear(1.0),
            "const" | "constant" => Kernel::constant(1.0),
            "white" => Kernel::white(1e-2),
            other => match other.strip_prefix("poly").and_then(|d| d.parse().ok()) {
                Some(degree @ 2..=9) => Kernel::polynomial(degree),
                _ => {
                    return Err(GpError::UnknownKernel {
                        name: name.to_string(),
                        spec: whole.to_string(),
                    })
                }
            },
        })
    }

    /// The short description this kernel parses from (amplitudes written out).
    pub fn spec(&self) -> String {
        match self {
            Kernel::Constant { .. } => "const".into(),
            Kernel::Rbf { .. } => "rbf".into(),
            Kernel::RbfArd { .. } => "rbf-ard".into(),
            Kernel::Matern { nu, .. } => match nu {
                MaternNu::Half => "matern12".into(),
                MaternNu::ThreeHalves => "matern32".into(),
                MaternNu::FiveHalves => "matern52".into(),
            },
            Kernel::RationalQuadratic { .. } => "rq".into(),
            Kernel::GammaExponential { .. } => "gamma-exp".into(),
            Kernel::Linear { .. } => "linear".into(),
            Kernel::Polynomial { degree } => format!("poly{degree}"),
            Kernel::White { .. } => "white".into(),
            Kernel::Sum(a, b) => format!("{}+{}", a.spec(), b.spec()),
            Kernel::Product(a, b) => {
                let wrap = |k: &Kernel| match k {
                    Kernel::Sum(..) => format!("({})", k.spec()),
                    _ => k.spec(),
                };
                format!("{}*{}", wrap(a), wrap(b))
            }
        }
    }

    /// The kernel with every ARD kernel given one length scale per input dimension.
    pub fn for_input_dim(mut self, dim: usize) -> Self {
        self.visit_mut(&mut |k| {
            if let Kernel::RbfArd { lengths } = k {
                if lengths.len() != dim {
                    let template = lengths
                        .first()
                        .copied()
                        .unwrap_or(Hyperparameter::new(1.0, LENGTH_BOUNDS));
                    *lengths = vec![template; dim];
                }
            }
        });
        self
    }

    fn visit_mut(&mut self, f: &mut impl FnMut(&mut Kernel)) {
        match self {
            Kernel::Sum(a, b) | Kernel::Product(a, b) => {
                a.visit_mut(f);
                b.visit_mut(f);
            }
            other => f(other),
        }
    }

    /// Every hyperparameter with its name. The terms of a sum are named one by one, and
    /// a term with a name an earlier term has too (`rbf+linear`: both have a
    /// `const.value`) gets its number in front (`term2.const.value`), so that a name
    /// identifies one hyperparameter.
    fn params(&self) -> Vec<(String, &Hyperparameter)> {
        let mut out = Vec::new();
        for (i, term) in self.terms().into_iter().enumerate() {
            let start = out.len();
            term.collect_params("", &mut out);
            let (earlier, this) = out.split_at(start);
            if this
                .iter()
                .any(|(n, _)| earlier.iter().any(|(m, _)| m == n))
            {
                for (name, _) in &mut out[start..] {
                    *name = format!("term{}.{name}", i + 1);
                }
            }
        }
        out
    }

    /// The terms of a sum, left to right (the kernel itself if it is none).
    fn terms(&self) -> Vec<&Kernel> {
        match self {
            Kernel::Sum(a, b) => {
                let mut v = a.terms();
                v.extend(b.terms());
                v
            }
            other => vec![other],
        }
    }

    fn collect_params<'a>(&'a self, prefix: &str, out: &mut Vec<(String, &'a Hyperparameter)>) {
        let mut push = |name: &str, p: &'a Hyperparameter| {
            out.push((format!("{prefix}{name}"), p));
        };
        match self {
            Kernel::Constant { value } => push("const.value", value),
            Kernel::Rbf { length } => push("rbf.length", length),
            Kernel::RbfArd { lengths } => {
                for (i, l) in lengths.iter().enumerate() {
                    push(&format!("rbf-ard.length[{i}]"), l);
                }
            }
            Kernel::Matern { length, .. } => push(&format!("{}.length", self.spec()), length),
            Kernel::RationalQuadratic { length, alpha } => {
                push("rq.length", length);
                push("rq.alpha", alpha);
            }
            Kernel::GammaExponential { length, gamma } => {
                push("gamma-exp.length", length);
                push("gamma-exp.gamma", gamma);
            }
            Kernel::Linear { sigma0_sq } => push("linear.sigma0_sq", sigma0_sq),
            Kernel::Polynomial { .. } => {}
            Kernel::White { noise } => push("white.noise", noise),
            Kernel::Sum(a, b) | Kernel::Product(a, b) => {
                a.collect_params(prefix, out);
                b.collect_params(prefix, out);
            }
        }
    }

    fn params_mut(&mut self) -> Vec<&mut Hyperparameter> {
        match self {
            Kernel::Constant { value } => vec![value],
            Kernel::Rbf { length } | Kernel::Matern { length, .. } => vec![length],
            Kernel::RbfArd { lengths } => lengths.iter_mut().collect(),
            Kernel::RationalQuadratic { length, alpha } => vec![length, alpha],
            Kernel::GammaExponential { length, gamma } => vec![length, gamma],
            Kernel::Linear { sigma0_sq } => vec![sigma0_sq],
            Kernel::Polynomial { .. } => Vec::new(),
            Kernel::White { noise } => vec![noise],
            Kernel::Sum(a, b) | Kernel::Product(a, b) => {
                let mut v = a.params_mut();
                v.extend(b.params_mut());
                v
            }
        }
    }

    /// Number of hyperparameters (the length of θ).
    pub fn n_params(&self) -> usize {
        match self {
            Kernel::Constant { .. }
            | Kernel::Rbf { .. }
            | Kernel::Matern { .. }
            | Kernel::Linear { .. }
            | Kernel::White { .. } => 1,
            Kernel::Polynomial { .. } => 0,
            Kernel::RbfArd { lengths } => lengths.len(),
            Kernel::RationalQuadratic { .. } | Kernel::GammaExponential { .. } => 2,
            Kernel::Sum(a, b) | Kernel::Product(a, b) => a.n_params() + b.n_params(),
        }
    }

    /// Hyperparameter names, in θ order, e.g. `rbf.length`.
    pub fn param_names(&self) -> Vec<String> {
        self.params().into_iter().map(|(n, _)| n).collect()
    }

    /// Hyperparameters in their natural units, in θ order.
    pub fn param_values(&self) -> Vec<f64> {
        self.params().into_iter().map(|(_, p)| p.value).collect()
    }

    /// θ: the natural logarithm of every hyperparameter.
    pub fn theta(&self) -> Vec<f64> {
        self.params().into_iter().map(|(_, p)| p.theta()).collect()
    }

    /// Bounds of θ (log space).
    pub fn theta_bounds(&self) -> Vec<(f64, f64)> {
        self.params()
            .into_iter()
            .map(|(_, p)| p.log_bounds())
            .collect()
    }

    /// Sets θ (log space). Values are taken as given; the optimiser keeps them in bounds.
    pub fn set_theta(&mut self, theta: &[f64]) -> Result<(), GpError> {
        let mut params = self.params_mut();
        if params.len() != theta.len() {
            return Err(GpError::ThetaLength {
                expected: params.len(),
                got: theta.len(),
            });
        }
        for (p, t) in params.iter_mut().zip(theta) {
            p.value = t.exp();
        }
        Ok(())
    }

    /// Replaces the bounds of every hyperparameter whose name starts with `prefix`.
    pub fn set_bounds(&mut self, prefix: &str, bounds: (f64, f64)) {
        let names = self.param_names();
        for (p, name) in self.params_mut().into_iter().zip(names) {
            if name.starts_with(prefix) {
                p.bounds = bounds;
                p.value = p.value.clamp(bounds.0, bounds.1);
            }
        }
    }

    /// Raises the lower bound of every length scale to at least `lo` (values below it
    /// with it), for inputs on which correlations shorter than `lo` cannot be told from
    /// noise.
    pub fn bound_lengths_below(&mut self, lo: f64) {
        let names = self.param_names();
        for (p, name) in self.params_mut().into_iter().zip(names) {
            if Kernel::is_length(&name) {
                p.bounds.0 = p.bounds.0.max(lo);
                p.bounds.1 = p.bounds.1.max(p.bounds.0);
                p.value = p.value.clamp(p.bounds.0, p.bounds.1);
            }
        }
    }

    /// Whether a kernel term scales with a signal variance (a `const` factor), used to
    /// start amplitudes at the target variance.
    pub(crate) fn is_amplitude(name: &str) -> bool {
        name.ends_with("const.value")
    }

    pub(crate) fn is_length(name: &str) -> bool {
        name.contains(".length")
    }

    /// k(a, b). `same` is true only for a training point paired with itself, which is
    /// where a white-noise kernel is non-zero.
    pub fn eval(&self, a: &[f64], b: &[f64], same: bool) -> f64 {
        match self {
            Kernel::Constant { value } => value.value,
            Kernel::Rbf { length } => {
                let l = length.value;
                exp_neg(0.5 * sq_dist(a, b) / (l * l))
            }
            Kernel::RbfArd { lengths } => {
                let s: f64 = a
                    .iter()
                    .zip(b)
                    .zip(lengths)
                    .map(|((x, y), l)| {
                        let d = (x - y) / l.value;
                        d * d
                    })
                    .sum();
                exp_neg(0.5 * s)
            }
            Kernel::Matern { nu, length } => {
                let r = sq_dist(a, b).sqrt() / length.value;
                match nu {
                    MaternNu::Half => exp_neg(r),
                    MaternNu::ThreeHalves => {
                        let u = 3f64.sqrt() * r;
                        (1.0 + u) * exp_neg(u)
                    }
                    MaternNu::FiveHalves => {
                        let u = 5f64.sqrt() * r;
                        (1.0 + u + u * u / 3.0) * exp_neg(u)
                    }
                }
            }
            Kernel::RationalQuadratic { length, alpha } => {
                let (l, al) = (length.value, alpha.value);
                (1.0 + sq_dist(a, b) / (2.0 * al * l * l)).powf(-al)
            }
            Kernel::GammaExponential { length, gamma } => {
                let r = sq_dist(a, b).sqrt() / length.value;
                exp_neg(r.powf(gamma.value))
            }
            Kernel::Linear { sigma0_sq } => {
                sigma0_sq.value + a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>()
            }
            Kernel::Polynomial { degree } => a
                .iter()
                .zip(b)
                .map(|(x, y)| x * y)
                .sum::<f64>()
                .powi(*degree as i32),
            Kernel::White { noise } => {
                if same {
                    noise.value
                } else {
                    0.0
                }
            }
            Kernel::Sum(k1, k2) => k1.eval(a, b, same) + k2.eval(a, b, same),
            Kernel::Product(k1, k2) => k1.eval(a, b, same) * k2.eval(a, b, same),
        }
    }

    /// k(a, b) and ∂k/∂θ into `grad` (length [`Kernel::n_params`]).
    pub fn eval_with_gradient(&self, a: &[f64], b: &[f64], same: bool, grad: &mut [f64]) -> f64 {
        match self {
            Kernel::Constant { value } => {
                grad[0] = value.value;
                value.value
            }
            Kernel::Rbf { length } => {
                let l = length.value;
                let s = sq_dist(a, b) / (l * l);
                let k = exp_neg(0.5 * s);
                grad[0] = k * s;
                k
            }
            Kernel::RbfArd { lengths } => {
                let mut s = 0.0;
                for (i, ((x, y), l)) in a.iter().zip(b).zip(lengths).enumerate() {
                    let d = (x - y) / l.value;
                    grad[i] = d * d;
                    s += d * d;
                }
                let k = exp_neg(0.5 * s);
                for g in grad.iter_mut() {
                    *g *= k;
                }
                k
            }
            Kernel::Matern { nu, length } => {
                let (k, g) = matern(*nu, sq_dist(a, b).sqrt() / length.value);
                grad[0] = g;
                k
            }
            Kernel::RationalQuadratic { length, alpha } => {
                let (l, al) = (length.value, alpha.value);
                let t = sq_dist(a, b) / (2.0 * al * l * l);
                let base = 1.0 + t;
                let k = base.powf(-al);
                grad[0] = k * 2.0 * al * t / base;
                grad[1] = k * al * (t / base - base.ln());
                k
            }
            Kernel::GammaExponential { length, gamma } => {
                let r = sq_dist(a, b).sqrt() / length.value;
                let g = gamma.value;
                if r == 0.0 {
                    grad[0] = 0.0;
                    grad[1] = 0.0;
                    return 1.0;
                }
                let p = r.powf(g);
                let k = exp_neg(p);
                grad[0] = k * g * p;
                grad[1] = -k * p * r.ln() * g;
                k
            }
            Kernel::Linear { sigma0_sq } => {
                grad[0] = sigma0_sq.value;
                sigma0_sq.value + a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>()
            }
            Kernel::Polynomial { .. } => self.eval(a, b, same),
            Kernel::White { noise } => {
                let k = if same { noise.value } else { 0.0 };
                grad[0] = k;
                k
            }
            Kernel::Sum(k1, k2) => {
                let (g1, g2) = grad.split_at_mut(k1.n_params());
                k1.eval_with_gradient(a, b, same, g1) + k2.eval_with_gradient(a, b, same, g2)
            }
            Kernel::Product(k1, k2) => {
                let (g1, g2) = grad.split_at_mut(k1.n_params());
                let v1 = k1.eval_with_gradient(a, b, same, g1);
                let v2 = k2.eval_with_gradient(a, b, same, g2);
                for g in g1.iter_mut() {
                    *g *= v2;
                }
                for g in g2.iter_mut() {
                    *g *= v1;
                }
                v1 * v2
            }
        }
    }

    /// The kernel matrix K(X, X) of the training points (white noise on the diagonal).
    pub fn matrix(&self, x: &Inputs) -> Mat<f64> {
        let n = x.len();
        Mat::from_fn(n, n, |i, j| self.eval(x.row(i), x.row(j), i == j))
    }

    /// The cross-covariance K(A, B), with no white-noise contribution.
    pub fn cross_matrix(&self, a: &Inputs, b: &Inputs) -> Mat<f64> {
        Mat::from_fn(a.len(), b.len(), |i, j| {
            self.eval(a.row(i), b.row(j), false)
        })
    }

    /// K(X, X) and ∂K/∂θⱼ for every j: n²·(p+1) numbers, meant for tests and small n.
    /// The likelihood gradient never forms these matrices.
    pub fn matrix_with_gradient(&self, x: &Inputs) -> (Mat<f64>, Vec<Mat<f64>>) {
        let n = x.len();
        let p = self.n_params();
        let mut k = Mat::zeros(n, n);
        let mut grads = vec![Mat::zeros(n, n); p];
        let mut g = vec![0.0; p];
        for i in 0..n {
            for j in 0..n {
                k[(i, j)] = self.eval_with_gradient(x.row(i), x.row(j), i == j, &mut g);
                for (m, gv) in grads.iter_mut().zip(&g) {
                    m[(i, j)] = *gv;
                }
            }
        }
        (k, grads)
    }
}

#[cfg(test)]
mod tests {
    use super::{exp_neg, Kernel};

    #[test]
    fn bounding_lengths_below_leaves_other_hyperparameters_alone() {
        let mut k = Kernel::from_spec("const*rbf+const*matern52+rq").unwrap();
        k.set_theta(&vec![1e-3f64.ln(); k.n_params()]).unwrap();
        k.bound_lengths_below(0.1);
        for ((name, (lo, hi)), v) in k
            .param_names()
            .into_iter()
            .zip(k.theta_bounds())
            .zip(k.param_values())
        {
            if name.contains(".length") {
                assert!((lo.exp() - 0.1).abs() < 1e-15, "{name}: {lo}");
                assert!(
                    (v - 0.1).abs() < 1e-15,
                    "{name}: {v}, raised with its bound"
                );
            } else {
                assert!(lo < 0.1f64.ln(), "{name}: {lo}");
                assert!((v - 1e-3).abs() < 1e-15, "{name}: {v}, untouched");
            }
            assert!(hi > lo, "{name}");
        }
    }

    #[test]
    fn exp_neg_is_within_two_ulp_of_std() {
        let mut worst: f64 = 0.0;
        let steps = 2_000_000;
        for i in 0..=steps {
            let x = -50.0 + 750.0 * i as f64 / steps as f64;
            let want = (-x).exp();
            let got = exp_neg(x);
            let ulp = want * f64::EPSILON;
            worst = worst.max((got - want).abs() / ulp);
        }
        assert!(worst <= 2.0, "worst error {worst} ulp");
        assert_eq!(exp_neg(0.0), 1.0);
        assert_eq!(exp_neg(700.5), 0.0);
        assert_eq!(exp_neg(f64::INFINITY), 0.0);
        assert!(exp_neg(f64::NAN).is_nan());
    }
}
