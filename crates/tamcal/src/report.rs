//! Figures (SVG, drawn with plotters) and a self-contained HTML report.
//!
//! Every figure is a standalone SVG string; the report inlines them, so `report.html`
//! needs no network and no JavaScript. Each data series is drawn in its own colour from
//! [`PALETTE`], which is also how the tests count the series in a figure.

use std::fmt::Write;

use plotters::prelude::*;

use crate::coverage::{cell_of, Coverage, BANDS, SECTORS};
use crate::linalg::{norm, sub, Vec3};
use crate::metrics::Metrics;

/// Series colours, in order; chosen to stay apart for colour-blind readers (Okabe–Ito).
pub const PALETTE: [RGBColor; 8] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(230, 159, 0),
    RGBColor(86, 180, 233),
    RGBColor(120, 120, 120),
    RGBColor(240, 228, 66),
];

/// `#rrggbb` of a palette colour, as plotters writes it into the SVG.
pub fn hex(c: &RGBColor) -> String {
    format!("#{:02X}{:02X}{:02X}", c.0, c.1, c.2)
}

#[derive(Clone, Debug)]
pub struct Figure {
    /// File stem: the figure is written as `<name>.svg`.
    pub name: String,
    pub caption: String,
    pub svg: String,
    /// Number of data series drawn.
    pub series: usize,
}

const SIZE: (u32, u32) = (900, 380);

fn range_of<'a>(values: impl Iterator<Item = &'a f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(*v);
        hi = hi.max(*v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.06).max(1e-9 * hi.abs().max(1.0));
    (lo - pad, hi + pad)
}

/// Decimals that tell apart the ticks of an axis spanning `span`.
fn decimals_for(span: f64) -> usize {
    if !(span > 0.0) {
        return 2;
    }
    (1 - (span / 10.0).log10().floor() as i32).clamp(0, 8) as usize
}

fn plot_error(e: impl std::fmt::Display) -> String {
    format!("<svg xmlns=\"http://www.w3.org/2000/svg\"><text x=\"10\" y=\"20\">figure failed: {e}</text></svg>")
}

/// Line chart of several series against the row index (or given x values).
fn line_chart(
    title: &str,
    x_label: &str,
    y_label: &str,
    xs: &[f64],
    series: &[(&str, &[f64])],
    band: Option<(&[f64], &[f64])>,
) -> String {
    let mut svg = String::new();
    let result = (|| -> Result<(), Box<dyn std::error::Error + '_>> {
        let root = SVGBackend::with_string(&mut svg, SIZE).into_drawing_area();
        root.fill(&WHITE)?;
        // The legend gets its own column to the right, so that it never covers data.
        let (plot, legend) = root.split_horizontally(SIZE.0 - 190);
        let (x0, x1) = range_of(xs.iter());
        let mut all: Vec<f64> = series.iter().flat_map(|(_, v)| v.iter().copied()).collect();
        if let Some((lo, hi)) = band {
            all.extend(lo.iter().chain(hi.iter()));
        }
        let (y0, y1) = range_of(all.iter());
        let y_decimals = decimals_for(y1 - y0);
        let x_decimals = if xs.iter().all(|x| x.fract() == 0.0) {
            0
        } else {
            decimals_for(x1 - x0)
        };
        let mut chart = ChartBuilder::on(&plot)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(78)
            .build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .x_label_formatter(&|v| format!("{v:.x_decimals$}"))
            .y_label_formatter(&|v| format!("{v:.y_decimals$}"))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        let mut entries: Vec<(String, ShapeStyle, bool)> = Vec::new();
        if let Some((lo, hi)) = band {
            let mut poly: Vec<(f64, f64)> = xs.iter().copied().zip(hi.iter().copied()).collect();
            poly.extend(xs.iter().copied().zip(lo.iter().copied()).rev());
            let grey = RGBColor(190, 190, 190);
            chart.draw_series(std::iter::once(Polygon::new(poly, grey.mix(0.45).filled())))?;
            entries.push(("±2σ (b_std)".into(), grey.filled(), true));
        }
        for (k, (label, values)) in series.iter().enumerate() {
            let color = PALETTE[k % PALETTE.len()];
            chart.draw_series(LineSeries::new(
                xs.iter().copied().zip(values.iter().copied()),
                color.stroke_width(2),
            ))?;
            entries.push((label.to_string(), color.stroke_width(2), false));
        }
        for (k, (label, style, filled)) in entries.iter().enumerate() {
            let y = 48 + 20 * k as i32;
            if *filled {
                legend.draw(&Rectangle::new([(8, y - 6), (30, y + 6)], *style))?;
            } else {
                legend.draw(&PathElement::new(vec![(8, y), (30, y)], *style))?;
            }
            legend.draw(&Text::new(label.clone(), (36, y - 7), ("sans-serif", 13)))?;
        }
        root.present()?;
        Ok(())
    })();
    match result {
        Ok(()) => svg,
        Err(e) => plot_error(e),
    }
}

/// Fig. 1a / 4a: the magnitude of every row before and after calibration, and the reference.
pub fn magnitude_figure(before: &[f64], after: &[f64], reference: &[f64], unit: &str) -> Figure {
    let xs: Vec<f64> = (0..before.len()).map(|i| i as f64).collect();
    Figure {
        name: "magnitude".into(),
        caption: "Magnitude of every reading before and after calibration, and the reference (paper Fig. 1a / 4a).".into(),
        svg: line_chart(
            "Magnitude before and after calibration",
            "row",
            &format!("|B| ({unit})"),
            &xs,
            &[("before: |Bs|", before), ("reference", reference), ("after: corrected", after)],
            None,
        ),
        series: 3,
    }
}

/// Fig. 1b / 4b: the error after calibration, with its ±2σ band where the method has a σ.
pub fn error_figure(after: &[f64], reference: &[f64], std: Option<&[f64]>, unit: &str) -> Figure {
    let xs: Vec<f64> = (0..after.len()).map(|i| i as f64).collect();
    let err: Vec<f64> = after.iter().zip(reference).map(|(a, r)| a - r).collect();
    let band = std.map(|s| {
        let lo: Vec<f64> = err.iter().zip(s).map(|(e, s)| e - 2.0 * s).collect();
        let hi: Vec<f64> = err.iter().zip(s).map(|(e, s)| e + 2.0 * s).collect();
        (lo, hi)
    });
    Figure {
        name: "error".into(),
        caption: match std {
            Some(_) => "Error of the corrected magnitude per row; the grey band is ±2σ of the corrected magnitude (b_std: a reading's noise and the fitted correction's error at the reading, for the GP methods the GP's uncertainty), so that it holds 0 on about 95 % of the rows where the model describes the sensor (paper Fig. 1b / 4b).",
            None => "Error of the corrected magnitude per row (paper Fig. 1b / 4b).",
        }
        .into(),
        svg: line_chart(
            "Error after calibration",
            "row",
            &format!("corrected − reference ({unit})"),
            &xs,
            &[("error after calibration", &err)],
            band.as_ref().map(|(l, h)| (l.as_slice(), h.as_slice())),
        ),
        series: 1,
    }
}

