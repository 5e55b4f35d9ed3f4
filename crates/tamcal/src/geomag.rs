//! The main geomagnetic field at a place and date, from the World Magnetic Model (WMM2020
//! and WMM2025, as the `world_magnetic_model` crate carries them).
//!
//! Most recordings have no scalar magnetometer beside them, and a calibration fitted
//! without a reference can only find the field strength in the sensor's own gain: an
//! ellipsoid fitted on counts reads the field in counts. The model gives the strength to
//! calibrate to (`--field`), so that the corrected readings come out in physical units.
//!
//! The model describes the field of the Earth's core. Its total intensity is uncertain by
//! a global 1σ of 138 nT (WMM2025's error model), and the crust, buildings and vehicles
//! add fields of their own, from tens to thousands of nT, which only a measurement at the
//! site shows. The magnitude it gives sets the level the corrected readings are brought
//! to; their spread, which a calibration exists to remove, does not depend on it.
//!
//! ```
//! use tamcal::geomag::{main_field, parse_date, FluxUnit, Site};
//! // The Natick example of MATLAB's `wrldmagm`: 1 000 m up, 4 July 2028.
//! let site = Site { latitude: 42.283, longitude: -71.35, height_m: 1000.0 };
//! let field = main_field(&site, parse_date("2028-07-04")?, FluxUnit::Microtesla)?;
//! assert_eq!(field.model, "WMM2025");
//! assert!((field.total - 50.940).abs() < 0.001);
//! # Ok::<(), tamcal::Error>(())
//! ```

use std::str::FromStr;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::Serialize;
use world_magnetic_model::time::{Date, Month};
use world_magnetic_model::uom::si::angle::degree;
use world_magnetic_model::uom::si::f32::{Angle, Length};
use world_magnetic_model::uom::si::length::meter;
use world_magnetic_model::uom::si::magnetic_flux_density::nanotesla;
use world_magnetic_model::GeomagneticField;

use crate::error::{Error, Result};

/// Where a recording was made: WGS 84 latitude and longitude in degrees (north and east
/// positive), and the height above the WGS 84 ellipsoid in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Site {
    pub latitude: f64,
    pub longitude: f64,
    pub height_m: f64,
}

/// The unit the field is given in: that of the data it will be the reference of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FluxUnit {
    Nanotesla,
    Microtesla,
    Milligauss,
    Gauss,
}

impl FluxUnit {
    /// How many nanotesla one of this unit is.
    pub fn nanotesla(self) -> f64 {
        match self {
            FluxUnit::Nanotesla => 1.0,
            FluxUnit::Microtesla => 1e3,
            FluxUnit::Milligauss => 1e2,
            FluxUnit::Gauss => 1e5,
        }
    }

    pub fn symbol(self) -> &'static str {
        match self {
            FluxUnit::Nanotesla => "nT",
            FluxUnit::Microtesla => "uT",
            FluxUnit::Milligauss => "mG",
            FluxUnit::Gauss => "G",
        }
    }

    /// Decimals that write a value in this unit to 0.1 nT: finer than the model knows the
    /// field, so that the printed number is the model's and not a second rounding of it.
    pub fn decimals(self) -> usize {
        1 + self.nanotesla().log10().round() as usize
    }
}

/// As its symbol (`"uT"`), the form `--unit` takes.
impl Serialize for FluxUnit {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.symbol())
    }
}

impl FromStr for FluxUnit {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.trim() {
            "nT" | "nt" => Ok(FluxUnit::Nanotesla),
            "uT" | "ut" | "µT" | "μT" => Ok(FluxUnit::Microtesla),
            "mG" | "mg" => Ok(FluxUnit::Milligauss),
            "G" | "g" | "gauss" => Ok(FluxUnit::Gauss),
            other => Err(format!(
                "unknown unit `{other}`: give nT, uT, mG or G (counts have no physical unit; a sensor's datasheet gives its counts per gauss or per µT)"
            )),
        }
    }
}

