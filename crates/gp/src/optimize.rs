//! Bound-constrained L-BFGS (projected, with a strong-Wolfe line search).
//!
//! Hyperparameter problems are small (a handful of θ) but expensive per evaluation
//! (a Cholesky each), so the method spends its effort on few evaluations: a quasi-Newton
//! direction restricted to the variables not held at a bound, and a line search that
//! brackets and interpolates rather than backtracking blindly. A variable reaches its
//! bound when the step to the box's edge already satisfies the Armijo condition. Where
//! rounding hides the last decreases, the line search goes by the slope instead
//! (approximate Wolfe conditions).

use serde::{Deserialize, Serialize};

/// Settings of [`minimize`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LbfgsbSettings {
    /// Number of correction pairs kept.
    pub memory: usize,
    pub max_iterations: usize,
    pub max_evaluations: usize,
    /// Stop when the largest projected-gradient component falls below this.
    pub gradient_tolerance: f64,
    /// Stop when an iteration lowers f by less than this, relative to max(|f|, 1).
    pub relative_tolerance: f64,
}

impl Default for LbfgsbSettings {
    fn default() -> Self {
        Self {
            memory: 10,
            max_iterations: 200,
            max_evaluations: 500,
            gradient_tolerance: 1e-5,
            // scipy's L-BFGS-B default (factr = 1e7 times machine epsilon), as
            // scikit-learn uses it: tighter only costs evaluations on a flat optimum.
            relative_tolerance: 1e7 * f64::EPSILON,
        }
    }
}

/// Why [`minimize`] stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    GradientSmall,
    NoProgress,
    MaxIterations,
    MaxEvaluations,
    LineSearchFailed,
}

/// The best point found.
#[derive(Clone, Debug, PartialEq)]
pub struct Minimum {
    pub x: Vec<f64>,
    pub value: f64,
    pub gradient: Vec<f64>,
    pub iterations: usize,
    pub evaluations: usize,
    pub termination: Termination,
}

const C1: f64 = 1e-4;
const C2: f64 = 0.9;

