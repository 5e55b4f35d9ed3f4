//! How much of the sphere of directions the readings cover.
//!
//! The sphere is cut into [`CELLS`] cells of equal area: [`BANDS`] bands of equal height
//! in z (equal-height bands of a sphere have equal area, Archimedes) times [`SECTORS`]
//! sectors of longitude. Coverage is the fraction of cells holding at least one reading's
//! direction, seen from the centre of a sphere fitted to the readings. Thirty-two cells
//! keep the number meaningful for the small sets calibrations use: 80 uniformly random
//! attitudes occupy on average 1 − e^(−80/32) ≈ 92 % of them. In large recordings a cell
//! counts only when it holds at least 1/8 of its fair share of the readings
//! ([`min_per_cell`]), so that a sweep passing through a cell once does not make it
//! covered.

use serde::{Deserialize, Serialize};

use crate::linalg::{norm, solve_spd, sub, symmetric_eigen, Vec3};

pub const BANDS: usize = 4;
pub const SECTORS: usize = 8;
pub const CELLS: usize = BANDS * SECTORS;
/// Below this a fit is still made but a warning is given.
pub const WARN_BELOW: f64 = 0.5;
/// Below this the vector methods refuse unless `--allow-low-coverage` is given.
pub const REFUSE_BELOW: f64 = 0.25;
/// Below this ratio of the thinnest to the widest spread of the directions, the readings
/// lie close to one plane and no 3-D model is determined.
pub const FLAT_BELOW: f64 = 0.05;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    /// Fraction of the cells that hold a reading, 0…1.
    pub fraction: f64,
    pub cells: usize,
    pub occupied_cells: usize,
    /// Readings in each cell (band-major: cell = band·SECTORS + sector).
    pub counts: Vec<usize>,
    /// √(λmin/λmax) of the scatter of the directions: 0 for readings in one plane,
    /// 1 for readings spread evenly in every direction.
    pub thickness: f64,
    /// The centre the directions are seen from.
    pub centre: Vec3,
}

/// Readings a cell needs to count as covered: 1, or 1/8 of n/CELLS for large n.
pub fn min_per_cell(n: usize) -> usize {
    (n / (8 * CELLS)).max(1)
}

/// The cell (0…CELLS) of a unit direction.
pub fn cell_of(dir: &Vec3) -> usize {
    let band = (((dir[2].clamp(-1.0, 1.0) + 1.0) / 2.0 * BANDS as f64) as usize).min(BANDS - 1);
    let lon = dir[1].atan2(dir[0]) + std::f64::consts::PI;
    let sector = ((lon / std::f64::consts::TAU * SECTORS as f64) as usize).min(SECTORS - 1);
    band * SECTORS + sector
}

/// Whether two cells are near: the same or adjacent bands and sectors at most one apart
/// around the circle, or any two sectors of a polar band, which meet at the pole.
fn cells_near(a: usize, b: usize) -> bool {
    let (band_a, sector_a) = (a / SECTORS, a % SECTORS);
    let (band_b, sector_b) = (b / SECTORS, b % SECTORS);
    let apart = (sector_a + SECTORS - sector_b) % SECTORS;
    let polar = band_a == band_b && (band_a == 0 || band_a == BANDS - 1);
    band_a.abs_diff(band_b) <= 1 && (apart <= 1 || apart == SECTORS - 1) || polar
}

/// A direction in a cell near no cell that holds a reading lies at least this far from
/// every reading, in degrees (the least distance from a cell to the cells not near it is
/// 30.2° on a fine lattice; a unit test checks it).
pub const FAR_DEGREES: f64 = 30.0;

/// `n` unit directions spread evenly over the sphere (the Fibonacci lattice: equal steps
/// in z, the golden angle between neighbours in longitude).
pub fn even_directions(n: usize) -> impl Iterator<Item = Vec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n).map(move |i| {
        let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
        let r = (1.0 - z * z).sqrt();
        let phi = golden * i as f64;
        [r * phi.cos(), r * phi.sin(), z]
    })
}