/// The model's field at a site and date, in [`MainField::unit`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MainField {
    /// `WMM2020` or `WMM2025`, whichever covers the date.
    pub model: String,
    /// ISO 8601 (YYYY-MM-DD).
    pub date: String,
    pub latitude: f64,
    pub longitude: f64,
    pub height_m: f64,
    pub unit: FluxUnit,
    /// Total intensity F.
    pub total: f64,
    /// The model's global RMS (1σ) error of F; local fields come on top.
    pub total_uncertainty: f64,
    pub horizontal: f64,
    pub north: f64,
    pub east: f64,
    /// Positive downwards (the northern hemisphere's sign).
    pub down: f64,
    /// East of true north, in degrees.
    pub declination_deg: f64,
    pub declination_uncertainty_deg: f64,
    /// Below the horizontal, in degrees.
    pub inclination_deg: f64,
    pub inclination_uncertainty_deg: f64,
}

/// The main field at `site` on `date`, in `unit`.
///
/// Longitudes from 180° to 360° (east of Greenwich, going on round) are taken as the
/// same meridians from −180° to 0°.
pub fn main_field(site: &Site, date: Date, unit: FluxUnit) -> Result<MainField> {
    let Site {
        latitude,
        longitude,
        height_m,
    } = *site;
    if !(latitude.abs() <= 90.0) {
        return Err(Error::Usage(format!(
            "--lat {latitude}: a latitude lies from -90 (south pole) to 90 (north pole) degrees"
        )));
    }
    if !(longitude.abs() <= 360.0) {
        return Err(Error::Usage(format!(
            "--lon {longitude}: a longitude lies from -180 to 180 degrees (east positive), or from 0 to 360"
        )));
    }
    let longitude = if longitude > 180.0 {
        longitude - 360.0
    } else if longitude < -180.0 {
        longitude + 360.0
    } else {
        longitude
    };
    let field = GeomagneticField::new(
        Length::new::<meter>(height_m as f32),
        Angle::new::<degree>(latitude as f32),
        Angle::new::<degree>(longitude as f32),
        date,
    )
    .map_err(|e| match e {
        world_magnetic_model::Error::DateOutsideOfValidityRange { min_date, max_date } => {
            Error::Usage(format!(
                "--date {date}: the World Magnetic Model tamcal carries covers {min_date} to {max_date}; for another date take the field from a newer model or from a measurement, and give it as --field"
            ))
        }
        world_magnetic_model::Error::HeightOutsideOfValidityRange {
            min_height_km,
            max_height_km,
        } => Error::Usage(format!(
            "--height {height_m}: the model holds from {} to {} m above the WGS 84 ellipsoid",
            min_height_km * 1000.0,
            max_height_km * 1000.0
        )),
        other => Error::Usage(other.to_string()),
    })?;
    let nt = |b: world_magnetic_model::uom::si::f32::MagneticFluxDensity| {
        widen(b.get::<nanotesla>(), 1e3) / unit.nanotesla()
    };
    let deg = |a: Angle| widen(a.get::<degree>(), 1e4);
    // Each five-year model covers the five years from its epoch.
    let epoch = date.year() - date.year().rem_euclid(5);
    Ok(MainField {
        model: format!("WMM{epoch}"),
        date: iso_date(date),
        latitude,
        longitude,
        height_m,
        unit,
        total: nt(field.f()),
        total_uncertainty: nt(field.f_uncertainty()),
        horizontal: nt(field.h()),
        north: nt(field.x()),
        east: nt(field.y()),
        down: nt(field.z()),
        declination_deg: deg(field.declination()),
        declination_uncertainty_deg: deg(field.declination_uncertainty()),
        inclination_deg: deg(field.inclination()),
        inclination_uncertainty_deg: deg(field.inclination_uncertainty()),
    })
}

/// The crate computes in f32 and keeps fields in tesla, so 138 nT comes back as
/// 137.99998. Rounded to a step above f32's (0.004 nT at 60 000 nT, 2e-5° at 180°), the
/// numbers carry the model's digits and not the conversions'.
fn widen(x: f32, steps_per_unit: f64) -> f64 {
    (f64::from(x) * steps_per_unit).round() / steps_per_unit
}

fn iso_date(date: Date) -> String {
    format!(
        "{:04}-{:02}-{:02}",
        date.year(),
        u8::from(date.month()),
        date.day()
    )
}