/// Fig. 2: error measures against the number of training rows.
pub fn size_figure(rows: &[usize], series: &[(&str, Vec<f64>)], unit: &str) -> Figure {
    let xs: Vec<f64> = rows.iter().map(|&n| n as f64).collect();
    let s: Vec<(&str, &[f64])> = series.iter().map(|(l, v)| (*l, v.as_slice())).collect();
    Figure {
        name: "training_size".into(),
        caption: "Held-out error against the number of training rows (paper Fig. 2).".into(),
        svg: line_chart(
            "Error against training-set size",
            "training rows",
            &format!("error ({unit})"),
            &xs,
            &s,
            None,
        ),
        series: series.len(),
    }
}

/// Fig. 5: the error curves of every method and kernel on the same test rows, against
/// `reference`, each under its label. Curves worse than 10× the best would flatten every
/// other curve, and the palette has eight colours: the fit labelled `first` (the reported
/// model) has one, then the others from the lowest RMSE on while colours last; what is
/// not drawn is in the table, and the caption names it. They are drawn from the highest
/// RMSE to the lowest, so that no curve hides a smaller one, and `first` last, on top.
pub fn comparison_figure(
    results: &[(String, &crate::ops::CompareResult)],
    reference: &[f64],
    unit: &str,
    first: Option<&str>,
) -> Figure {
    let best = results
        .iter()
        .map(|(_, r)| r.after.rmse)
        .fold(f64::INFINITY, f64::min);
    let mut ordered: Vec<&(String, &crate::ops::CompareResult)> = results.iter().collect();
    let not_first = |label: &str| first != Some(label);
    ordered.sort_by(|(la, a), (lb, b)| {
        not_first(la)
            .cmp(&not_first(lb))
            .then(a.after.rmse.total_cmp(&b.after.rmse))
    });
    let (on_scale, off_scale): (Vec<_>, Vec<_>) = ordered
        .into_iter()
        .partition(|(_, r)| r.after.rmse <= 10.0 * best);
    let names = |rs: &[&(String, &crate::ops::CompareResult)]| {
        rs.iter()
            .map(|(l, _)| l.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let drawn = on_scale.len().min(PALETTE.len());
    let curves: Vec<(String, Vec<f64>)> = on_scale[..drawn]
        .iter()
        .rev()
        .map(|(label, r)| {
            let error = r.corrected.iter().zip(reference).map(|(a, b)| a - b);
            (label.clone(), error.collect())
        })
        .collect();
    let mut caption =
        "Error after calibration on the test rows, for each method and kernel (paper Fig. 5)."
            .to_string();
    if !off_scale.is_empty() {
        caption += &format!(
            " Not drawn, being off the scale (see the table): {}.",
            names(&off_scale)
        );
    }
    if drawn < on_scale.len() {
        caption += &format!(
            " Not drawn, for want of colours (see the table): {}.",
            names(&on_scale[drawn..])
        );
    }
    let n = curves.first().map_or(0, |c| c.1.len());
    let xs: Vec<f64> = (0..n).map(|i| i as f64).collect();
    let s: Vec<(&str, &[f64])> = curves
        .iter()
        .map(|(l, v)| (l.as_str(), v.as_slice()))
        .collect();
    Figure {
        name: "comparison".into(),
        caption,
        svg: line_chart(
            "Error of each method on the test rows",
            "test row",
            &format!("corrected − reference ({unit})"),
            &xs,
            &s,
            None,
        ),
        series: curves.len(),
    }
}

/// Lambert azimuthal equal-area projection of a unit direction onto its hemisphere's
/// disc of radius √2 (the pole at the centre).
fn lambert(u: &Vec3, upper: bool) -> (f64, f64) {
    let z = if upper { u[2] } else { -u[2] };
    let k = (2.0 / (1.0 + z).max(1e-12)).sqrt();
    (k * u[0], k * u[1])
}

/// The directions of `vectors` in one hemisphere, projected, as the dots of a series.
fn direction_dots(
    vectors: impl Iterator<Item = Vec3>,
    upper: bool,
) -> Vec<Circle<(f64, f64), u32>> {
    vectors
        .filter_map(|v| {
            let n = norm(&v);
            (n > 0.0).then(|| v.map(|c| c / n))
        })
        .filter(|u| (u[2] > 0.0) == upper)
        .map(|u| Circle::new(lambert(&u, upper), 2, PALETTE[0].filled()))
        .collect()
}

/// The fill of the coverage figure's cells far from every reading (not a series colour).
const FAR_TINT: RGBColor = RGBColor(245, 212, 200);

/// The readings' directions on the sphere, each hemisphere in an equal-area projection,
/// with the cells of the training readings' `coverage` (filled when covered, tinted
/// where far from every training reading). `which` says what the readings drawn are, for
/// the caption.
pub fn coverage_figure(readings: &[Vec3], coverage: &Coverage, which: &str) -> Figure {
    let far = coverage
        .far_cells()
        .unwrap_or([false; crate::coverage::CELLS]);
    let mut svg = String::new();
    let result = (|| -> Result<(), Box<dyn std::error::Error + '_>> {
        let root = SVGBackend::with_string(&mut svg, (900, 470)).into_drawing_area();
        root.fill(&WHITE)?;
        let title = format!(
            "Orientation coverage: {:.0} % of {} equal-area cells",
            100.0 * coverage.fraction,
            coverage.cells
        );
        let root = root.titled(&title, ("sans-serif", 18))?;
        let halves = root.split_evenly((1, 2));
        let need = crate::coverage::min_per_cell(coverage.counts.iter().sum());
        for (h, area) in halves.iter().enumerate() {
            let upper = h == 0;
            let r = 2f64.sqrt() * 1.05;
            let mut chart = ChartBuilder::on(area)
                .caption(
                    if upper {
                        "upper hemisphere (z > 0)"
                    } else {
                        "lower hemisphere (z < 0)"
                    },
                    ("sans-serif", 14),
                )
                .margin(10)
                .build_cartesian_2d(-r..r, -r..r)?;
            // Covered cells filled, each as its outline on the sphere projected (bands
            // are equal steps of z, sectors equal steps of longitude, as `cell_of`
            // counts them), and under the lines and the points.
            let tau = std::f64::consts::TAU;
            let on_sphere = |z: f64, lon: f64| {
                let rho = (1.0 - z * z).max(0.0).sqrt();
                [rho * lon.cos(), rho * lon.sin(), z]
            };
            for cell in 0..coverage.cells {
                let (band, sector) = (cell / SECTORS, cell % SECTORS);
                let (z0, z1) = (
                    -1.0 + band as f64 * 2.0 / BANDS as f64,
                    -1.0 + (band + 1) as f64 * 2.0 / BANDS as f64,
                );
                let covered = coverage.counts.get(cell).copied().unwrap_or(0) >= need;
                if ((z0 + z1) / 2.0 > 0.0) != upper || !(covered || far[cell]) {
                    continue;
                }
                let lon = |t: usize| {
                    (sector as f64 + t as f64 / 16.0) / SECTORS as f64 * tau - std::f64::consts::PI
                };
                debug_assert_eq!(cell_of(&on_sphere((z0 + z1) / 2.0, lon(8))), cell);
                let outline: Vec<(f64, f64)> = (0..=16)
                    .map(|t| lambert(&on_sphere(z0, lon(t)), upper))
                    .chain(
                        (0..=16)
                            .rev()
                            .map(|t| lambert(&on_sphere(z1, lon(t)), upper)),
                    )
                    .collect();
                let tint = if covered {
                    RGBColor(190, 230, 215)
                } else {
                    FAR_TINT
                };
                chart.draw_series(std::iter::once(Polygon::new(outline, tint.filled())))?;
            }
            // Cell edges: band edges are circles, sector edges are rays.
            let half_bands = BANDS / 2;
            for b in 0..=half_bands {
                let z = b as f64 / half_bands as f64; // |z| of the band edge
                let rad = (2.0 * (1.0 - z)).sqrt();
                let circle: Vec<(f64, f64)> = (0..=96)
                    .map(|t| {
                        let a = t as f64 / 96.0 * tau;
                        (rad * a.cos(), rad * a.sin())
                    })
                    .collect();
                chart.draw_series(std::iter::once(PathElement::new(circle, BLACK.mix(0.25))))?;
            }
            for s in 0..SECTORS {
                let a = s as f64 / SECTORS as f64 * tau - std::f64::consts::PI;
                chart.draw_series(std::iter::once(PathElement::new(
                    vec![(0.0, 0.0), (2f64.sqrt() * a.cos(), 2f64.sqrt() * a.sin())],
                    BLACK.mix(0.25),
                )))?;
            }
            let seen = readings.iter().map(|x| sub(x, &coverage.centre));
            chart.draw_series(direction_dots(seen, upper))?;
        }
        root.present()?;
        Ok(())
    })();
    let far_caption = if far.contains(&true) {
        format!("; cells tinted red lie {:.0}° or more from every training reading: a calibration is extrapolated there, and evaluate, apply and report say how many rows point there", crate::coverage::FAR_DEGREES)
    } else {
        String::new()
    };
    Figure {
        name: "coverage".into(),
        caption: format!(
            "Directions of the {which}, seen from the centre of the training readings, in Lambert equal-area projections of the two hemispheres. Lines mark the {} cells; shaded cells count as covered by the training readings ({:.0} %){far_caption}.",
            coverage.cells,
            100.0 * coverage.fraction
        ),
        svg: match result {
            Ok(()) => svg,
            Err(e) => plot_error(e),
        },
        series: 1,
    }
}

/// The corrected magnitude's standard deviation from the error of a vector model's fitted
/// parameters, by the field's direction in the model's frame, in the coverage figure's
/// projections, over the directions of the training readings as the model corrects them:
/// where the rows determine the calibration and where it is extrapolated. `None` where
/// the model holds no covariance. `whose` says whose parameters they are and `which` what
/// the readings are, for the caption.
pub fn parameter_error_figure(
    model: &dyn crate::calibrate::VectorModel,
    corrected: &[Vec3],
    unit: &str,
    whose: &str,
    which: &str,
) -> Option<Figure> {
    // Pixels of the projected discs (radius √2), each at the direction its centre maps to.
    const PIXELS: usize = 40;
    let r = 2f64.sqrt();
    let step = 2.0 * r / PIXELS as f64;
    let field = model.field();
    let mut pixels = Vec::new();
    for upper in [true, false] {
        for (i, j) in (0..PIXELS).flat_map(|i| (0..PIXELS).map(move |j| (i, j))) {
            let (x, y) = (-r + (i as f64 + 0.5) * step, -r + (j as f64 + 0.5) * step);
            let rho2 = x * x + y * y;
            if rho2 > 2.0 {
                continue;
            }
            // Lambert's inverse: |p|² = 2(1 − z) for the projected hemisphere's z.
            let z = 1.0 - rho2 / 2.0;
            let k = (2.0 / (1.0 + z)).sqrt();
            let u = [x / k, y / k, if upper { z } else { -z }];
            let reading = model.reading_at(&u.map(|c| c * field));
            let std = field * model.relative_magnitude_variance(&reading)?.max(0.0).sqrt();
            pixels.push((upper, x, y, std));
        }
    }
    // The numbers the fit and the parameter table give (the pixels', at other
    // directions, come close). Readings without noise leave nothing to map.
    let (least, most) = model
        .magnitude_std_over_sphere()
        .filter(|(least, _)| *least > 0.0)?;
    // Shades span at least a factor of 10, so that an evenly covered sphere, where the
    // least and the largest are close, comes out light all over.
    let span = (most / least).ln().max(10f64.ln());
    let darkest = least * span.exp();
    let shade = |std: f64| {
        let t = (std / least).ln() / span;
        let mix =
            |a: u8, b: u8| (a as f64 + t.clamp(0.0, 1.0) * (b as f64 - a as f64)).round() as u8;
        // Light cream to dark red, colours no data series uses.
        RGBColor(mix(255, 127), mix(247, 0), mix(236, 0))
    };
    let mut svg = String::new();
    let result = (|| -> Result<(), Box<dyn std::error::Error + '_>> {
        let root = SVGBackend::with_string(&mut svg, (900, 470)).into_drawing_area();
        root.fill(&WHITE)?;
        let sig = |v: f64| crate::metrics::significant(v, 2);
        let title = format!(
            "|B̂|'s σ from the parameters' error: {} to {} {unit} (shades: log, {} light to {} dark)",
            sig(least),
            sig(most),
            sig(least),
            sig(darkest)
        );
        let root = root.titled(&title, ("sans-serif", 18))?;
        for (h, area) in root.split_evenly((1, 2)).iter().enumerate() {
            let upper = h == 0;
            let caption = if upper {
                "upper hemisphere (z > 0)"
            } else {
                "lower hemisphere (z < 0)"
            };
            let bound = r * 1.05;
            let mut chart = ChartBuilder::on(area)
                .caption(caption, ("sans-serif", 14))
                .margin(10)
                .build_cartesian_2d(-bound..bound, -bound..bound)?;
            chart.draw_series(
                pixels
                    .iter()
                    .filter(|p| p.0 == upper)
                    .map(|&(_, x, y, std)| {
                        let half = step / 2.0;
                        Rectangle::new(
                            [(x - half, y - half), (x + half, y + half)],
                            shade(std).filled(),
                        )
                    }),
            )?;
            chart.draw_series(direction_dots(corrected.iter().copied(), upper))?;
        }
        root.present()?;
        Ok(())
    })();
    Some(Figure {
        name: "parameter_error".into(),
        caption: format!(
            "The standard deviation of the corrected magnitude that the error of {whose} fitted parameters gives, by the field's direction (in the model's frame, in the projections of the coverage figure); the dots are the {which}, corrected. Away from the training readings the parameters are extrapolated: where those cover part of the sphere, the calibration holds near them only, and a sensor the model does not describe (a non-linear one) can miss by far more than this there."
        ),
        svg: match result {
            Ok(()) => svg,
            Err(e) => plot_error(e),
        },
        series: 1,
    })
}