/// The unit direction of `reading` seen from `centre`; `None` at the centre itself.
fn direction_from(centre: &Vec3, reading: &Vec3) -> Option<Vec3> {
    let d = sub(reading, centre);
    let n = norm(&d);
    (n > 0.0).then(|| d.map(|c| c / n))
}

impl Coverage {
    /// The cell `reading` points into, seen from this coverage's centre.
    fn cell_of_reading(&self, reading: &Vec3) -> Option<usize> {
        direction_from(&self.centre, reading).map(|u| cell_of(&u))
    }

    /// For each cell, whether it is near none that holds a reading (any reading, not
    /// only the [`min_per_cell`] that make a cell covered). `None` for counts that are
    /// not [`CELLS`] long (an edited model file).
    pub fn far_cells(&self) -> Option<[bool; CELLS]> {
        (self.counts.len() == CELLS).then(|| {
            std::array::from_fn(|c| {
                (0..CELLS).all(|other| self.counts[other] == 0 || !cells_near(c, other))
            })
        })
    }

    /// Whether `reading`, seen from this coverage's centre, points into a cell that held
    /// a training reading: where a calibration fitted on them describes the sensor, not
    /// extrapolates.
    pub fn in_training_cell(&self, reading: &Vec3) -> bool {
        self.cell_of_reading(reading)
            .and_then(|c| self.counts.get(c))
            .is_some_and(|&c| c > 0)
    }

    /// How many of `readings`, seen from this coverage's centre, point at least
    /// [`FAR_DEGREES`] away from every reading it counted: where a calibration fitted
    /// on those readings extrapolates.
    pub fn far_readings(&self, readings: &[Vec3]) -> usize {
        // Where training covered every cell's neighbourhood, as it usually does, no
        // reading needs looking at.
        let Some(far) = self.far_cells().filter(|f| f.contains(&true)) else {
            return 0;
        };
        readings
            .iter()
            .filter(|r| self.cell_of_reading(r).is_some_and(|c| far[c]))
            .count()
    }
}

/// Centre of the best-fitting sphere, |x|² = 2c·x + k by linear least squares, or the
/// mean of the readings when the sphere is not determined. Readings whose distance from
/// it is a gross error from the median distance ([`crate::lsq::GROSS_ERROR_SCALES`]) are
/// left out, and the sphere refitted, until the rows kept stop changing. Without that,
/// two readings of ten and eight times the field among 300 moved the centre so far that
/// every other reading was seen in one direction from it (coverage 22 % of a full
/// sphere).
pub fn sphere_centre(readings: &[Vec3]) -> Vec3 {
    // The first screen is from the per-axis median, which a few gross errors cannot
    // move: from the least-squares centre, which they can, one reading 8 times further
    // out than the rest was 5.4 robust standard deviations off, the others up to 2.3.
    let mut centre: Vec3 = std::array::from_fn(|i| {
        crate::lsq::median(&readings.iter().map(|r| r[i]).collect::<Vec<_>>())
    });
    let mut keep = vec![true; readings.len()];
    for pass in 0..6 {
        let d: Vec<f64> = readings.iter().map(|r| norm(&sub(r, &centre))).collect();
        let next: Vec<bool> = crate::lsq::robust_z(&d)
            .iter()
            .map(|z| *z <= crate::lsq::GROSS_ERROR_SCALES)
            .collect();
        if pass > 0 && next == keep {
            break;
        }
        match fitted_sphere_centre(readings, &next) {
            Some(c) => centre = c,
            None if pass == 0 => return mean_of(readings, &next),
            None => break,
        }
        keep = next;
    }
    centre
}

fn mean_of(readings: &[Vec3], keep: &[bool]) -> Vec3 {
    let kept = keep.iter().filter(|&&k| k).count().max(1) as f64;
    std::array::from_fn(|i| {
        readings
            .iter()
            .zip(keep)
            .filter(|(_, &k)| k)
            .map(|(r, _)| r[i])
            .sum::<f64>()
            / kept
    })
}