/// A date as `YYYY-MM-DD`, or as a decimal year (`2026.5`, the form of the model's own
/// test values), which is taken to the day it falls in.
pub fn parse_date(text: &str) -> Result<Date> {
    let text = text.trim();
    let bad = || {
        Error::Usage(format!(
            "--date {text}: give a date as YYYY-MM-DD (2026-07-01) or as a decimal year (2026.5)"
        ))
    };
    let parts: Vec<&str> = text.split('-').collect();
    if let [y, m, d] = parts[..] {
        let year: i32 = y.parse().map_err(|_| bad())?;
        let month: u8 = m.parse().map_err(|_| bad())?;
        let day: u8 = d.parse().map_err(|_| bad())?;
        let month = Month::try_from(month).map_err(|_| bad())?;
        return Date::from_calendar_date(year, month, day)
            .map_err(|_| Error::Usage(format!("--date {text}: {month} {year} has no day {day}")));
    }
    let years: f64 = text.parse().map_err(|_| bad())?;
    if !(years.is_finite() && (1.0..10_000.0).contains(&years)) {
        return Err(bad());
    }
    let year = years.floor() as i32;
    let days = world_magnetic_model::time::util::days_in_year(year);
    let ordinal = (((years - f64::from(year)) * f64::from(days)).floor() as u16 + 1).min(days);
    Date::from_ordinal_date(year, ordinal).map_err(|_| bad())
}

/// Today's date in UTC, from the system clock.
pub fn today_utc() -> Result<Date> {
    let seconds = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_err(|_| Error::Usage("the system clock is before 1970: give --date".into()))?
        .as_secs();
    date_of_unix_day(seconds / 86_400)
        .ok_or_else(|| Error::Usage("the system clock reads no date: give --date".into()))
}