/// Hager and Zhang's approximate Wolfe conditions (CG_DESCENT, 2005), for where f is too
/// coarse to show a decrease: the slope along the line has fallen to
/// C2·f'(0) ≤ f'(α) ≤ (2δ − 1)·f'(0), δ = 0.1, as at the line's minimum, and f has risen
/// by no more than 1e-6·|f| (their ε). A likelihood near its optimum, with K near singular,
/// is such a function: at n = 1 000 its values scatter by 2e-4 where the last step gains
/// 5e-5, while the gradient still points the way, and the Armijo test alone rejects every
/// step there.
fn approximately_wolfe(f0: f64, slope0: f64, f: f64, slope: f64) -> bool {
    const DELTA: f64 = 0.1;
    const EPSILON: f64 = 1e-6;
    f <= f0 + EPSILON * f0.abs() && C2 * slope0 <= slope && slope <= (2.0 * DELTA - 1.0) * slope0
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Gradient components that could move the point while staying inside the box.
fn projected_gradient(x: &[f64], g: &[f64], bounds: &[(f64, f64)]) -> Vec<f64> {
    x.iter()
        .zip(g)
        .zip(bounds)
        .map(|((&xi, &gi), &(lo, hi))| {
            if (xi <= lo && gi > 0.0) || (xi >= hi && gi < 0.0) {
                0.0
            } else {
                gi
            }
        })
        .collect()
}

struct Point {
    x: Vec<f64>,
    f: f64,
    g: Vec<f64>,
}

/// Minimises `objective` within `bounds` starting from `x0` (clamped into the box).
/// `objective` returns the value and gradient, or `None` where it cannot be evaluated
/// (treated as +∞: the line search steps back). Returns `None` only if `x0` itself
/// cannot be evaluated.
pub fn minimize<F>(
    mut objective: F,
    x0: &[f64],
    bounds: &[(f64, f64)],
    settings: &LbfgsbSettings,
) -> Option<Minimum>
where
    F: FnMut(&[f64]) -> Option<(f64, Vec<f64>)>,
{
    let n = x0.len();
    let mut evaluations = 0usize;
    let mut eval = |x: &[f64], evaluations: &mut usize| -> Option<(f64, Vec<f64>)> {
        *evaluations += 1;
        objective(x).filter(|(f, g)| f.is_finite() && g.iter().all(|v| v.is_finite()))
    };
    let x: Vec<f64> = x0
        .iter()
        .zip(bounds)
        .map(|(&v, &(lo, hi))| v.clamp(lo, hi))
        .collect();
    let (f, g) = eval(&x, &mut evaluations)?;
    let mut current = Point { x, f, g };
    let mut s_hist: Vec<Vec<f64>> = Vec::new();
    let mut y_hist: Vec<Vec<f64>> = Vec::new();
    let mut termination = Termination::MaxIterations;
    let mut iterations = 0;

    while iterations < settings.max_iterations {
        let pg = projected_gradient(&current.x, &current.g, bounds);
        if pg.iter().fold(0.0f64, |m, v| m.max(v.abs())) < settings.gradient_tolerance {
            termination = Termination::GradientSmall;
            break;
        }
        if evaluations >= settings.max_evaluations {
            termination = Termination::MaxEvaluations;
            break;
        }
        let free: Vec<bool> = pg.iter().map(|v| *v != 0.0).collect();
        let mut direction = two_loop(&pg, &s_hist, &y_hist, &free);
        let mut slope = dot(&direction, &current.g);
        if slope >= 0.0 || !slope.is_finite() {
            s_hist.clear();
            y_hist.clear();
            direction = pg.iter().map(|v| -v).collect();
            slope = dot(&direction, &current.g);
        }
        // Longest step that stays in the box.
        let mut step_max = f64::INFINITY;
        for i in 0..n {
            let (lo, hi) = bounds[i];
            let d = direction[i];
            if d > 0.0 {
                step_max = step_max.min((hi - current.x[i]) / d);
            } else if d < 0.0 {
                step_max = step_max.min((lo - current.x[i]) / d);
            }
        }
        let initial = if s_hist.is_empty() {
            // No curvature yet: a unit step in θ is a factor e in a hyperparameter,
            // which is as far as one would guess blindly.
            (1.0 / direction.iter().fold(0.0f64, |m, v| m.max(v.abs()))).min(1.0)
        } else {
            1.0
        };
        let Some(next) = line_search(
            &mut |alpha| {
                let x: Vec<f64> = current
                    .x
                    .iter()
                    .zip(&direction)
                    .zip(bounds)
                    .map(|((&xi, &di), &(lo, hi))| (xi + alpha * di).clamp(lo, hi))
                    .collect();
                let (f, g) = eval(&x, &mut evaluations)?;
                Some(Point { x, f, g })
            },
            &direction,
            current.f,
            slope,
            initial.min(step_max),
            step_max,
            settings.relative_tolerance * current.f.abs().max(1.0),
        ) else {
            // The quasi-Newton direction can be poor where the function is noisy (an
            // ill-conditioned kernel matrix): forget the curvature pairs and retry once
            // along the projected steepest descent before giving up.
            if !s_hist.is_empty() {
                s_hist.clear();
                y_hist.clear();
                continue;
            }
            termination = Termination::LineSearchFailed;
            break;
        };
        iterations += 1;
        let s: Vec<f64> = next.x.iter().zip(&current.x).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = next.g.iter().zip(&current.g).map(|(a, b)| a - b).collect();
        let sy = dot(&s, &y);
        // The curvature test over the variables the step moved. One held at a bound can
        // have a gradient that changes by orders of magnitude more than the others' (a
        // kernel's exponent pinned at its limit); counted in y·y it would reject every
        // pair, and steepest descent would crawl along the free variables' ridge.
        let yy_moved: f64 = s
            .iter()
            .zip(&y)
            .filter(|(si, _)| **si != 0.0)
            .map(|(_, yi)| yi * yi)
            .sum();
        if sy > 1e-10 * yy_moved.max(1e-300) {
            if s_hist.len() == settings.memory {
                s_hist.remove(0);
                y_hist.remove(0);
            }
            s_hist.push(s);
            y_hist.push(y);
        }
        let decrease = current.f - next.f;
        current = next;
        if decrease.abs() <= settings.relative_tolerance * current.f.abs().max(1.0) {
            termination = Termination::NoProgress;
            break;
        }
    }
    Some(Minimum {
        x: current.x,
        value: current.f,
        gradient: current.g,
        iterations,
        evaluations,
        termination,
    })
}

/// The L-BFGS direction −H·g over the free variables (fixed ones held at zero).
fn two_loop(g: &[f64], s_hist: &[Vec<f64>], y_hist: &[Vec<f64>], free: &[bool]) -> Vec<f64> {
    let mask = |v: &[f64]| -> Vec<f64> {
        v.iter()
            .zip(free)
            .map(|(x, &f)| if f { *x } else { 0.0 })
            .collect()
    };
    let mut q = mask(g);
    let m = s_hist.len();
    let mut alphas = vec![0.0; m];
    let pairs: Vec<(Vec<f64>, Vec<f64>, f64)> = s_hist
        .iter()
        .zip(y_hist)
        .map(|(s, y)| {
            let (s, y) = (mask(s), mask(y));
            let sy = dot(&s, &y);
            (s, y, sy)
        })
        .collect();
    for i in (0..m).rev() {
        let (s, y, sy) = &pairs[i];
        if *sy <= 0.0 {
            continue;
        }
        alphas[i] = dot(s, &q) / sy;
        for (qj, yj) in q.iter_mut().zip(y) {
            *qj -= alphas[i] * yj;
        }
    }
    if let Some((_, y, sy)) = pairs.iter().rev().find(|p| p.2 > 0.0) {
        let gamma = sy / dot(y, y);
        for qj in q.iter_mut() {
            *qj *= gamma;
        }
    }
    for i in 0..m {
        let (s, y, sy) = &pairs[i];
        if *sy <= 0.0 {
            continue;
        }
        let beta = dot(y, &q) / sy;
        for (qj, sj) in q.iter_mut().zip(s) {
            *qj += (alphas[i] - beta) * sj;
        }
    }
    q.iter().map(|v| -v).collect()
}

/// Strong-Wolfe line search (Nocedal & Wright, Algorithms 3.5–3.6) on a step capped at
/// `step_max`; at the cap the Armijo condition alone suffices, as the box stops the step.
///
/// The search gives up on shorter steps once a step's predicted decrease, −α·f'(0), is
/// below `resolvable`: along a locally convex line the real decrease is at most that,
/// so such a step, even if found, would end the minimisation by the relative-decrease
/// test. Near a likelihood optimum, where rounding makes f noisy at the 1e-8 level,
/// this spares the ten or so evaluations of a zoom that can no longer tell points apart.
fn line_search(
    phi: &mut dyn FnMut(f64) -> Option<Point>,
    direction: &[f64],
    f0: f64,
    slope0: f64,
    initial: f64,
    step_max: f64,
    resolvable: f64,
) -> Option<Point> {
    if !(step_max > 0.0) {
        return None;
    }
    let slope_of = |p: &Point| dot(&p.g, direction);
    let mut lo = (0.0, f0, slope0);
    let mut best: Option<Point> = None;
    let mut alpha = initial;
    // At most 10 expansions and 10 zoom steps: scipy's L-BFGS-B allows 20 evaluations per
    // line search; beyond that the function is too noisy along the direction to resolve.
    for i in 0..10 {
        let trial = phi(alpha);
        let Some(p) = trial else {
            // Unevaluable: shrink towards the last good step.
            return zoom(
                phi,
                direction,
                (f0, slope0, resolvable),
                lo,
                (alpha, f64::INFINITY, 0.0),
                best,
            );
        };
        let d = slope_of(&p);
        let armijo_fails = p.f > f0 + C1 * alpha * slope0;
        if armijo_fails && approximately_wolfe(f0, slope0, p.f, d) {
            return Some(p);
        }
        if armijo_fails || (i > 0 && p.f >= lo.1) {
            return zoom(
                phi,
                direction,
                (f0, slope0, resolvable),
                lo,
                (alpha, p.f, d),
                best,
            );
        }
        if d.abs() <= -C2 * slope0 {
            return Some(p);
        }
        if d >= 0.0 {
            let hi = lo;
            let new_lo = (alpha, p.f, d);
            return zoom(
                phi,
                direction,
                (f0, slope0, resolvable),
                new_lo,
                hi,
                Some(p),
            );
        }
        if alpha >= step_max {
            return Some(p);
        }
        lo = (alpha, p.f, d);
        best = Some(p);
        alpha = (2.0 * alpha).min(step_max);
    }
    best
}

/// The zoom phase; `start` is f(0), f'(0) and the smallest resolvable decrease.
fn zoom(
    phi: &mut dyn FnMut(f64) -> Option<Point>,
    direction: &[f64],
    start: (f64, f64, f64),
    mut lo: (f64, f64, f64),
    mut hi: (f64, f64, f64),
    mut best: Option<Point>,
) -> Option<Point> {
    let (f0, slope0, resolvable) = start;
    for _ in 0..10 {
        let (a_lo, f_lo, d_lo) = lo;
        let (a_hi, f_hi, _) = hi;
        let width = a_hi - a_lo;
        // Quadratic through f(lo), f'(lo), f(hi), kept well inside the bracket.
        let mut alpha = if f_hi.is_finite() {
            let denom = 2.0 * (f_hi - f_lo - d_lo * width);
            if denom.abs() > 0.0 {
                a_lo - d_lo * width * width / denom
            } else {
                a_lo + 0.5 * width
            }
        } else {
            a_lo + 0.5 * width
        };
        let (min_a, max_a) = if width > 0.0 {
            (a_lo + 0.1 * width, a_lo + 0.9 * width)
        } else {
            (a_lo + 0.9 * width, a_lo + 0.1 * width)
        };
        if !alpha.is_finite() || alpha < min_a || alpha > max_a {
            alpha = a_lo + 0.5 * width;
        }
        if width.abs() < 1e-14 * a_lo.abs().max(1e-10) || -alpha.max(a_lo) * slope0 <= resolvable {
            break;
        }
        match phi(alpha) {
            None => hi = (alpha, f64::INFINITY, 0.0),
            Some(p) => {
                let d = dot(&p.g, direction);
                let armijo_fails = p.f > f0 + C1 * alpha * slope0;
                if armijo_fails && approximately_wolfe(f0, slope0, p.f, d) {
                    return Some(p);
                }
                if armijo_fails || p.f >= f_lo {
                    hi = (alpha, p.f, d);
                } else {
                    if d.abs() <= -C2 * slope0 {
                        return Some(p);
                    }
                    if d * (a_hi - a_lo) >= 0.0 {
                        hi = lo;
                    }
                    lo = (alpha, p.f, d);
                    best = Some(p);
                }
            }
        }
    }
    // No Wolfe point: the best Armijo point found still makes progress.
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rosenbrock(x: &[f64]) -> Option<(f64, Vec<f64>)> {
        let (a, b) = (x[0], x[1]);
        let f = (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2);
        let g = vec![
            -2.0 * (1.0 - a) - 400.0 * a * (b - a * a),
            200.0 * (b - a * a),
        ];
        Some((f, g))
    }

    #[test]
    fn finds_rosenbrock_minimum() {
        let settings = LbfgsbSettings {
            max_iterations: 500,
            max_evaluations: 2000,
            gradient_tolerance: 1e-8,
            relative_tolerance: 0.0,
            ..Default::default()
        };
        let m = minimize(rosenbrock, &[-1.2, 1.0], &[(-5.0, 5.0); 2], &settings).unwrap();
        assert!(
            (m.x[0] - 1.0).abs() < 1e-5 && (m.x[1] - 1.0).abs() < 1e-5,
            "{m:?}"
        );
    }

    #[test]
    fn stops_on_an_active_bound() {
        // Unconstrained minimum at (3, −2); the box holds x ≤ 1, so the answer is (1, −2).
        let f = |x: &[f64]| {
            Some((
                (x[0] - 3.0).powi(2) + 2.0 * (x[1] + 2.0).powi(2),
                vec![2.0 * (x[0] - 3.0), 4.0 * (x[1] + 2.0)],
            ))
        };
        let m = minimize(
            f,
            &[0.0, 0.0],
            &[(-1.0, 1.0), (-5.0, 5.0)],
            &Default::default(),
        )
        .unwrap();
        assert_eq!(m.x[0], 1.0);
        assert!((m.x[1] + 2.0).abs() < 1e-6);
        assert_eq!(m.termination, Termination::GradientSmall);
    }

    #[test]
    fn a_variable_pinned_at_a_bound_does_not_slow_the_others() {
        // An ill-conditioned quadratic ridge in (x₀, x₁), and x₂ held at its lower bound
        // 0 by a gradient 10⁸·e^x₀ that changes by orders of magnitude more than the
        // ridge's (a kernel's exponent pinned at its limit, measured on real data). At
        // x₂ = 0 the term adds nothing, so the search should cost what the ridge alone
        // costs; a curvature test that counted x₂'s gradient rejected every pair and
        // crawled by steepest descent.
        let ridge = |x: &[f64]| {
            let (u, v) = (x[0] - 2.0, x[0] - 4.0 * x[1]);
            (u * u + 50.0 * v * v, [2.0 * u + 100.0 * v, -400.0 * v])
        };
        let settings = LbfgsbSettings {
            gradient_tolerance: 1e-8,
            relative_tolerance: 0.0,
            ..Default::default()
        };
        let alone = minimize(
            |x: &[f64]| {
                let (f, g) = ridge(x);
                Some((f, g.to_vec()))
            },
            &[-3.0, 1.0],
            &[(-10.0, 10.0); 2],
            &settings,
        )
        .unwrap();
        let pinned = minimize(
            |x: &[f64]| {
                let (f, g) = ridge(x);
                let e = 1e8 * x[0].exp();
                Some((f + e * x[2], vec![g[0] + e * x[2], g[1], e]))
            },
            &[-3.0, 1.0, 0.0],
            &[(-10.0, 10.0), (-10.0, 10.0), (0.0, 1.0)],
            &settings,
        )
        .unwrap();
        assert!(
            (pinned.x[0] - 2.0).abs() < 1e-6 && (pinned.x[1] - 0.5).abs() < 1e-6,
            "{pinned:?}"
        );
        assert_eq!(pinned.x[2], 0.0);
        assert!(
            pinned.evaluations <= alone.evaluations + 2,
            "{} evaluations pinned against {} alone",
            pinned.evaluations,
            alone.evaluations
        );
    }

    #[test]
    fn converges_where_rounding_hides_the_last_decreases() {
        // A quadratic whose values carry a deterministic scatter of ±1e-6 (relative 1e-8
        // at f ≈ 100, as a likelihood near its optimum with K near singular) and whose
        // gradient is exact. Near the minimum the true decrease of a step falls below the
        // scatter, so the Armijo test rejects steps at random; the gradient still shows
        // the way. The minimum is at (1, −2); the gradient tolerance asks for it to 1e-7.
        let scatter = |x: &[f64]| {
            let h = (x[0] * 12.9898 + x[1] * 78.233).sin() * 43_758.545;
            (h - h.floor() - 0.5) * 2e-6
        };
        let f = |x: &[f64]| {
            let (u, v) = (x[0] - 1.0, x[1] + 2.0);
            Some((
                100.0 + u * u + 10.0 * v * v + u * v + scatter(x),
                vec![2.0 * u + v, 20.0 * v + u],
            ))
        };
        let settings = LbfgsbSettings {
            gradient_tolerance: 1e-7,
            relative_tolerance: 0.0,
            ..Default::default()
        };
        let m = minimize(f, &[4.0, 3.0], &[(-10.0, 10.0); 2], &settings).unwrap();
        assert_eq!(m.termination, Termination::GradientSmall, "{m:?}");
        assert!(
            (m.x[0] - 1.0).abs() < 1e-7 && (m.x[1] + 2.0).abs() < 1e-7,
            "{m:?}"
        );
    }

    #[test]
    fn steps_back_from_unevaluable_regions() {
        // Undefined for x > 0.5; minimum of the defined part at 0.2.
        let f = |x: &[f64]| {
            if x[0] > 0.5 {
                None
            } else {
                Some(((x[0] - 0.2).powi(2), vec![2.0 * (x[0] - 0.2)]))
            }
        };
        let m = minimize(f, &[-3.0], &[(-10.0, 10.0)], &Default::default()).unwrap();
        assert!((m.x[0] - 0.2).abs() < 1e-6, "{m:?}");
    }
}