/// The least-squares sphere's centre through the rows kept, if determined.
fn fitted_sphere_centre(readings: &[Vec3], keep: &[bool]) -> Option<Vec3> {
    let kept = || {
        readings
            .iter()
            .zip(keep)
            .filter(|(_, &k)| k)
            .map(|(r, _)| r)
    };
    let n = kept().count();
    let mean = mean_of(readings, keep);
    let spread = kept().map(|r| norm(&sub(r, &mean))).sum::<f64>() / n.max(1) as f64;
    if n < 4 || spread == 0.0 {
        return None;
    }
    // Centred and scaled for conditioning.
    let mut ata = [0.0; 16];
    let mut atb = [0.0; 4];
    for r in kept() {
        let p: Vec3 = std::array::from_fn(|i| (r[i] - mean[i]) / spread);
        let row = [2.0 * p[0], 2.0 * p[1], 2.0 * p[2], 1.0];
        let b = p[0] * p[0] + p[1] * p[1] + p[2] * p[2];
        for i in 0..4 {
            atb[i] += row[i] * b;
            for j in 0..4 {
                ata[i * 4 + j] += row[i] * row[j];
            }
        }
    }
    match solve_spd(&ata, &atb, 4) {
        Some(s) if s.iter().all(|v| v.is_finite()) && norm(&[s[0], s[1], s[2]]) < 1e3 => {
            Some(std::array::from_fn(|i| mean[i] + s[i] * spread))
        }
        _ => None,
    }
}