/// The date `days` days after 1970-01-01.
fn date_of_unix_day(days: u64) -> Option<Date> {
    // 2 440 588 is the Julian day number of 1970-01-01.
    let julian_day = i32::try_from(days).ok()?.checked_add(2_440_588)?;
    Date::from_julian_day(julian_day).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(latitude: f64, longitude: f64, height_m: f64, date: &str) -> MainField {
        let site = Site {
            latitude,
            longitude,
            height_m,
        };
        main_field(&site, parse_date(date).unwrap(), FluxUnit::Nanotesla).unwrap()
    }

    /// Rows of NOAA's WMM2025 test values (`WMM2025_TestValues.txt`, distributed with the
    /// coefficients): decimal year, height in km, latitude, longitude, then D and I in
    /// degrees (printed to 0.01°) and H, F in nT. The crate computes in f32 and takes a
    /// date to its day, so F may differ by its rounding (~0.005 nT at 56 000 nT) and by a
    /// day's secular change (≤ 0.5 nT: the change is ≤ ~150 nT a year); 1 nT bounds both,
    /// and a mistake in the height's unit (km against m) or the order of latitude and
    /// longitude moves F by hundreds to thousands of nT.
    #[rustfmt::skip]
    const NOAA: [[f64; 8]; 6] = [
        [2025.0, 28.0, 89.0, -121.0, -99.77, 88.47, 1504.298146, 56214.419888],
        [2025.0, 48.0, 80.0, -96.0, -29.91, 87.77, 2164.285547, 55665.134163],
        [2025.0, 65.0, 43.0, 93.0, 0.50, 64.10, 24300.764692, 55626.621348],
        [2025.5, 6.0, -36.0, -137.0, 20.28, -52.11, 25353.230658, 41280.516301],
        [2027.5, 0.0, -13.0, -59.0, -17.49, -15.26, 22401.493010, 23220.406233],
        [2029.5, 77.0, -18.0, 138.0, 4.45, -47.55, 31847.600506, 47186.021876],
    ];

    #[test]
    fn the_field_matches_noaas_test_values() {
        for [year, km, lat, lon, d, i, h, f] in NOAA {
            let got = at(lat, lon, km * 1000.0, &year.to_string());
            assert_eq!(got.model, "WMM2025");
            assert!(
                (got.total - f).abs() < 1.0,
                "{year} {lat} {lon}: F {} against {f}",
                got.total
            );
            assert!(
                (got.horizontal - h).abs() < 1.0,
                "{year} {lat} {lon}: H {} against {h}",
                got.horizontal
            );
            // Printed to 0.01°; a day's change and f32 add at most 0.01° more away from
            // the poles (within 1° of the north pole D turns fast with the position).
            assert!(
                (got.inclination_deg - i).abs() < 0.02,
                "{year} {lat} {lon}: I {}",
                got.inclination_deg
            );
            if lat.abs() < 85.0 {
                assert!(
                    (got.declination_deg - d).abs() < 0.02,
                    "{year} {lat} {lon}: D {}",
                    got.declination_deg
                );
            }
            let from_components = (got.north.powi(2) + got.east.powi(2) + got.down.powi(2)).sqrt();
            assert!((from_components - got.total).abs() < 0.05);
        }
    }

    #[test]
    fn units_and_longitudes_from_0_to_360_give_the_same_field() {
        // MATLAB's `wrldmagm` documentation: 1 000 m over Natick, Massachusetts, on
        // 4 July 2028: F = 5.0940e+04 nT, H = 2.0727e+04 nT, D = −13.6891°, I = 65.9899°.
        let natick = at(42.283, -71.35, 1000.0, "2028-07-04");
        assert!((natick.total - 50_940.0).abs() < 0.5, "{}", natick.total);
        assert!((natick.horizontal - 20_727.0).abs() < 0.5);
        assert!((natick.declination_deg + 13.6891).abs() < 0.001);
        assert!((natick.inclination_deg - 65.9899).abs() < 0.001);
        let east = at(42.283, 360.0 - 71.35, 1000.0, "2028-07-04");
        assert!((east.total - natick.total).abs() < 0.01);
        let site = Site {
            latitude: 42.283,
            longitude: -71.35,
            height_m: 1000.0,
        };
        let date = parse_date("2028-07-04").unwrap();
        let gauss = main_field(&site, date, FluxUnit::Gauss).unwrap();
        assert_eq!(gauss.unit, FluxUnit::Gauss);
        assert_eq!(serde_json::to_value(&gauss).unwrap()["unit"], "G");
        assert!((gauss.total * 1e5 - natick.total).abs() < 1e-6);
        let micro = main_field(&site, date, FluxUnit::Microtesla).unwrap();
        assert!((micro.total * 1e3 - natick.total).abs() < 1e-6);
        assert_eq!(micro.total_uncertainty, 0.138);
    }

    #[test]
    fn dates_parse_from_either_form_and_bad_ones_say_which_forms_work() {
        assert_eq!(iso_date(parse_date("2026-12-25").unwrap()), "2026-12-25");
        assert_eq!(iso_date(parse_date("2025.0").unwrap()), "2025-01-01");
        // 2025 has 365 days: half of them is day 182.5, in day 183, 2 July.
        assert_eq!(iso_date(parse_date("2025.5").unwrap()), "2025-07-02");
        assert_eq!(iso_date(parse_date("2024.999999").unwrap()), "2024-12-31");
        for bad in ["2026-13-01", "2026/01/01", "soon", "", "NaN"] {
            let e = parse_date(bad).unwrap_err().to_string();
            assert!(e.contains("YYYY-MM-DD"), "{bad}: {e}");
        }
        let e = parse_date("2026-02-30").unwrap_err().to_string();
        assert!(e.contains("February 2026 has no day 30"), "{e}");
        // Day counts from Python's `datetime.date`: (date(2026, 12, 25) − date(1970, 1, 1)).days.
        let day = |d| iso_date(date_of_unix_day(d).unwrap());
        assert_eq!(day(0), "1970-01-01");
        assert_eq!(day(11_016), "2000-02-29");
        assert_eq!(day(20_812), "2026-12-25");
        assert!(today_utc().is_ok());
    }

    #[test]
    fn places_and_dates_outside_the_model_are_errors_that_say_what_holds() {
        let site = Site {
            latitude: 91.0,
            longitude: 0.0,
            height_m: 0.0,
        };
        let date = parse_date("2026-01-01").unwrap();
        let e = main_field(&site, date, FluxUnit::Nanotesla)
            .unwrap_err()
            .to_string();
        assert!(e.contains("-90") && e.contains("--lat 91"), "{e}");
        let far = Site {
            height_m: 900_000.0,
            latitude: 0.0,
            ..site
        };
        let e = main_field(&far, date, FluxUnit::Nanotesla)
            .unwrap_err()
            .to_string();
        assert!(e.contains("850000 m"), "{e}");
        let here = Site {
            latitude: 0.0,
            ..site
        };
        let e = main_field(
            &here,
            parse_date("2035-01-01").unwrap(),
            FluxUnit::Nanotesla,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("2029-12-31") && e.contains("--field"), "{e}");
        assert!("counts"
            .parse::<FluxUnit>()
            .unwrap_err()
            .contains("nT, uT, mG or G"));
    }
}
