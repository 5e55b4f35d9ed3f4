//! The fits that the examples measuring `cubic` compare.

use tamcal::calibrate::Method;
use tamcal::ops::FitSpec;

/// `ellipsoid`, `cubic`, and the hybrid on each, by label.
pub fn ellipsoid_cubic_and_their_hybrids() -> [(&'static str, FitSpec); 4] {
    let hybrid = |base| FitSpec {
        base,
        ..FitSpec::with_method(Method::Hybrid)
    };
    [
        ("ellipsoid", FitSpec::with_method(Method::Ellipsoid)),
        ("cubic", FitSpec::with_method(Method::Cubic)),
        ("hybrid", hybrid(Method::Ellipsoid)),
        ("hybrid on cubic", hybrid(Method::Cubic)),
    ]
}