/// An HTML table. Cells are written as given.
pub fn table(header: &[&str], rows: &[Vec<String>]) -> String {
    let mut s = String::from("<table>\n<tr>");
    for h in header {
        let _ = write!(s, "<th>{}</th>", escape(h));
    }
    s.push_str("</tr>\n");
    for r in rows {
        s.push_str("<tr>");
        for c in r {
            let _ = write!(s, "<td>{}</td>", escape(c));
        }
        s.push_str("</tr>\n");
    }
    s.push_str("</table>\n");
    s
}

/// A number as the report's tables show it: 6 significant digits.
pub fn num(v: f64) -> String {
    if !v.is_finite() {
        return "–".into();
    }
    crate::metrics::significant(v, 6)
}

pub fn metrics_row(label: &str, m: &Metrics) -> Vec<String> {
    vec![
        label.to_string(),
        num(m.mae),
        num(m.rmse),
        num(m.mape),
        num(m.p2p),
        num(m.max_abs),
    ]
}

pub const METRIC_HEADER: [&str; 6] = ["", "MAE", "RMSE", "MAPE %", "p2p", "max |error|"];

pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A part of a report: a heading, text/HTML, and figures.
pub struct Section {
    pub heading: String,
    pub html: String,
    pub figures: Vec<Figure>,
}