/// Coverage of `readings` seen from `centre` (by default the fitted sphere's centre).
pub fn coverage(readings: &[Vec3], centre: Option<Vec3>) -> Coverage {
    let centre = centre.unwrap_or_else(|| sphere_centre(readings));
    let mut counts = [0usize; CELLS];
    let mut scatter = [[0.0; 3]; 3];
    let mut dirs = Vec::with_capacity(readings.len());
    for u in readings.iter().filter_map(|r| direction_from(&centre, r)) {
        counts[cell_of(&u)] += 1;
        dirs.push(u);
    }
    let m = dirs.len().max(1) as f64;
    let mean: Vec3 = std::array::from_fn(|i| dirs.iter().map(|u| u[i]).sum::<f64>() / m);
    for u in &dirs {
        let d = sub(u, &mean);
        for i in 0..3 {
            for j in 0..3 {
                scatter[i][j] += d[i] * d[j] / m;
            }
        }
    }
    let (vals, _) = symmetric_eigen(&scatter);
    let thickness = if vals[2] > 0.0 {
        (vals[0].max(0.0) / vals[2]).sqrt()
    } else {
        0.0
    };
    let need = min_per_cell(readings.len());
    let occupied_cells = counts.iter().filter(|&&c| c >= need).count();
    Coverage {
        fraction: occupied_cells as f64 / CELLS as f64,
        cells: CELLS,
        occupied_cells,
        counts: counts.to_vec(),
        thickness,
        centre,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_have_equal_area() {
        // A fine uniform (Fibonacci) point set falls evenly into equal-area cells.
        let mut counts = [0usize; CELLS];
        for u in even_directions(32_000) {
            counts[cell_of(&u)] += 1;
        }
        for c in counts {
            assert!((c as f64 / 1000.0 - 1.0).abs() < 0.02, "{c}");
        }
    }

    #[test]
    fn full_sphere_half_sphere_ring() {
        let offset = [100.0, -50.0, 20.0];
        let mut full = Vec::new();
        let mut ring = Vec::new();
        for i in 0..400 {
            let z = 1.0 - (2.0 * i as f64 + 1.0) / 400.0;
            let r = (1.0 - z * z).sqrt();
            let phi = 2.399_963 * i as f64;
            full.push([
                offset[0] + 40.0 * r * phi.cos(),
                offset[1] + 40.0 * r * phi.sin(),
                offset[2] + 40.0 * z,
            ]);
            let t = i as f64 * 0.1;
            ring.push([
                offset[0] + 40.0 * t.cos(),
                offset[1] + 40.0 * t.sin(),
                offset[2],
            ]);
        }
        let c = coverage(&full, None);
        assert_eq!(c.fraction, 1.0);
        assert!(c.thickness > 0.9);
        for i in 0..3 {
            assert!((c.centre[i] - offset[i]).abs() < 1e-9);
        }
        let upper: Vec<_> = full.iter().copied().filter(|p| p[2] > offset[2]).collect();
        assert_eq!(coverage(&upper, Some(offset)).fraction, 0.5);
        assert!(coverage(&ring, None).thickness < FLAT_BELOW);
    }

    fn degrees_between(a: &Vec3, b: &Vec3) -> f64 {
        let cos = a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        cos.clamp(-1.0, 1.0).acos().to_degrees()
    }

    #[test]
    fn far_readings_are_far_from_every_training_reading() {
        // Brute force on a lattice: every direction in a cell that `far_cells` marks
        // lies FAR_DEGREES or more from every direction of the training readings. The
        // training sets are one reading in each single cell, and a cap of 60°.
        let lattice: Vec<Vec3> = even_directions(6_000).collect();
        let centre = [0.0; 3];
        let mut sets: Vec<Vec<Vec3>> = (0..CELLS)
            .map(|c| {
                let one = lattice.iter().find(|u| cell_of(u) == c).unwrap();
                vec![*one]
            })
            .collect();
        sets.push(lattice.iter().copied().filter(|u| u[2] >= 0.5).collect());
        for train in &sets {
            let cov = coverage(train, Some(centre));
            let far = cov.far_cells().unwrap();
            for u in lattice.iter().filter(|u| far[cell_of(u)]) {
                let nearest = train
                    .iter()
                    .map(|t| degrees_between(u, t))
                    .fold(f64::INFINITY, f64::min);
                assert!(nearest >= FAR_DEGREES, "{u:?}: {nearest}°");
            }
            assert!(
                far.iter().any(|&f| f),
                "nothing far from {} readings",
                train.len()
            );
        }
        // The cap reaches down to z = 0.5: the band below it is near, the two lower
        // bands (z < 0, 90° and more from the pole) far.
        let cap = coverage(sets.last().unwrap(), Some(centre));
        let below: Vec<Vec3> = lattice.iter().copied().filter(|u| u[2] < 0.0).collect();
        assert_eq!(cap.far_readings(&below), below.len());
        let near: Vec<Vec3> = lattice.iter().copied().filter(|u| u[2] >= 0.0).collect();
        assert_eq!(cap.far_readings(&near), 0);
        // Only the cap's own band holds training readings: the band below is near but
        // not a training cell.
        for u in &lattice {
            assert_eq!(cap.in_training_cell(u), u[2] >= 0.5, "{u:?}");
        }
        // Nothing is far from readings over the whole sphere, nor from an edited file's
        // counts of another length.
        let full = coverage(&lattice, Some(centre));
        assert_eq!(full.far_readings(&lattice), 0);
        let edited = Coverage {
            counts: vec![0; 5],
            ..cap
        };
        assert_eq!(edited.far_readings(&below), 0);
    }

    #[test]
    fn a_few_gross_errors_do_not_move_the_centre() {
        // 300 readings over the whole sphere, radius 40 about `offset`; two of them read
        // ten and minus eight times too large on x and y. Least squares alone put the
        // centre so far out that the others were all seen in one direction (22 %). Left
        // out, the centre is the sphere's to rounding.
        let offset = [100.0, -50.0, 20.0];
        let mut points: Vec<Vec3> = (0..300)
            .map(|i| {
                let z = 1.0 - (2.0 * i as f64 + 1.0) / 300.0;
                let r = (1.0 - z * z).sqrt();
                let phi = 2.399_963 * i as f64;
                [
                    offset[0] + 40.0 * r * phi.cos(),
                    offset[1] + 40.0 * r * phi.sin(),
                    offset[2] + 40.0 * z,
                ]
            })
            .collect();
        for (i, k) in [(10, 10.0), (200, -8.0)] {
            points[i][0] *= k;
            points[i][1] *= k;
        }
        let c = coverage(&points, None);
        for i in 0..3 {
            assert!((c.centre[i] - offset[i]).abs() < 1e-9, "{:?}", c.centre);
        }
        assert_eq!(c.fraction, 1.0);
    }
}
