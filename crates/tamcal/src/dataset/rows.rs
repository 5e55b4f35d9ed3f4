//! Row ranges: which data rows of a file a command takes (`--rows`, `--train`, `--test`).

use std::ops::Range;

use crate::error::{Error, Result};

/// `START:END`, 0-based, END exclusive, either side may be empty (`:80`, `80:`, `10:20`).
/// A bound may also count from the end (`-16:` is the last 16 rows) or be a share of
/// the rows (`:70%` and `70%:` split a file 70 / 30, whatever its length).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RowRange {
    pub start: Option<RowBound>,
    pub end: Option<RowBound>,
}

/// One side of a [`RowRange`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RowBound {
    /// Row i, counted from 0.
    Row(usize),
    /// k rows before the end (`-k`).
    FromEnd(usize),
    /// This percentage of the rows, rounded down (`p%`, 0 ≤ p ≤ 100).
    Percent(f64),
}

impl RowBound {
    /// The row number this bound stands for in a file of `n` data rows (`None` when a
    /// count from the end is longer than the file).
    fn resolve(self, n: usize) -> Option<usize> {
        match self {
            RowBound::Row(i) => Some(i),
            RowBound::FromEnd(k) => n.checked_sub(k),
            // Rounded down on both sides of a split, so `:p%` and `p%:` never overlap.
            RowBound::Percent(p) => Some((p / 100.0 * n as f64).floor() as usize),
        }
    }
}

impl std::fmt::Display for RowBound {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RowBound::Row(i) => write!(f, "{i}"),
            RowBound::FromEnd(k) => write!(f, "-{k}"),
            RowBound::Percent(p) => write!(f, "{p}%"),
        }
    }
}

impl std::str::FromStr for RowRange {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (a, b) = s
            .split_once(':')
            .ok_or_else(|| format!("row range `{s}` must be START:END, e.g. `:80` or `80:`"))?;
        let bound = |t: &str| -> Result<Option<RowBound>, String> {
            let t = t.trim();
            let bad = || {
                format!(
                    "row range `{s}`: `{t}` is not a row number (0, 80), a count from the end (-16) or a share of the rows (70%)"
                )
            };
            if t.is_empty() {
                Ok(None)
            } else if let Some(p) = t.strip_suffix('%') {
                let p: f64 = p.trim().parse().map_err(|_| bad())?;
                if !(0.0..=100.0).contains(&p) {
                    return Err(format!(
                        "row range `{s}`: `{t}` must be between 0% and 100%"
                    ));
                }
                Ok(Some(RowBound::Percent(p)))
            } else if let Some(k) = t.strip_prefix('-') {
                k.parse()
                    .map(|k| Some(RowBound::FromEnd(k)))
                    .map_err(|_| bad())
            } else {
                t.parse().map(|i| Some(RowBound::Row(i))).map_err(|_| bad())
            }
        };
        let r = RowRange {
            start: bound(a)?,
            end: bound(b)?,
        };
        // Bounds of one kind can be checked now; mixed ones only against the file.
        let empty = match (r.start, r.end) {
            (Some(RowBound::Row(a)), Some(RowBound::Row(b))) => a >= b,
            (Some(RowBound::FromEnd(a)), Some(RowBound::FromEnd(b))) => a <= b,
            (Some(RowBound::Percent(a)), Some(RowBound::Percent(b))) => a >= b,
            _ => false,
        };
        if empty {
            return Err(format!(
                "row range `{s}` is empty: START must come before END"
            ));
        }
        Ok(r)
    }
}

impl From<Range<usize>> for RowRange {
    /// The rows `start..end`, as numbers.
    fn from(r: Range<usize>) -> Self {
        RowRange {
            start: Some(RowBound::Row(r.start)),
            end: Some(RowBound::Row(r.end)),
        }
    }
}

impl std::fmt::Display for RowRange {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = self.start.map(|v| v.to_string()).unwrap_or_default();
        let e = self.end.map(|v| v.to_string()).unwrap_or_default();
        write!(f, "{s}:{e}")
    }
}

impl RowRange {
    pub const ALL: RowRange = RowRange {
        start: None,
        end: None,
    };

    /// The rows of a file of `n` data rows that this range selects.
    pub fn resolve(&self, n: usize, path: &str) -> Result<Range<usize>> {
        let start = self.start.map_or(Some(0), |b| b.resolve(n));
        let end = self.end.map_or(Some(n), |b| b.resolve(n));
        match (start, end) {
            (Some(start), Some(end)) if end <= n && start < end => Ok(start..end),
            _ => Err(Error::Usage(format!(
                "row range {self} is outside {path}, which has {n} data rows (rows 0 to {}){}",
                n.saturating_sub(1),
                match (start, end) {
                    (Some(a), Some(b)) if a >= b && b <= n =>
                        format!(": it selects rows {a} to {b}, none"),
                    _ => String::new(),
                }
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows_of(range: &str, n: usize) -> std::result::Result<Range<usize>, String> {
        let r: RowRange = range.parse()?;
        r.resolve(n, "f.csv").map_err(|e| e.to_string())
    }

    #[test]
    fn row_ranges_count_from_either_end_or_by_share() {
        assert_eq!(rows_of(":80", 96), Ok(0..80));
        assert_eq!(rows_of("80:", 96), Ok(80..96));
        assert_eq!(rows_of("-16:", 96), Ok(80..96));
        assert_eq!(rows_of(":-16", 96), Ok(0..80));
        assert_eq!(rows_of("-20:-4", 96), Ok(76..92));
        assert_eq!(rows_of("10:-10", 96), Ok(10..86));
        // 70 % of 97 rows is 67.9: both sides round down, so the halves of a split
        // meet without overlapping and cover every row.
        assert_eq!(rows_of(":70%", 97), Ok(0..67));
        assert_eq!(rows_of("70%:", 97), Ok(67..97));
        assert_eq!(rows_of("0%:100%", 5), Ok(0..5));
        assert_eq!(rows_of("12.5%:", 8), Ok(1..8));
        // Mixed kinds are checked against the file.
        assert!(rows_of("90:-10", 96)
            .unwrap_err()
            .contains("rows 90 to 86, none"));
        assert!(rows_of("-100:", 96)
            .unwrap_err()
            .contains("has 96 data rows"));
        assert!(rows_of("100%:", 96).is_err());
        // One kind on both sides is checked as it is parsed.
        for empty in ["-4:-20", "50%:40%", "8:8"] {
            assert!(
                rows_of(empty, 96).unwrap_err().contains("is empty"),
                "{empty}"
            );
        }
        assert!(rows_of(":120%", 96)
            .unwrap_err()
            .contains("between 0% and 100%"));
        assert!(rows_of(":x%", 96)
            .unwrap_err()
            .contains("share of the rows"));
        assert!(rows_of(":--3", 96)
            .unwrap_err()
            .contains("not a row number"));
        let r: RowRange = "-16:70%".parse().unwrap();
        assert_eq!(r.to_string(), "-16:70%");
    }
}