/// The whole report as one self-contained HTML page. `data_json` is embedded verbatim
/// (the numbers behind the tables, for machines).
pub fn html(title: &str, sections: &[Section], data_json: &str) -> String {
    let mut s = String::new();
    let _ = write!(
        s,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>\n\
body {{ font-family: sans-serif; max-width: 960px; margin: 2em auto; color: #222; line-height: 1.4; }}\n\
table {{ border-collapse: collapse; margin: 0.8em 0; font-size: 0.92em; }}\n\
th, td {{ border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: right; }}\n\
th:first-child, td:first-child {{ text-align: left; }}\n\
figure {{ margin: 1.2em 0; }} figcaption {{ font-size: 0.9em; color: #555; }}\n\
</style>\n</head>\n<body>\n<h1>{}</h1>\n",
        escape(title),
        escape(title)
    );
    for sec in sections {
        let _ = writeln!(s, "<h2>{}</h2>", escape(&sec.heading));
        s.push_str(&sec.html);
        for f in &sec.figures {
            // Inline the SVG without its XML prolog.
            let body = f.svg.trim_start_matches(|c| c != '<');
            let body = if body.starts_with("<?xml") {
                &body[body.find("?>").map_or(0, |i| i + 2)..]
            } else {
                body
            };
            let _ = writeln!(
                s,
                "<figure id=\"{}\">\n{}\n<figcaption>{} (<a href=\"{}.svg\">{}.svg</a>)</figcaption>\n</figure>",
                f.name,
                body.trim(),
                escape(&f.caption),
                f.name,
                f.name
            );
        }
    }
    let _ = write!(
        s,
        "<script type=\"application/json\" id=\"data\">\n{}\n</script>\n</body>\n</html>\n",
        data_json.replace("</", "<\\/")
    );
    s
}

/// Writes `report.html` and every figure as `<name>.svg` into `dir`, each file whole or
/// not at all.
pub fn write_report(dir: &std::path::Path, html: &str, figures: &[Figure]) -> crate::Result<()> {
    crate::io::create_folder(dir)?;
    for f in figures {
        crate::io::write_text(&dir.join(format!("{}.svg", f.name)), &f.svg)?;
    }
    crate::io::write_text(&dir.join("report.html"), html)
}

fn label(method: crate::calibrate::Method, kernel: &Option<String>) -> String {
    crate::ops::fit_label(method, kernel.as_deref())
}

fn plus_minus(v: f64, se: Option<f64>) -> String {
    match se {
        Some(se) if se.is_finite() => format!("{} ± {}", num(v), num(se)),
        _ => num(v),
    }
}

/// Rows of Eq. 13's parameters: the offset z and S's diagonal (`vectors`), and N above
/// its diagonal, with their standard errors where known.
fn eq13_rows(
    vectors: [crate::linalg::Vec3; 2],
    n: &crate::linalg::Mat3,
    stderr: Option<([crate::linalg::Vec3; 2], crate::linalg::Mat3)>,
) -> Vec<Vec<String>> {
    let mut rows = Vec::new();
    for (k, name) in ["offset z", "scale S"].iter().enumerate() {
        for i in 0..3 {
            rows.push(vec![
                format!("{name}[{i}]"),
                plus_minus(vectors[k][i], stderr.map(|s| s.0[k][i])),
            ]);
        }
    }
    for (name, (i, j)) in [("N xy", (0, 1)), ("N xz", (0, 2)), ("N yz", (1, 2))] {
        rows.push(vec![
            name.into(),
            plus_minus(n[i][j], stderr.map(|s| s.1[i][j])),
        ]);
    }
    rows
}

/// What a GP's hyperparameters act on, for the methods with one. They are those of its
/// own scaled problem; without saying so, a noise variance of 1e-5 next to a sensor
/// noise of 1 nT reads as a contradiction.
pub fn hyperparameter_scales(model: &crate::calibrate::Model) -> Option<&'static str> {
    use crate::calibrate::{HybridInputs, Model};
    Some(match model {
        Model::Gpr(_) => "The kernel's hyperparameters act on inputs min-max scaled to [0, 1] and on targets normalised to zero mean and unit variance. The noise σ is in the data's units.",
        Model::Hybrid(m) => match m.gp_inputs {
            HybridInputs::Direction => "The kernel's hyperparameters act on unit directions and on targets normalised to zero mean and unit variance. The GP's noise σ is relative: a fraction of the field strength.",
            HybridInputs::VectorOverField => "The kernel's hyperparameters act on the corrected vectors over the fitted field strength (the direction, and the relative field strength, which varied over the training rows) and on targets normalised to zero mean and unit variance. The GP's noise σ is relative: a fraction of the field strength.",
        },
        _ => return None,
    })
}

/// Parameters of a vector model with their standard errors, as table rows.
pub fn parameter_rows(model: &crate::calibrate::Model) -> Vec<Vec<String>> {
    use crate::calibrate::Model;
    let pm = plus_minus;
    let mut rows = Vec::new();
    match model {
        Model::Ellipsoid(m) => {
            for i in 0..3 {
                rows.push(vec![
                    format!("offset b[{i}]"),
                    pm(m.offset[i], m.stderr.as_ref().map(|s| s.offset[i])),
                ]);
            }
            for i in 0..3 {
                for j in i..3 {
                    rows.push(vec![
                        format!("A[{i}][{j}]"),
                        pm(m.matrix[i][j], m.stderr.as_ref().map(|s| s.matrix[i][j])),
                    ]);
                }
            }
            rows.push(vec![
                "field F".into(),
                pm(m.field, m.stderr.as_ref().and_then(|s| s.field)),
            ]);
        }
        Model::Linear9(m) => {
            let se = m.stderr.as_ref();
            rows.extend(eq13_rows(
                [m.offset, m.scale],
                &m.nonorthogonality,
                se.map(|s| ([s.offset, s.scale], s.nonorthogonality)),
            ));
        }
        Model::Cubic(m) => {
            let se = m.stderr.as_ref();
            rows.extend(eq13_rows(
                [m.offset, m.scale],
                &m.nonorthogonality,
                se.map(|s| ([s.offset, s.scale], s.nonorthogonality)),
            ));
            for i in 0..3 {
                rows.push(vec![
                    format!("cubic c[{i}]"),
                    pm(m.cubic[i], se.map(|s| s.cubic[i])),
                ]);
            }
            if let Some(f) = m.f_statistic {
                let verdict = if f < m.f_points().0 {
                    "not told from noise"
                } else {
                    "significant"
                };
                let blocks = se
                    .and_then(|s| s.correlated_rows?.blocks)
                    .map_or(String::new(), |g| format!(", from {g} blocks of rows"));
                rows.push(vec![
                    "F of the cubic terms".into(),
                    format!("{} ({verdict}{blocks})", num(f)),
                ]);
            }
        }
        Model::Gpr(m) => {
            for (k, v) in &m.hyperparameters {
                rows.push(vec![k.clone(), num(*v)]);
            }
            rows.push(vec!["noise σ".into(), num(m.noise_std)]);
            if let Some(bound) = m.sensor_noise.sigma {
                rows.push(vec![
                    format!("noise bound σ ({})", m.sensor_noise.source.describe()),
                    num(bound),
                ]);
            }
        }
        Model::Hybrid(m) => {
            // Chosen from the rows unless --base gave it, so it is not the method's name.
            rows.push(vec!["base".into(), m.base_method.name().into()]);
            for (k, v) in &m.hyperparameters {
                rows.push(vec![k.clone(), num(*v)]);
            }
            rows.push(vec!["GP noise σ (relative)".into(), num(m.noise_std)]);
            if let Some(v) = &m.block_validation {
                rows.push(vec![
                    "noise chosen on held-out blocks".into(),
                    format!(
                        "{} × the likelihood's variance, on {} blocks of consecutive rows: {}",
                        v.noise_factor,
                        v.blocks,
                        v.outcome()
                    ),
                ]);
                // The GP's noise is then a smoothing parameter, and can exceed the field
                // itself where the GP corrects nothing; b_std takes another.
                let absolute = m.base_field().map_or(String::new(), |f| {
                    format!(" ({} in the data's units)", num(m.reading_noise() * f))
                });
                rows.push(vec![
                    "a reading's relative noise in b_std".into(),
                    format!(
                        "{}{absolute}, what the GP missed on the held-out blocks (or the likelihood's noise, where more)",
                        num(m.reading_noise())
                    ),
                ]);
            }
        }
    }
    if let Some((least, most)) = model
        .as_vector_model()
        .and_then(|m| m.magnitude_std_over_sphere())
    {
        rows.push(vec![
            "|B̂|'s σ from these errors".into(),
            format!(
                "{} to {} over the sphere of directions, least near the attitudes recorded",
                crate::metrics::significant(least, 2),
                crate::metrics::significant(most, 2)
            ),
        ]);
    }
    // Older files, without the covariance, give no b_std.
    if let Some(m) = model.as_vector_model().filter(|m| m.has_covariance()) {
        let noise = crate::metrics::significant(m.reading_noise(), 3);
        let residual = crate::metrics::significant(m.residual_rms(), 3);
        rows.push(vec![
            "a reading's noise in b_std".into(),
            if m.reading_noise() > m.residual_rms() {
                format!("{noise}, what the fit would miss on held-out blocks of consecutive rows (the residual RMS is {residual})")
            } else {
                format!("{noise}, the residual RMS")
            },
        ]);
    }
    // A hybrid's rows leave out its base's parameters, and so their errors (and its
    // correlated_rows would rebuild the base from its JSON for nothing).
    let correlated = match model {
        Model::Hybrid(_) => None,
        _ => model.correlated_rows(),
    };
    if let Some(c) = correlated {
        let how = match c.blocks {
            Some(g) => format!("from {g} blocks of consecutive rows"),
            None => "taking the rows as independent, which understates them".into(),
        };
        rows.push(vec![
            "standard errors".into(),
            format!(
                "{how} (the residuals' lag-1 autocorrelation is {:.2})",
                c.lag1_autocorrelation
            ),
        ]);
    }
    if let Some((m, o)) = model.inducing_optimization() {
        rows.push(vec![
            format!("{m} inducing points moved: bound"),
            format!(
                "{} → {} ({} evaluations)",
                num(o.bound_before),
                num(model.lml().unwrap_or(f64::NAN)),
                o.evaluations
            ),
        ]);
    }
    rows
}

/// The report of `tamcal paper --out DIR`.
pub fn paper_report(p: &crate::paper::PaperResults) -> crate::Result<(String, Vec<Figure>)> {
    use crate::calibrate::{Method, TrainingData};
    use crate::ops::FitSpec;
    use crate::simulate::{simulate, Field, Sensor};
    let sim = &p.simulation;
    let f1 = magnitude_figure(&sim.before, &sim.after, &sim.reference, "nT");
    let f2 = error_figure(&sim.after, &sim.reference, Some(&sim.after_std), "nT");
    let ts = &p.training_size;
    let rows: Vec<usize> = ts.rows.iter().map(|r| r.train_rows).collect();
    let f3 = size_figure(
        &rows,
        &[
            ("gpr MAE", ts.rows.iter().map(|r| r.gpr.mae).collect()),
            ("gpr RMSE", ts.rows.iter().map(|r| r.gpr.rmse).collect()),
            (
                "gpr unconstrained RMSE",
                ts.rows.iter().map(|r| r.gpr_unconstrained.rmse).collect(),
            ),
            (
                "hybrid RMSE",
                ts.rows.iter().map(|r| r.hybrid.rmse).collect(),
            ),
        ],
        "nT",
    );
    let first = &p.kernels.first_seed;
    let samples = simulate(
        &Sensor::default(),
        Field::Constant(crate::paper::FIELD),
        sim.samples,
        sim.seed,
    );
    let test_ref: Vec<f64> = samples[sim.train_rows..]
        .iter()
        .map(|s| s.reference)
        .collect();
    let labelled: Vec<_> = first.results.iter().map(|r| (r.label(), r)).collect();
    let f4 = comparison_figure(&labelled, &test_ref, "nT", None);
    let train: Vec<Vec3> = samples[..sim.train_rows]
        .iter()
        .map(|s| s.measured)
        .collect();
    let train_ref: Vec<f64> = samples[..sim.train_rows]
        .iter()
        .map(|s| s.reference)
        .collect();
    let cov = crate::coverage::coverage(&train, None);
    let f5 = coverage_figure(&train, &cov, "training readings");

    let mut sections = Vec::new();
    sections.push(Section {
        heading: "§2.1 Simulation".into(),
        html: format!(
            "<p>Table 1 sensor, |Bg| = 50 000 nT, σ = 1 nT, {} attitudes (seed {}); <code>gpr</code> with the RBF kernel trained on the first {} rows. Peak-to-peak over all rows {} nT → {} nT (paper: {} → {}).</p>\n{}",
            sim.samples,
            sim.seed,
            sim.train_rows,
            num(sim.all_before.p2p),
            num(sim.all_after.p2p),
            crate::paper::reference::SIM_P2P_BEFORE,
            crate::paper::reference::SIM_P2P_AFTER,
            table(
                &METRIC_HEADER,
                &[
                    metrics_row("held-out rows, before", &sim.test_before),
                    metrics_row("held-out rows, gpr", &sim.test_after),
                    metrics_row("held-out rows, gpr unconstrained", &sim.test_after_unconstrained),
                ]
            )
        ),
        figures: vec![f1, f2],
    });
    let pr = &p.protocol;
    let mut prow: Vec<Vec<String>> = vec![vec![
        "noise floor (perfect correction)".into(),
        num(pr.median_noise_floor),
        "".into(),
        num(pr.median_noise_floor_p2p),
        "".into(),
        "".into(),
    ]];
    for m in &pr.methods {
        prow.push(vec![
            m.method.clone(),
            num(m.median_rmse),
            num(m.median_mae),
            num(m.median_p2p),
            m.median_lml.map_or("–".into(), num),
            format!("{:.2}", m.noise_kept),
        ]);
    }
    let mut trows = Vec::new();
    for m in &pr.methods {
        let mut r = vec![m.method.clone()];
        r.extend(m.transfer_rmse.iter().map(|(_, v)| num(*v)));
        trows.push(r);
    }
    // Where gpr's field gauge would warn of another field, beside what gpr scores there.
    let n_seeds = pr.seeds.len();
    for m in pr
        .methods
        .iter()
        .filter(|m| !m.transfer_gauge_warned.is_empty())
    {
        let mut r = vec![format!("{}: field gauge warned", m.method)];
        r.extend(
            m.transfer_gauge_warned
                .iter()
                .map(|(_, k)| format!("{k} of {n_seeds} seeds")),
        );
        trows.push(r);
    }
    let fields: Vec<String> = pr.methods[0]
        .transfer_rmse
        .iter()
        .map(|(f, _)| format!("{f:.0} nT"))
        .collect();
    let mut theader: Vec<&str> = vec!["method"];
    theader.extend(fields.iter().map(|s| s.as_str()));
    sections.push(Section {
        heading: "Protocol over seeds, and transfer to other fields".into(),
        html: format!(
            "<p>Medians over seeds {}–{} (96 samples, 80 train / 16 test). The unconstrained gpr fit has a higher likelihood (by more than {}) on {} of {} seeds. {}. {}.</p>\n{}\n<p>Transfer: median RMSE (nT) on the same held-out attitudes of the same sensor in other fields, all models trained at 50 000 nT.</p>\n{}",
            pr.seeds.first().unwrap_or(&0),
            pr.seeds.last().unwrap_or(&0),
            crate::paper::LML_TIE,
            pr.unconstrained_higher_lml,
            pr.seeds.len(),
            upper_first(crate::paper::NOISE_KEPT_MEANING),
            crate::paper::PROTOCOL_LML_MEANING,
            table(&["method", "RMSE", "MAE", "p2p", "LML", "noise kept"], &prow),
            table(&theader, &trows)
        ),
        figures: vec![],
    });
    let srows: Vec<Vec<String>> = ts
        .rows
        .iter()
        .map(|r| {
            vec![
                r.train_rows.to_string(),
                num(r.gpr.mae),
                num(r.gpr.rmse),
                num(r.gpr.mape),
                format!("{:.2}", r.gpr_noise_kept),
                num(r.gpr_unconstrained.rmse),
                format!("{:.2}", r.gpr_unconstrained_noise_kept),
                num(r.hybrid.rmse),
            ]
        })
        .collect();
    sections.push(Section {
        heading: "§2.2 Training-set size".into(),
        html: format!(
            "<p>{} samples; the same last {} held out. Paper: MAE, RMSE and MAPE below 1 from 60 samples, stable from about 100.</p>\n{}",
            ts.samples,
            ts.test_rows,
            table(&["training rows", "gpr MAE", "gpr RMSE", "gpr MAPE %", "gpr noise kept", "unconstrained RMSE", "unconstrained noise kept", "hybrid RMSE"], &srows)
        ),
        figures: vec![f3],
    });
    let krows: Vec<Vec<String>> = p
        .kernels
        .ranked
        .iter()
        .map(|r| {
            let mut row = vec![
                label(r.method, &r.kernel),
                num(r.median_rmse),
                num(r.median_mae),
                num(r.median_mape),
                num(r.median_p2p),
            ];
            match r.paper {
                Some((a, b, c)) => row.extend([num(a), num(b), num(c)]),
                None => row.extend(["".into(), "".into(), "".into()]),
            }
            row
        })
        .collect();
    let frows: Vec<Vec<String>> = first
        .results
        .iter()
        .map(|r| metrics_row(&r.label(), &r.after))
        .collect();
    sections.push(Section {
        heading: "§3.2 Kernels and methods (Table 3, Fig. 5)".into(),
        html: format!(
            "<p>Medians over seeds, ranked by RMSE, with the paper's experiment beside.</p>\n{}\n<p>Seed {} alone (the curves below):</p>\n{}",
            table(&["method / kernel", "RMSE", "MAE", "MAPE %", "p2p", "paper RMSE", "paper MAE", "paper MAPE"], &krows),
            sim.seed,
            table(&METRIC_HEADER, &frows)
        ),
        figures: vec![f4],
    });
    let vec_html = {
        let mut h = String::from("<p>Fitted on the training rows of seed 1; simulated: z = (40, −9, 194) nT, S = (1.005, 1.005, 0.999), N: xy −0.0088, xz −0.0031, yz 0.0171, and no cubic error (c = 0).</p>\n");
        for m in [Method::Linear9, Method::Cubic, Method::Ellipsoid] {
            let f = FitSpec::with_method(m).fit(
                &TrainingData {
                    readings: &train,
                    reference: Some(&train_ref),
                },
                &|_, _| {},
            )?;
            let _ = write!(
                h,
                "<h3>{}</h3>\n{}",
                m.name(),
                table(
                    &["parameter", "value ± standard error"],
                    &parameter_rows(&f.model)
                )
            );
        }
        h
    };
    sections.push(Section {
        heading: "Vector models: parameters".into(),
        html: vec_html,
        figures: vec![],
    });
    let sv = &p.survey;
    let svrows: Vec<Vec<String>> = sv
        .methods
        .iter()
        .map(|(m, v, _)| vec![m.clone(), num(*v)])
        .collect();
    sections.push(Section {
        heading: "A non-linear sensor in a survey".into(),
        html: format!(
            "<p>K3 = {:e}; trained on {} samples at 50 000 nT; tested on {} rows in fields {:.0}–{:.0} nT. Median after-RMSE (nT) over seeds.</p>\n{}",
            sv.k3,
            sv.train_samples,
            sv.test_rows,
            sv.field_range.0,
            sv.field_range.1,
            table(&["method", "RMSE"], &svrows)
        ),
        figures: vec![],
    });
    sections.push(Section {
        heading: "Orientation coverage".into(),
        html: String::new(),
        figures: vec![f5],
    });
    let figures: Vec<Figure> = sections
        .iter()
        .flat_map(|s| s.figures.iter().cloned())
        .collect();
    let json = serde_json::to_string(p).expect("serialisable");
    Ok((
        html("tamcal: the paper's experiments", &sections, &json),
        figures,
    ))
}

/// What the report of one model on one data file shows.
pub struct ModelReportInput<'a> {
    pub model_path: &'a str,
    pub file: &'a crate::model_file::ModelFile,
    pub model: &'a crate::calibrate::Model,
    /// The evaluated rows.
    pub eval: &'a crate::dataset::Dataset,
    pub eval_reference: &'a [f64],
    /// Rows every method is fitted on for the comparison (`None`: no comparison).
    pub train: Option<(&'a crate::dataset::Dataset, Vec<f64>)>,
    pub unit: &'a str,
    /// Where the evaluated rows include the model's training rows, the warning that says
    /// so ([`crate::ops::in_sample_warning`]): the report keeps it beside its scores.
    pub in_sample: Option<&'a str>,
}

/// The report of `tamcal report MODEL DATA --out DIR`; also returns the evaluation whose
/// numbers its first table shows.
pub fn model_report(
    r: &ModelReportInput,
) -> crate::Result<(String, Vec<Figure>, crate::ops::Evaluation)> {
    use crate::calibrate::{magnitudes, Correction, TrainingData};
    let c = r.model.correct(&r.eval.readings)?;
    let before = magnitudes(&r.eval.readings);
    let eval = crate::ops::Evaluation::of(&r.eval.readings, &c, r.eval_reference);
    let f1 = magnitude_figure(&before, &c.magnitude, r.eval_reference, r.unit);
    let f2 = error_figure(&c.magnitude, r.eval_reference, c.std.as_deref(), r.unit);
    let mut sections = vec![Section {
        heading: "Evaluation".into(),
        html: format!(
            "<p>Model <code>{}</code> ({}{}), fitted on {} rows of <code>{}</code> (rows {}, reference: {}), evaluated on {} rows of <code>{}</code>.</p>\n{}{}",
            escape(r.model_path),
            r.file.method.name(),
            r.file.kernel.as_ref().map_or(String::new(), |k| format!(", kernel {k}")),
            r.file.training.rows,
            escape(&r.file.training.source),
            r.file.training.row_range,
            escape(&r.file.training.reference),
            r.eval.len(),
            escape(&r.eval.path),
            r.in_sample.map_or(String::new(), |w| format!("<p><strong>In-sample:</strong> {}.</p>\n", escape(w))),
            table(&METRIC_HEADER, &[metrics_row("before", &eval.before), metrics_row("after", &eval.after)])
        ) + &eval.within_two_std.map_or(String::new(), |w| {
            format!("<p>{}</p>\n", escape(&crate::tables::within_two_std_sentence(w)))
        }),
        figures: vec![f1, f2],
    }];
    if !r.file.warnings.is_empty() {
        let mut h = String::from("<ul>\n");
        for w in &r.file.warnings {
            let _ = writeln!(h, "<li>{}</li>", escape(w));
        }
        h.push_str("</ul>\n");
        sections.push(Section {
            heading: "Warnings from the fit".into(),
            html: h,
            figures: vec![],
        });
    }
    let scales = hyperparameter_scales(r.model).map_or(String::new(), |t| format!("<p>{t}</p>\n"));
    sections.push(Section {
        heading: "Fitted parameters".into(),
        html: scales
            + &table(
                &["parameter", "value ± standard error"],
                &parameter_rows(r.model),
            ),
        figures: vec![],
    });
    if let Some((train, train_ref)) = &r.train {
        // The model itself has the first row, as it was fitted (its options, its rows), in
        // place of a refit with the defaults: the report is about it, and a refit would be
        // missing above 1 500 rows, where exact GPs take minutes and the refits keep to
        // what is quick. A hybrid's refits take the model's base, which `auto` need not
        // take again (the model may have been fitted with --base).
        let own_base = r.model.base_method();
        let own_label = format!(
            "{} (this model)",
            crate::ops::based_fit_label(r.file.method, own_base, r.file.kernel.as_deref())
        );
        let mut base = crate::ops::FitSpec::default();
        if let Some(b) = own_base {
            base.base = crate::calibrate::HybridBase::Given(b);
        }
        let is_own = |s: &crate::ops::FitSpec| {
            s.method == r.file.method
                && (!s.method.has_kernel()
                    || crate::ops::fit_label(s.method, Some(&s.gp.kernel))
                        == crate::ops::fit_label(s.method, r.file.kernel.as_deref()))
        };
        let specs: Vec<_> = crate::ops::comparison_specs(&base)
            .into_iter()
            .filter(|s| !is_own(s))
            .filter(|s| !s.method.has_kernel() || train.len() <= 1500)
            .collect();
        let (cmp, failures) = crate::ops::compare(
            &specs,
            TrainingData {
                readings: &train.readings,
                reference: Some(train_ref),
            },
            &r.eval.readings,
            r.eval_reference,
            &|_, _| {},
        )?;
        let own = crate::ops::CompareResult {
            method: r.file.method,
            kernel: r.model.kernel(),
            after: eval.after,
            // Not shown in the report, and not measured here.
            fit_seconds: 0.0,
            lml: r.model.lml(),
            base: own_base,
            within_two_std: eval.within_two_std,
            corrected: c.magnitude.clone(),
            warnings: r.file.warnings.clone(),
            notes: Vec::new(),
        };
        let labelled: Vec<(String, &crate::ops::CompareResult)> =
            std::iter::once((own_label.clone(), &own))
                .chain(cmp.results.iter().map(|x| (x.label(), x)))
                .collect();
        let rows: Vec<Vec<String>> = labelled
            .iter()
            .map(|(label, x)| {
                let mark = if x.warnings.is_empty() { "" } else { " *" };
                let mut row = metrics_row(&format!("{label}{mark}"), &x.after);
                row.push(
                    x.within_two_std
                        .map_or("–".into(), |w| format!("{:.1} %", 100.0 * w)),
                );
                row
            })
            .collect();
        let header: Vec<&str> = METRIC_HEADER
            .iter()
            .copied()
            .chain(["within ±2σ"])
            .collect();
        let mut note = format!(
            "<p>The model as it was fitted, and every other method fitted with its defaults on the {} training rows, scored on the evaluated rows; the last column is the share of rows whose reference lies within ±2σ of the corrected magnitude, σ being the method's standard deviation of it (about 95 % where σ is right; – for a method without one).",
            train.len()
        );
        if train.len() > 1500 {
            note += " Other GP methods are left out above 1500 training rows.";
        }
        for (s, e) in failures {
            let _ = write!(
                note,
                " {} could not be fitted: {}.",
                s.method.name(),
                escape(&e.to_string())
            );
        }
        note += "</p>\n";
        // A fit that warned may score best for the wrong reason (gpr learning a constant
        // reference), so its warnings stand under the table that ranks it.
        let mut warned = String::new();
        let by_text = crate::ops::texts_by_label(
            labelled
                .iter()
                .map(|(label, x)| (label.clone(), x.warnings.as_slice())),
        );
        if !by_text.is_empty() {
            warned.push_str(
                "<p>* The fit gave a warning; its scores may not mean what they seem:</p>\n<ul>\n",
            );
            for (text, labels) in by_text {
                let _ = writeln!(
                    warned,
                    "<li>{}: {}</li>",
                    escape(&labels.join(", ")),
                    escape(text)
                );
            }
            warned.push_str("</ul>\n");
        }
        sections.push(Section {
            heading: "All methods on the same rows (Table 3, Fig. 5)".into(),
            html: note + &table(&header, &rows) + &warned,
            figures: vec![comparison_figure(
                &labelled,
                r.eval_reference,
                r.unit,
                Some(&own_label),
            )],
        });
    }
    // Transfer: the error by reference field, when the evaluated rows span several.
    let (lo, hi) = range_of(r.eval_reference.iter());
    let transfer_html = if hi - lo > 1e-6 * hi.abs() && r.eval.len() >= 8 {
        let mut idx: Vec<usize> = (0..r.eval.len()).collect();
        idx.sort_by(|&a, &b| r.eval_reference[a].total_cmp(&r.eval_reference[b]));
        let mut rows = Vec::new();
        for q in 0..4 {
            let part = &idx[q * idx.len() / 4..(q + 1) * idx.len() / 4];
            let m: Vec<f64> = part.iter().map(|&i| c.magnitude[i]).collect();
            let rf: Vec<f64> = part.iter().map(|&i| r.eval_reference[i]).collect();
            let mm = Metrics::of(&m, &rf);
            rows.push(vec![
                format!("{}–{}", num(rf[0]), num(rf[rf.len() - 1])),
                part.len().to_string(),
                num(mm.rmse),
                num(mm.mae),
            ]);
        }
        format!("<p>Error after calibration by reference field (quarters of the evaluated rows).</p>\n{}", table(&["reference field", "rows", "RMSE", "MAE"], &rows))
    } else {
        // `lo` is padded for a figure's axis; the field itself is the rows' mean.
        let field = r.eval_reference.iter().sum::<f64>() / r.eval_reference.len().max(1) as f64;
        let rounding = |train: f64| 1e-9 * train.abs();
        match r.file.training.reference_range() {
            // A single field, but another than the training one: the scores above are
            // the transfer.
            Some((train_lo, train_hi))
                if field < train_lo - rounding(train_lo) || field > train_hi + rounding(train_hi) =>
            format!(
                "<p>The reference is constant over the evaluated rows, at {}, outside the training rows' reference of {}: the scores above measure how the calibration transfers to that field strength.</p>\n",
                num(field),
                if train_hi > train_lo { format!("{}–{}", num(train_lo), num(train_hi)) } else { num(train_lo) }
            ),
            _ => "<p>The reference is constant over the evaluated rows, so how the calibration transfers to another field strength cannot be measured here: evaluate on a file recorded in another field, or see <code>tamcal paper</code>.</p>\n".to_string(),
        }
    };
    // gpr's own field gauge says in what field the rows were recorded, which gpr's
    // corrected magnitudes do not.
    let reading = crate::ops::gauge_reading(r.model, &r.file.coverage, &r.eval.readings);
    let shift = match (reading, r.file.training.reference_range()) {
        (Some((gauged, misfit)), Some(reference)) => {
            match crate::ops::field_shift(&gauged, misfit, reference) {
                Some(t) => format!(
                    "<p><strong>Another field:</strong> {}.</p>\n",
                    escape(&upper_first(&t))
                ),
                None if gauged.count() > 0 => format!(
                    "<p>The model's field gauge, an ellipsoid fitted on its training rows, read the {} evaluated rows at training attitudes as recorded in a field of {} (standard deviation {}): within its margin of the training reference, so in the field gpr was trained in.</p>\n",
                    gauged.count(),
                    num(gauged.mean()),
                    num(gauged.sd())
                ),
                None => String::new(),
            }
        }
        _ => String::new(),
    };
    sections.push(Section {
        heading: "Transfer to other field strengths".into(),
        html: transfer_html + &shift,
        figures: vec![],
    });
    let (train_readings, which) = match &r.train {
        Some((t, _)) => (&t.readings, "training readings"),
        None => (
            &r.eval.readings,
            "evaluated readings (this file does not hold the model's training rows)",
        ),
    };
    // The cells are the model's own (those of its training rows, and the ones far from
    // them), whichever readings are drawn in them.
    let mut coverage_figures = vec![coverage_figure(train_readings, &r.file.coverage, which)];
    // A hybrid's base, whose parameters' error the hybrid's b_std holds.
    let base = match r.model {
        crate::calibrate::Model::Hybrid(h) => Some(h.base_model()?),
        _ => None,
    };
    let (vector_model, whose) = match &base {
        Some(b) => (b, "its base's"),
        None => (r.model, "the model's"),
    };
    if let Some(v) = vector_model.as_vector_model() {
        let corrected = v.correct_vectors(train_readings);
        coverage_figures.extend(parameter_error_figure(v, &corrected, r.unit, whose, which));
    }
    let far =
        crate::ops::far_attitudes(r.file.coverage.far_readings(&r.eval.readings), r.eval.len())
            .map_or(String::new(), |t| {
                format!("<p>{}.</p>\n", escape(&upper_first(&t)))
            });
    sections.push(Section {
        heading: "Orientation coverage".into(),
        html: format!("<p>Coverage of the model's training rows as recorded in the model: {:.0} % of the sphere.</p>\n{far}", 100.0 * r.file.coverage.fraction),
        figures: coverage_figures,
    });
    let figures: Vec<Figure> = sections
        .iter()
        .flat_map(|s| s.figures.iter().cloned())
        .collect();
    let json = serde_json::to_string(&eval).expect("serialisable");
    Ok((
        html(&format!("tamcal report: {}", r.eval.path), &sections, &json),
        figures,
        eval,
    ))
}

/// `text` with its first letter in upper case, to open a sentence.
fn upper_first(text: &str) -> String {
    let mut c = text.chars();
    c.next()
        .map(|f| f.to_uppercase().chain(c).collect())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::{CubicModel, CubicStderr, EllipsoidMode, Model};
    use crate::lsq::CorrelatedRows;

    #[test]
    fn a_cubic_model_shows_eq_13_and_its_coefficients_with_their_errors() {
        let n = [[1.0, 0.01, 0.02], [0.0, 1.0, 0.03], [0.0, 0.0, 1.0]];
        let model = CubicModel {
            offset: [40.0, -9.0, 194.0],
            scale: [1.005, 1.005, 0.999],
            nonorthogonality: n,
            cubic: [1e-3, 2e-3, 3e-3],
            stderr: Some(CubicStderr {
                offset: [0.1; 3],
                scale: [1e-5; 3],
                nonorthogonality: [[0.0, 4e-6, 5e-6], [0.0, 0.0, 6e-6], [0.0; 3]],
                cubic: [2e-5; 3],
                correlated_rows: None,
            }),
            mode: EllipsoidMode::Reference,
            field: 50_000.0,
            residual_rms: 1.0,
            f_statistic: Some(1.5),
            cubic_share: Some(0.01),
            f_dof: Some(84),
            // Only that the model has one matters here.
            covariance: Some(crate::lsq::Covariance(
                (0..12)
                    .map(|i| (0..12).map(|j| if i == j { 1e-12 } else { 0.0 }).collect())
                    .collect(),
            )),
            held_out_rms: None,
        };
        let rows = parameter_rows(&Model::Cubic(model.clone()));
        let names: Vec<&str> = rows.iter().map(|r| r[0].as_str()).collect();
        assert_eq!(
            names,
            [
                "offset z[0]",
                "offset z[1]",
                "offset z[2]",
                "scale S[0]",
                "scale S[1]",
                "scale S[2]",
                "N xy",
                "N xz",
                "N yz",
                "cubic c[0]",
                "cubic c[1]",
                "cubic c[2]",
                "F of the cubic terms",
                "|B̂|'s σ from these errors",
                "a reading's noise in b_std"
            ]
        );
        assert_eq!(rows[14][1], "1.00, the residual RMS");
        assert_eq!(rows[0][1], format!("{} ± {}", num(40.0), num(0.1)));
        assert_eq!(rows[7][1], format!("{} ± {}", num(0.02), num(5e-6)));
        assert_eq!(rows[11][1], format!("{} ± {}", num(3e-3), num(2e-5)));
        assert_eq!(rows[12][1], format!("{} (not told from noise)", num(1.5)));
        // Correlated rows: F is judged against F(3, 17), and the table says where the
        // errors come from.
        let mut model = model;
        model.stderr.as_mut().unwrap().correlated_rows = Some(CorrelatedRows {
            lag1_autocorrelation: 0.654,
            blocks: Some(20),
        });
        model.f_statistic = Some(3.0);
        model.held_out_rms = Some(1.25);
        let rows = parameter_rows(&Model::Cubic(model));
        assert_eq!(
            rows[12][1],
            format!("{} (not told from noise, from 20 blocks of rows)", num(3.0))
        );
        assert_eq!(
            rows[14][1],
            "1.25, what the fit would miss on held-out blocks of consecutive rows (the residual RMS is 1.00)"
        );
        assert_eq!(
            rows[15],
            [
                "standard errors",
                "from 20 blocks of consecutive rows (the residuals' lag-1 autocorrelation is 0.65)"
            ]
        );
    }
}
