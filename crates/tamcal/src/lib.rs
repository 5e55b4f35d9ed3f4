//! tamcal: calibration of tri-axial magnetometers.
//!
//! Readings taken while a sensor is rotated in a steady field go in; a model that corrects
//! new readings comes out. The methods ([`calibrate`]) are the paper's Gaussian process
//! regression of the magnitude error (`gpr`), the classical ellipsoid fit, the paper's
//! 9-parameter sensor model (`linear9`), that model with a per-axis cubic transfer error
//! (`cubic`), and a `hybrid` of a vector model and a GP.
//!
//! Data flows one way: CSV ([`dataset`]) → fit ([`ops::fit_dataset`]) → model file
//! ([`model_file`]) → apply / evaluate → CSV, JSON, report. The library never prints.
//!
//! ```
//! use tamcal::calibrate::{Calibrator, Correction, EllipsoidCalibrator, TrainingData};
//! use tamcal::simulate::{simulate, Field, Sensor};
//! let samples = simulate(&Sensor::default(), Field::Constant(50_000.0), 96, 1);
//! let readings: Vec<[f64; 3]> = samples.iter().map(|s| s.measured).collect();
//! let reference = vec![50_000.0; readings.len()];
//! let fit = EllipsoidCalibrator::default()
//!     .fit(&TrainingData { readings: &readings, reference: Some(&reference) })?;
//! let corrected = fit.model.correct(&readings)?;
//! assert!(corrected.magnitude.iter().all(|b| (b - 50_000.0).abs() < 5.0));
//! # Ok::<(), tamcal::Error>(())
//! ```

pub mod bench;
pub mod calibrate;
pub mod coverage;
pub mod dataset;
pub mod error;
pub mod geomag;
pub mod io;
pub mod linalg;
pub mod lsq;
pub mod metrics;
pub mod model_file;
pub mod ops;
pub mod paper;
pub mod report;
pub mod simulate;
pub mod tables;

pub use error::{Error, Result};
