//! The fits that the examples measuring `cubic` compare.

use tamcal::calibrate::{HybridBase, Method};
use tamcal::ops::FitSpec;

/// `ellipsoid`, `cubic`, the hybrid on each, and the hybrid on the base it chooses, by
/// label.
pub fn ellipsoid_cubic_and_their_hybrids() -> [(&'static str, FitSpec); 5] {
    let hybrid = |base| FitSpec {
        base,
        ..FitSpec::with_method(Method::Hybrid)
    };
    [
        ("ellipsoid", FitSpec::with_method(Method::Ellipsoid)),
        ("cubic", FitSpec::with_method(Method::Cubic)),
        ("hybrid", hybrid(HybridBase::Given(Method::Ellipsoid))),
        ("hybrid on cubic", hybrid(HybridBase::Given(Method::Cubic))),
        ("hybrid, auto", hybrid(HybridBase::Auto)),
    ]
}
