//! Reading measurement files: CSV with a header, columns found by name.

mod lines;
mod rows;
mod write;

use crate::error::{Error, Result};
pub use lines::LineEnd;
use lines::{read_header_bytes, LfLineEnds, SkippedLines, SpaceRuns, SPACE_RUN_SEPARATOR};
pub use rows::{RowBound, RowRange};
pub use write::RowWriter;

/// Names of the three vector columns (by default `bx,by,bz`).
pub const DEFAULT_COLUMNS: [&str; 3] = ["bx", "by", "bz"];
/// Name of the optional reference-magnitude column.
pub const REFERENCE_COLUMN: &str = "b_ref";

/// Which column holds the reference magnitude.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReferenceColumn<'a> {
    /// This column if the file has it (by default `b_ref`); else the file has no reference.
    IfPresent(&'a str),
    /// This column, which the file must have: the user named it.
    Required(&'a str),
    /// None, whatever the file has: for `apply`, which needs no reference, and where
    /// `--field` replaces it. A `b_ref` column is then read like any other, so that its
    /// gaps (a scalar magnetometer that logs at a lower rate) are no errors.
    Unread,
}

impl Default for ReferenceColumn<'_> {
    fn default() -> Self {
        ReferenceColumn::IfPresent(REFERENCE_COLUMN)
    }
}

/// The command-line options that describe a file, as its error messages name them: the
/// test file of `compare --test-file` has options of its own, and an error in it should
/// point to those.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OptionNames {
    /// The option naming the vector's columns.
    pub columns: &'static str,
    /// The option naming the columns of a file without a header line.
    pub header: &'static str,
    /// The option naming the reference column.
    pub reference_column: &'static str,
}

impl OptionNames {
    /// The options of a command's data file.
    pub const DATA: OptionNames = OptionNames {
        columns: "--columns",
        header: "--header",
        reference_column: "--reference-column",
    };
    /// The options of `compare`'s test file.
    pub const TEST_FILE: OptionNames = OptionNames {
        columns: "--test-columns",
        header: "--test-header",
        reference_column: "--test-reference-column",
    };
}

impl Default for OptionNames {
    fn default() -> Self {
        OptionNames::DATA
    }
}

/// Which columns hold the vector, as given on the command line (`--columns bx,by,bz`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct VectorColumns(pub [String; 3]);

impl Default for VectorColumns {
    fn default() -> Self {
        VectorColumns(DEFAULT_COLUMNS.map(String::from))
    }
}

impl std::str::FromStr for VectorColumns {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        match parts.as_slice() {
            [x, y, z] if !x.is_empty() && !y.is_empty() && !z.is_empty() => {
                Ok(VectorColumns([x.to_string(), y.to_string(), z.to_string()]))
            }
            _ => Err(format!("expected three column names X,Y,Z, got `{s}`")),
        }
    }
}

impl std::fmt::Display for VectorColumns {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.0.join(","))
    }
}

/// Column positions found in a header.
#[derive(Clone, Debug)]
pub(crate) struct Layout {
    pub vector: [usize; 3],
    pub reference: Option<usize>,
    pub header: Vec<String>,
}

/// The input as the CSV reader sees it: the header bytes already read, then the rest,
/// with line ends made LF, runs of spaces made one separator where the file needs it,
/// and comment and empty lines left out.
type Normalised<R> =
    SkippedLines<SpaceRuns<LfLineEnds<std::io::Chain<std::io::Cursor<Vec<u8>>, R>>>>;

/// Builds the error for a wrong header: the column (position and name) and message.
type HeaderError<'a> = dyn Fn(Option<(usize, &str)>, String) -> Error + 'a;

/// A CSV reader that checks every row: as it goes ([`DataReader::next_row`], used by
/// [`Dataset::load`]), or, in streaming `apply`, a batch at a time on another thread
/// ([`DataReader::read_unchecked`], [`UncheckedBatch`] and [`RowCheck::check_batch`]).
pub struct DataReader<R: std::io::BufRead> {
    inner: csv::Reader<Normalised<R>>,
    delimiter: u8,
    line_end: LineEnd,
    columns: VectorColumns,
    /// What every row must be.
    check: RowCheck,
    /// The buffer `next_row` reads into (out of its place while it reads).
    record: Option<csv::StringRecord>,
    rows_read: usize,
    header_line: u64,
    skipped: SkippedRows,
}

/// What a data row must be, from the header, and what to do with one that is not: all
/// that checking a record needs, and nothing of the reading. Streaming `apply` checks
/// one batch's rows with it on one thread while the next batch is read on the other.
#[derive(Clone, Debug)]
pub struct RowCheck {
    path: String,
    layout: Layout,
    /// The names came from the caller (`--header`): the file has no header line.
    named_by_caller: bool,
    options: OptionNames,
    numbers: NumberStyle,
    /// Rows that cannot be read are passed over (and counted) instead of ending the read.
    skip_bad_rows: bool,
}

/// Records read but not yet checked ([`DataReader::read_unchecked`]), in file order.
/// The records' storage is kept from batch to batch.
#[derive(Default)]
pub struct UncheckedBatch {
    records: Vec<csv::StringRecord>,
    lines: Vec<u64>,
    len: usize,
    /// Records that could not be read at all (not UTF-8), each with the number of
    /// records of the batch before it, to be skipped or reported in their place.
    unreadable: Vec<(usize, Error)>,
}

impl UncheckedBatch {
    /// The records read (checked or not).
    pub fn records(&self) -> &[csv::StringRecord] {
        &self.records[..self.len]
    }
    /// How many records it holds, not counting those that could not be read.
    pub fn len(&self) -> usize {
        self.len
    }
    /// Whether it holds nothing, not even a record that could not be read.
    pub fn is_empty(&self) -> bool {
        self.len == 0 && self.unreadable.is_empty()
    }
    /// Moves what `next` holds to the end of the batch, leaving in `next` a record whose
    /// storage the next read reuses.
    pub fn push(&mut self, next: &mut UncheckedRecord) {
        match std::mem::take(&mut next.found) {
            Record::Read(line) => {
                match self.records.get_mut(self.len) {
                    Some(spare) => std::mem::swap(spare, &mut next.record),
                    None => self.records.push(std::mem::take(&mut next.record)),
                }
                self.lines.push(line);
                self.len += 1;
            }
            Record::Unreadable(e) => self.unreadable.push((self.len, e)),
            Record::End => {}
        }
    }
    /// Empties the batch, keeping its records' storage.
    pub fn clear(&mut self) {
        self.len = 0;
        self.lines.clear();
        self.unreadable.clear();
    }
}

/// One record read by [`DataReader::read_unchecked`], for [`UncheckedBatch::push`].
#[derive(Default)]
pub struct UncheckedRecord {
    record: csv::StringRecord,
    found: Record,
}

/// The rows a reader passed over because they could not be read, with
/// [`DataReader::skip_bad_rows`]: how many, and the errors of the first few.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SkippedRows {
    pub count: usize,
    /// The first [`SkippedRows::KEPT`] errors, as they would have been reported.
    pub first: Vec<String>,
}

impl SkippedRows {
    pub const KEPT: usize = 5;

    fn note(&mut self, e: &Error) {
        self.count += 1;
        if self.first.len() < Self::KEPT {
            self.first.push(e.to_string());
        }
    }

    /// Adds the rows `later` passed over, which come after these in the file.
    fn add(&mut self, later: SkippedRows) {
        self.count += later.count;
        let room = Self::KEPT.saturating_sub(self.first.len());
        self.first.extend(later.first.into_iter().take(room));
    }
}

/// How a file writes its numbers: what `apply` needs to write its own the same way.
#[derive(Clone, Copy, Debug)]
pub struct NumberStyle {
    /// Commas may be decimal separators (the file's fields are not separated by them).
    decimal_comma: bool,
    vector: [usize; 3],
}

impl NumberStyle {
    /// Whether `record`'s readings are written with a decimal comma (`Some(true)`) or a
    /// decimal point (`Some(false)`); `None` when they are integers, which do not tell.
    pub fn decimal_comma_in(&self, record: &csv::StringRecord) -> Option<bool> {
        if !self.decimal_comma {
            return Some(false);
        }
        let has = |c: char| self.vector.iter().any(|&i| record[i].contains(c));
        if has(',') {
            Some(true)
        } else if has('.') {
            Some(false)
        } else {
            None
        }
    }
}

/// One checked row: its raw fields, its line, the vector and the reference if present.
pub struct Row {
    pub fields: csv::StringRecord,
    pub line: u64,
    pub vector: [f64; 3],
    pub reference: Option<f64>,
}

/// A line of spaces or tabs alone, or of empty fields only (`,,,`, how spreadsheets
/// export an empty row): it holds nothing, and is passed over like an empty line.
fn is_blank(record: &csv::StringRecord) -> bool {
    record.iter().all(|f| f.trim().is_empty())
}

/// The error of the CSV reader, at the file's line (`line_in_file` maps the reader's).
fn csv_error(
    path: &str,
    e: csv::Error,
    header: &[String],
    line_in_file: &mut dyn FnMut(u64) -> u64,
) -> Error {
    let line = e.position().map_or(0, |p| line_in_file(p.line()));
    match e.kind() {
        csv::ErrorKind::Utf8 { err, .. } => Error::input(
            path,
            line,
            Some((
                err.field() + 1,
                header.get(err.field()).map_or("", |s| s.as_str()),
            )),
            // Spreadsheets on Windows save "CSV" in the system's code page (µ as byte
            // 0xB5); tamcal does not guess an encoding, so it says how to convert.
            format!(
                "not valid UTF-8 text: tamcal reads UTF-8 (or plain ASCII). Save the file as UTF-8 (a spreadsheet's \"CSV UTF-8\") or convert it, e.g. {}",
                if path.starts_with('<') {
                    "with `iconv -f WINDOWS-1252 -t UTF-8` in the pipe".to_string()
                } else {
                    format!("`iconv -f WINDOWS-1252 -t UTF-8 {path} > converted.csv`")
                }
            ),
        ),
        csv::ErrorKind::Io(_) => Error::input(path, line, None, format!("cannot read: {e}")),
        _ => Error::input(path, line, None, e.to_string()),
    }
}

/// The largest magnitude of a reading or a reference that tamcal computes with: it
/// squares them (|B|², the ellipsoid's quadratic terms), and 64-bit floating point holds
/// squares up to about 1e308. Any physical unit is far inside.
pub const LARGEST_VALUE: f64 = 1e100;

/// Parses one numeric field; the message says why a value is refused. With
/// `decimal_comma` (a file separated by semicolons, tabs or spaces, where a comma cannot
/// part fields) `1,5` is 1.5, as spreadsheets write numbers in much of the world.
pub(crate) fn parse_number(text: &str, decimal_comma: bool) -> Result<f64, String> {
    let t = text.trim();
    if t.is_empty() {
        return Err("empty value where a number is needed".into());
    }
    let pointed;
    let number = if decimal_comma && t.contains(',') {
        if t.contains('.') || t.matches(',').count() > 1 {
            return Err(format!(
                "`{t}` is not a number: it has a grouping separator (write 1234,5 or 1234.5, not 1.234,5)"
            ));
        }
        pointed = t.replacen(',', ".", 1);
        pointed.as_str()
    } else {
        t
    };
    match number.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => {
            let lower = t.to_ascii_lowercase();
            if lower.contains("nan") || lower.contains("inf") {
                Err(format!("`{t}` is not a finite number"))
            } else {
                Err(format!(
                    "`{t}` is too large for a 64-bit floating-point number"
                ))
            }
        }
        Err(_) if !decimal_comma && t.contains(',') && t.replacen(',', ".", 1).parse::<f64>().is_ok() => Err(
            format!("`{t}` is not a number: tamcal reads a point as the decimal separator (1.5, not 1,5)"),
        ),
        Err(_) => Err(format!("`{t}` is not a number")),
    }
}

/// The position of column `name`: the exact name, else the one name that differs from it
/// only in case (spreadsheets and loggers write `Bx` or `BX` as often as `bx`). If there
/// is none, the error holds the names that differ only in case (two or more, or none).
fn find_column<'h>(header: &'h [String], name: &str) -> Result<usize, Vec<&'h str>> {
    if let Some(i) = header.iter().position(|h| h == name) {
        return Ok(i);
    }
    let same: Vec<usize> = (0..header.len())
        .filter(|&i| header[i].eq_ignore_ascii_case(name))
        .collect();
    match same.as_slice() {
        [i] => Ok(*i),
        _ => Err(same.iter().map(|&i| header[i].as_str()).collect()),
    }
}

/// Why none of `names`, which match a wanted column but for case, is taken.
fn differ_in_case(names: &[&str]) -> String {
    format!(
        "{} differ only in case, so neither is taken",
        names.join(" and ")
    )
}

/// `bx,by,bz` and then `c4,c5,…` up to `count` names: what `--header` could say for a
/// file of `count` columns whose first three are the vector.
fn example_names(count: usize) -> String {
    let mut names: Vec<String> = ["bx", "by", "bz"]
        .iter()
        .take(count)
        .map(|s| s.to_string())
        .collect();
    names.extend((4..=count).map(|i| format!("c{i}")));
    names.join(",")
}

/// What to say after "no column `NAME` in the header", by what the header holds
/// instead: `same_but_case` are its names that differ from NAME only in case.
fn missing_column_hint(
    header: &[String],
    header_line: u64,
    same_but_case: &[&str],
    columns: &[String; 3],
    decimal_comma: bool,
    options: &OptionNames,
) -> String {
    if same_but_case.len() > 1 {
        format!(
            " ({}; choose with {} X,Y,Z)",
            differ_in_case(same_but_case),
            options.columns
        )
    } else if let Some(hint) = numbers_not_names(header, header_line, decimal_comma, options.header)
    {
        hint
    } else if let Some(list) = annotated_columns(header, columns) {
        format!(
            " (the header has: {}; to take those columns, give {} {list})",
            header.join(","),
            options.columns
        )
    } else if let Some(hint) = vector_lookalikes(header, options.columns) {
        hint
    } else if header.len() == 1 && [';', '\t', ' ', '|'].iter().any(|c| header[0].contains(*c)) {
        " (the header has a single column: is the file separated by something other than commas, semicolons, tabs or spaces? tamcal reads those four)".to_string()
    } else {
        format!(
            " (the header has: {}; choose other columns with {} X,Y,Z)",
            header.join(","),
            options.columns
        )
    }
}

/// What to say when the header line is a row of numbers (a file without a header), or
/// `None`; `header_option` is the option that names a file's columns.
fn numbers_not_names(
    header: &[String],
    line: u64,
    decimal_comma: bool,
    header_option: &str,
) -> Option<String> {
    let numeric = |fields: &mut dyn Iterator<Item = &str>, decimal_comma: bool| {
        let mut any = false;
        for f in fields {
            if parse_number(f, decimal_comma).is_err() {
                return false;
            }
            any = true;
        }
        any
    };
    // A row of numbers with decimal commas between semicolons, tabs or spaces was split
    // at its commas (the header line decides the separator, and commas come first): the
    // count of its columns is that of the other separator's fields.
    let columns = if numeric(&mut header.iter().map(String::as_str), decimal_comma) {
        header.len()
    } else {
        let line = header.join(",");
        [';', '\t']
            .into_iter()
            .filter(|&c| line.contains(c))
            .map(|c| line.split(c).collect::<Vec<_>>())
            .chain(std::iter::once(line.split_whitespace().collect()))
            .find(|fields| numeric(&mut fields.iter().copied(), true))?
            .len()
    };
    Some(format!(
        " (line {line} holds numbers, not column names: tamcal finds columns by name, so the file needs a header line such as bx,by,bz first, or the names of its {columns} columns given with {header_option}, e.g. {header_option} {})",
        example_names(columns)
    ))
}

/// The one name of `header` that is `wanted` with a unit or a note after it (`bx (nT)`,
/// `Bx[uT]`, `bz raw`), if there is exactly one.
fn annotated<'h>(header: &'h [String], wanted: &str) -> Option<&'h str> {
    let base = |h: &str| {
        h.split(['(', '[', '{', ' '])
            .next()
            .unwrap_or("")
            .trim()
            .to_lowercase()
    };
    let mut found = header.iter().filter(|h| base(h) == wanted.to_lowercase());
    match (found.next(), found.next()) {
        (Some(h), None) => Some(h.as_str()),
        _ => None,
    }
}

/// Triples of header names that differ only in one letter, x, y and z (`mag_x,mag_y,mag_z`,
/// `MagX,MagY,MagZ`, `x (µT),y (µT),z (µT)`), in the header's order, joined by commas.
fn xyz_triples(header: &[String]) -> Vec<String> {
    let mut triples = Vec::new();
    for name in header {
        let chars: Vec<char> = name.chars().collect();
        for (p, c) in chars.iter().enumerate() {
            if !c.eq_ignore_ascii_case(&'x') {
                continue;
            }
            let with = |axis: char| -> String {
                let mut other = chars.clone();
                other[p] = if c.is_ascii_uppercase() {
                    axis.to_ascii_uppercase()
                } else {
                    axis
                };
                other.into_iter().collect()
            };
            let (y, z) = (with('y'), with('z'));
            if header.contains(&y) && header.contains(&z) {
                triples.push([name.as_str(), &y, &z].join(","));
            }
        }
    }
    triples
}

/// `text` as an option's value to type: quoted for the shell where it holds more than
/// letters, digits and `,._-+`.
fn for_the_shell(text: &str) -> String {
    let plain = |c: char| c.is_alphanumeric() || ",._-+".contains(c);
    if text.chars().all(plain) {
        text.to_string()
    } else {
        format!("'{text}'")
    }
}

/// Where the header has columns that look like a vector's under other names: what to
/// give to take them.
fn vector_lookalikes(header: &[String], columns_option: &str) -> Option<String> {
    let triples = xyz_triples(header);
    let has = header.join(",");
    match triples.as_slice() {
        [] => None,
        [one] => Some(format!(
            " (the header has: {has}; to take {one} as the vector, give {columns_option} {})",
            for_the_shell(one)
        )),
        many => Some(format!(
            " (the header has: {has}; the columns that look like a vector are {}: give {columns_option} with the one the sensor measured)",
            many.join(" and ")
        )),
    }
}

/// The header's names for `wanted` when each carries a unit or a note (see
/// [`annotated`]): the value of `--columns` that takes them.
fn annotated_columns(header: &[String], wanted: &[String; 3]) -> Option<String> {
    let names: Vec<&str> = wanted
        .iter()
        .map(|w| annotated(header, w))
        .collect::<Option<_>>()?;
    Some(for_the_shell(&names.join(",")))
}

/// For a file read without a reference: the one header name that is `reference` with
/// a unit or a note after it (`b_ref (nT)`), as the value of `--reference-column` that
/// would take it.
pub fn reference_lookalike(header: &[String], reference: &str) -> Option<String> {
    annotated(header, reference)
        .filter(|h| !h.eq_ignore_ascii_case(reference))
        .map(for_the_shell)
}

/// The position of the reference column the user named, or an error saying what the
/// header has.
fn named_reference(
    header: &[String],
    name: &str,
    vector: &[usize; 3],
    header_error: &HeaderError,
) -> Result<usize> {
    let i = find_column(header, name).map_err(|same_but_case| {
        let hint = if same_but_case.len() > 1 {
            differ_in_case(&same_but_case)
        } else {
            format!("the header has: {}", header.join(","))
        };
        header_error(
            None,
            format!("no reference column `{name}` in the header ({hint})"),
        )
    })?;
    if vector.contains(&i) {
        return Err(header_error(
            Some((i + 1, &header[i])),
            "the reference column is also one of the vector columns: the reference must be a separate measurement of the field strength".into(),
        ));
    }
    Ok(i)
}

impl<R: std::io::BufRead> DataReader<R> {
    /// Reads and checks the header. `path` is only used in messages. The reference
    /// magnitude is the `b_ref` column, if the file has one.
    pub fn new(reader: R, path: &str, columns: &VectorColumns) -> Result<Self> {
        Self::with_reference_column(reader, path, columns, ReferenceColumn::default())
    }

    /// As [`DataReader::new`], with the reference magnitude taken from `reference`.
    pub fn with_reference_column(
        reader: R,
        path: &str,
        columns: &VectorColumns,
        reference: ReferenceColumn,
    ) -> Result<Self> {
        Self::with_options(reader, path, columns, reference, None, OptionNames::DATA)
    }

    /// As [`DataReader::with_reference_column`]; with `names`, the file has no header
    /// line and these are its columns, in order (its first line that is not a comment
    /// is data). Errors that say which option to give name those of `options`.
    pub fn with_options(
        mut reader: R,
        path: &str,
        columns: &VectorColumns,
        reference: ReferenceColumn,
        names: Option<&[String]>,
        options: OptionNames,
    ) -> Result<Self> {
        let (head, delimiter) = read_header_bytes(&mut reader, path, names.is_some())?;
        // A UTF-8 byte-order mark (spreadsheet exports) goes, so that a comment line
        // right after it is seen as one.
        let head = match head.strip_prefix("\u{feff}".as_bytes()) {
            Some(rest) => rest.to_vec(),
            None => head,
        };
        // Lines before the first row when the caller names the columns: those of `head`
        // but its last (a CR LF counts once).
        let lines_before = {
            let crs = head.iter().filter(|&&b| b == b'\r').count();
            let lfs = head.iter().filter(|&&b| b == b'\n').count();
            let crlf = head.windows(2).filter(|w| w == b"\r\n").count();
            (crs + lfs - crlf).saturating_sub(1) as u64
        };
        // The header line's end tells the file's: LF, or CR then (CR LF) an LF next.
        let line_end = if !head.ends_with(b"\r") {
            LineEnd::Lf
        } else if reader.fill_buf().map_err(|e| Error::io(path, e))?.first() == Some(&b'\n') {
            LineEnd::CrLf
        } else {
            LineEnd::Cr
        };
        let spaces = delimiter == b' ';
        let decimal_comma = matches!(delimiter, b';' | b'\t' | b' ');
        let separator = if spaces {
            SPACE_RUN_SEPARATOR
        } else {
            delimiter
        };
        let mut inner = csv::ReaderBuilder::new()
            .delimiter(separator)
            .flexible(true)
            .has_headers(names.is_none())
            .from_reader(SkippedLines::new(
                SpaceRuns::new(
                    LfLineEnds::new(
                        std::io::Read::chain(std::io::Cursor::new(head), reader),
                        line_end != LineEnd::Lf,
                    ),
                    spaces,
                ),
                separator,
            ));
        let (headers, header_line) = match names {
            Some(names) => (csv::StringRecord::from(names.to_vec()), lines_before),
            None => {
                let headers = match inner.headers() {
                    Ok(h) => h.clone(),
                    Err(e) => {
                        let lines = inner.get_mut();
                        return Err(csv_error(path, e, &[], &mut |l| lines.line_in_file(l)));
                    }
                };
                // The header is the first line passed on.
                (headers, inner.get_mut().line_in_file(1))
            }
        };
        // A UTF-8 byte-order mark written by spreadsheet programs (before the first name),
        // and `"bx", "by"`: after a space the CSV reader keeps a field's quotes as text.
        let name = |h: &str| {
            let h = h.trim_start_matches('\u{feff}').trim();
            h.strip_prefix('"')
                .and_then(|r| r.strip_suffix('"'))
                .unwrap_or(h)
                .to_string()
        };
        let header: Vec<String> = headers.iter().map(name).collect();
        // What is wrong with the header: at its line in the file, or in the names the
        // caller gave for a file without one.
        let header_error = |column: Option<(usize, &str)>, message: String| match names {
            None => Error::input(path, header_line, column, message),
            Some(n) => Error::Usage(format!("{} {}: {message}", options.header, n.join(","))),
        };
        if header.len() <= 1 && header.first().is_none_or(|h| h.is_empty()) {
            return Err(header_error(
                None,
                format!("no header: the file is empty; it needs a header line naming the columns, e.g. `{}`", columns),
            ));
        }
        // Unnamed columns (the trailing commas of spreadsheet exports) may repeat: no
        // name is looked up twice among them.
        for (i, h) in header.iter().enumerate().filter(|(_, h)| !h.is_empty()) {
            if let Some(j) = header[..i].iter().position(|g| g == h) {
                return Err(header_error(
                    Some((i + 1, h)),
                    format!(
                        "column name `{h}` appears twice (also column {}): rename one",
                        j + 1
                    ),
                ));
            }
        }
        let mut vector = [0; 3];
        for (slot, name) in vector.iter_mut().zip(&columns.0) {
            *slot = match find_column(&header, name) {
                Ok(i) => i,
                Err(same_but_case) => {
                    let hint = missing_column_hint(
                        &header,
                        header_line,
                        &same_but_case,
                        &columns.0,
                        decimal_comma,
                        &options,
                    );
                    return Err(header_error(
                        None,
                        format!("no column `{name}` in the header{hint}"),
                    ));
                }
            };
        }
        let reference = match reference {
            ReferenceColumn::Required(name) => {
                Some(named_reference(&header, name, &vector, &header_error)?)
            }
            ReferenceColumn::IfPresent(name) => match find_column(&header, name) {
                Ok(i) => (!vector.contains(&i)).then_some(i),
                // Taking either would be a guess, and so would taking neither silently.
                Err(same_but_case) if same_but_case.len() > 1 => {
                    return Err(header_error(
                        None,
                        format!(
                            "{} as the reference: choose one with {} NAME",
                            differ_in_case(&same_but_case),
                            options.reference_column
                        ),
                    ));
                }
                Err(_) => None,
            },
            ReferenceColumn::Unread => None,
        };
        Ok(DataReader {
            inner,
            delimiter,
            line_end,
            columns: columns.clone(),
            check: RowCheck {
                path: path.to_string(),
                layout: Layout {
                    vector,
                    reference,
                    header,
                },
                named_by_caller: names.is_some(),
                options,
                numbers: NumberStyle {
                    decimal_comma,
                    vector,
                },
                skip_bad_rows: false,
            },
            record: None,
            rows_read: 0,
            header_line,
            skipped: SkippedRows::default(),
        })
    }

    /// With `skip`, a row that cannot be read (a wrong number of fields, a value that is
    /// not a number, text that is not UTF-8: a logger's truncated last line, a glitch)
    /// is passed over and counted in [`DataReader::skipped`] instead of being an error.
    pub fn skip_bad_rows(mut self, skip: bool) -> Self {
        self.check.skip_bad_rows = skip;
        self
    }

    /// The rows passed over so far.
    pub fn skipped(&self) -> &SkippedRows {
        &self.skipped
    }

    /// How the file writes its numbers.
    pub fn number_style(&self) -> NumberStyle {
        self.check.numbers
    }

    pub fn header(&self) -> &[String] {
        &self.check.layout.header
    }
    /// The field separator found in the header: `,`, `;`, tab, or a space where fields
    /// are separated by runs of spaces.
    pub fn delimiter(&self) -> u8 {
        self.delimiter
    }
    /// How the header line ends, and so (presumably) every line of the file.
    pub fn line_end(&self) -> LineEnd {
        self.line_end
    }
    pub fn has_reference(&self) -> bool {
        self.check.layout.reference.is_some()
    }
    /// The header's name of the reference column, if there is one.
    pub fn reference_column(&self) -> Option<&str> {
        let layout = &self.check.layout;
        layout.reference.map(|i| layout.header[i].as_str())
    }

    pub fn rows_read(&self) -> usize {
        self.rows_read
    }
    /// The line the header is on (after any comment lines).
    pub fn header_line(&self) -> u64 {
        self.header_line
    }

    /// What every row must be, for checking rows that [`DataReader::read_unchecked`] read.
    pub fn row_check(&self) -> RowCheck {
        self.check.clone()
    }

    /// Reads the next record that is not blank into `next`, without checking it:
    /// [`RowCheck::check_batch`] does that, once records are gathered in a batch with
    /// [`UncheckedBatch::push`]. False at the end of the file.
    pub fn read_unchecked(&mut self, next: &mut UncheckedRecord) -> Result<bool> {
        next.found = self.next_record(&mut next.record)?;
        Ok(!matches!(next.found, Record::End))
    }

    /// Counts rows that were read with [`DataReader::read_unchecked`] and checked
    /// elsewhere: `rows` passed, and `skipped` were passed over.
    pub fn add_checked(&mut self, rows: usize, skipped: SkippedRows) {
        self.rows_read += rows;
        self.skipped.add(skipped);
    }

    /// Reads the next record that is not blank into `record`. A record the CSV reader
    /// cannot read is an error, except one that is not UTF-8, which may be passed over.
    fn next_record(&mut self, record: &mut csv::StringRecord) -> Result<Record> {
        loop {
            let more = match self.inner.read_record(record) {
                Ok(more) => more,
                Err(e) => {
                    let utf8 = matches!(e.kind(), csv::ErrorKind::Utf8 { .. });
                    let lines = self.inner.get_mut();
                    let e = csv_error(&self.check.path, e, &self.check.layout.header, &mut |l| {
                        lines.line_in_file(l)
                    });
                    // Only a record's own bytes can be passed over, not a failing read.
                    return if utf8 {
                        Ok(Record::Unreadable(e))
                    } else {
                        Err(e)
                    };
                }
            };
            if !more {
                return Ok(Record::End);
            }
            let line = self.line_in_file(record.position());
            if !is_blank(record) {
                return Ok(Record::Read(line));
            }
        }
    }

    /// The file's line of a record just read.
    fn line_in_file(&mut self, record_position: Option<&csv::Position>) -> u64 {
        let line = record_position.map_or(0, |p| p.line());
        self.inner.get_mut().line_in_file(line)
    }

    /// The error for a file that turns out to hold no rows: at its header, or, in a file
    /// without one, at the line after those passed over.
    pub fn no_rows_error(&self) -> Error {
        let path = &self.check.path;
        if let Some(first) = self.skipped.first.first() {
            return Error::Unsupported(format!(
                "{path}: none of its {} rows could be read; the first: {first}",
                self.skipped.count
            ));
        }
        if self.check.named_by_caller {
            Error::input(
                path,
                self.header_line + 1,
                None,
                "the file has no data rows",
            )
        } else {
            Error::input(
                path,
                self.header_line,
                None,
                "the file has a header but no data rows",
            )
        }
    }

    /// Whether the column names came from the caller (the file has no header line).
    pub fn named_by_caller(&self) -> bool {
        self.check.named_by_caller
    }

    /// The next data row, checked, or `None` at the end of the file.
    pub fn next_row(&mut self) -> Result<Option<Row>> {
        // Taken out for the read and put back, both without allocating.
        let mut record = self.record.take().unwrap_or_default();
        let row = loop {
            let line = match self.next_record(&mut record)? {
                Record::Read(line) => line,
                Record::Unreadable(e) => {
                    self.check.skip_or(e, &mut self.skipped)?;
                    continue;
                }
                Record::End => break None,
            };
            let first = self.rows_read == 0 && self.skipped.count == 0;
            match self.check.check(&record, line, first, &mut self.skipped)? {
                Some((vector, reference)) => {
                    break Some(Row {
                        fields: record.clone(),
                        line,
                        vector,
                        reference,
                    });
                }
                None => continue,
            }
        };
        self.record = Some(record);
        if row.is_some() {
            self.rows_read += 1;
        }
        Ok(row)
    }
}

/// What [`DataReader::next_record`] found.
#[derive(Default)]
enum Record {
    /// A record that is not blank, at this line of the file.
    Read(u64),
    /// A record that is not UTF-8.
    Unreadable(Error),
    /// The end of the file (or, in an [`UncheckedRecord`], nothing yet).
    #[default]
    End,
}

impl RowCheck {
    /// Checks the records of `batch` in file order, as [`DataReader::next_row`] does
    /// one. The readings of those that pass go to `vectors` and their places in the
    /// batch to `kept`; those passed over are counted in `skipped`. `rows_before`: the
    /// rows of the file that passed before this batch.
    pub fn check_batch(
        &self,
        batch: &mut UncheckedBatch,
        rows_before: usize,
        skipped: &mut SkippedRows,
        vectors: &mut Vec<[f64; 3]>,
        kept: &mut Vec<usize>,
    ) -> Result<()> {
        vectors.clear();
        kept.clear();
        let mut unreadable = batch.unreadable.drain(..).peekable();
        for (i, (record, &line)) in batch.records[..batch.len]
            .iter()
            .zip(&batch.lines)
            .enumerate()
        {
            while let Some((_, e)) = unreadable.next_if(|(before, _)| *before == i) {
                self.skip_or(e, skipped)?;
            }
            let first = rows_before + kept.len() == 0 && skipped.count == 0;
            if let Some((v, _)) = self.check(record, line, first, skipped)? {
                vectors.push(v);
                kept.push(i);
            }
        }
        for (_, e) in unreadable {
            self.skip_or(e, skipped)?;
        }
        Ok(())
    }

    /// The reading and the reference of a record at `line`, or `None` if it is passed
    /// over (and counted in `skipped`). `first`: no record came before this one.
    fn check(
        &self,
        record: &csv::StringRecord,
        line: u64,
        first: bool,
        skipped: &mut SkippedRows,
    ) -> Result<Option<([f64; 3], Option<f64>)>> {
        self.not_a_header(record, line, first)?;
        match self.check_row(record, line) {
            Ok(row) => Ok(Some(row)),
            Err(e) => {
                let e = if first { self.units_row(record, e) } else { e };
                self.skip_or(e, skipped)?;
                Ok(None)
            }
        }
    }

    /// `e`, a row's error, as the error of the read, or counted if bad rows are skipped.
    fn skip_or(&self, e: Error, skipped: &mut SkippedRows) -> Result<()> {
        if self.skip_bad_rows {
            skipped.note(&e);
            return Ok(());
        }
        Err(match e {
            Error::Input { location, message } => Error::Input {
                location,
                message: format!("{message} (--skip-bad-rows passes over such rows)"),
            },
            other => other,
        })
    }

    /// The reading and the reference of a record at `line`, or why it has none.
    fn check_row(&self, record: &csv::StringRecord, line: u64) -> Result<([f64; 3], Option<f64>)> {
        self.check_width(record, line)?;
        let field = |i: usize| -> Result<f64> {
            parse_number(&record[i], self.numbers.decimal_comma)
                .and_then(|v| {
                    if v.abs() > LARGEST_VALUE {
                        Err(format!("{v:e} is beyond ±1e100, the largest value tamcal computes with (it squares them): give the readings in another unit"))
                    } else {
                        Ok(v)
                    }
                })
                .map_err(|m| {
                    Error::input(&self.path, line, Some((i + 1, &self.layout.header[i])), m)
                })
        };
        let vector = [
            field(self.layout.vector[0])?,
            field(self.layout.vector[1])?,
            field(self.layout.vector[2])?,
        ];
        let reference = match self.layout.reference {
            Some(i) => {
                let v = field(i)?;
                if v <= 0.0 {
                    return Err(Error::input(
                        &self.path,
                        line,
                        Some((i + 1, &self.layout.header[i])),
                        format!("reference magnitude {v} must be above zero"),
                    ));
                }
                Some(v)
            }
            None => None,
        };
        Ok((vector, reference))
    }

    /// The first row's error, saying so where that row holds words in every vector
    /// column: a row of units (`uT,uT,uT`) or of descriptions under the header, as some
    /// loggers and spreadsheets write.
    fn units_row(&self, record: &csv::StringRecord, e: Error) -> Error {
        let fields = self
            .layout
            .vector
            .map(|i| record.get(i).unwrap_or("").trim());
        let words = fields
            .iter()
            .all(|f| !f.is_empty() && parse_number(f, self.numbers.decimal_comma).is_err());
        match e {
            Error::Input { location, message } if words => Error::Input {
                location,
                message: format!(
                    "{message}: the first row under the header holds no numbers in {} ({}): is it a row of units?",
                    self.layout.vector.map(|i| self.layout.header[i].as_str()).join(", "),
                    fields.join(", ")
                ),
            },
            other => other,
        }
    }

    /// For a file named by the caller, the first record may be a header line after all
    /// (`compare --test-file` of a file that has one): an error about the whole file,
    /// which no row skipping passes over. `first`: no record came before this one.
    fn not_a_header(&self, record: &csv::StringRecord, line: u64, first: bool) -> Result<()> {
        let named = |f: &str| {
            let f = f.trim();
            f.parse::<f64>().is_err()
                && self.layout.header.iter().any(|h| h.eq_ignore_ascii_case(f))
        };
        if self.named_by_caller && first && record.iter().any(named) {
            return Err(Error::input(
                &self.path,
                line,
                None,
                format!(
                    "this line looks like a header ({}): the file has one, so leave out {}",
                    record.iter().collect::<Vec<_>>().join(","),
                    self.options.header
                ),
            ));
        }
        Ok(())
    }

    /// Every row must have as many fields as the header (or the caller's names). The CSV
    /// reader is flexible, so that a line of spaces or of empty fields reaches
    /// [`is_blank`] instead of failing its count; the count is checked here.
    fn check_width(&self, record: &csv::StringRecord, line: u64) -> Result<()> {
        if record.len() != self.layout.header.len() {
            let (names, by) = (self.layout.header.join(","), self.layout.header.len());
            let message = if self.named_by_caller {
                format!(
                    "this row has {} fields but {} names {by} ({names})",
                    record.len(),
                    self.options.header
                )
            } else {
                format!(
                    "this row has {} fields but the header has {by} ({names}): every row needs a value in every column",
                    record.len()
                )
            };
            return Err(Error::input(&self.path, line, None, message));
        }
        Ok(())
    }
}

/// A measurement file held in memory.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// As given by the user, for messages.
    pub path: String,
    pub header: Vec<String>,
    pub columns: VectorColumns,
    /// Raw fields of every row, passed through by `apply`.
    pub records: Vec<csv::StringRecord>,
    pub lines: Vec<u64>,
    pub readings: Vec<[f64; 3]>,
    /// The reference column (`b_ref`, or the one named with
    /// [`DataReader::with_reference_column`]), if the file has one.
    pub b_ref: Option<Vec<f64>>,
    /// That column's name in the header.
    pub reference_column: Option<String>,
    /// The file's rows passed over because they could not be read (only with
    /// [`DataReader::skip_bad_rows`]).
    pub skipped: SkippedRows,
}

impl Dataset {
    pub fn load(path: &str, columns: &VectorColumns) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        Self::from_reader(std::io::BufReader::new(file), path, columns)
    }

    /// Reads a whole file from `reader`; `path` names it in messages. Column names match
    /// in any case, and the separator is the header line's:
    ///
    /// ```
    /// use tamcal::dataset::{Dataset, VectorColumns};
    /// let text = "# logger output\nBx;By;Bz;temp\n1.5;-2;3;21.0\n";
    /// let ds = Dataset::from_reader(text.as_bytes(), "log.csv", &VectorColumns::default())?;
    /// assert_eq!(ds.readings, vec![[1.5, -2.0, 3.0]]);
    /// assert_eq!(ds.header, ["Bx", "By", "Bz", "temp"]);
    /// assert!(ds.b_ref.is_none());
    /// # Ok::<(), tamcal::Error>(())
    /// ```
    pub fn from_reader(
        reader: impl std::io::BufRead,
        path: &str,
        columns: &VectorColumns,
    ) -> Result<Self> {
        Self::from_data_reader(DataReader::new(reader, path, columns)?)
    }

    /// Reads every remaining row of `r`, e.g. one given another reference column.
    pub fn from_data_reader<R: std::io::BufRead>(mut r: DataReader<R>) -> Result<Self> {
        let mut ds = Dataset {
            path: r.check.path.clone(),
            header: r.header().to_vec(),
            columns: r.columns.clone(),
            records: Vec::new(),
            lines: Vec::new(),
            readings: Vec::new(),
            b_ref: r.has_reference().then(Vec::new),
            reference_column: r.reference_column().map(String::from),
            skipped: SkippedRows::default(),
        };
        while let Some(row) = r.next_row()? {
            ds.records.push(row.fields);
            ds.lines.push(row.line);
            ds.readings.push(row.vector);
            if let (Some(v), Some(b)) = (row.reference, ds.b_ref.as_mut()) {
                b.push(v);
            }
        }
        if ds.readings.is_empty() {
            return Err(r.no_rows_error());
        }
        ds.skipped = r.skipped().clone();
        Ok(ds)
    }

    pub fn len(&self) -> usize {
        self.readings.len()
    }
    pub fn is_empty(&self) -> bool {
        self.readings.is_empty()
    }

    /// The rows in `range` (see [`RowRange::resolve`]).
    pub fn rows(&self, range: RowRange) -> Result<Dataset> {
        let r = range.resolve(self.len(), &self.path)?;
        Ok(Dataset {
            path: self.path.clone(),
            header: self.header.clone(),
            columns: self.columns.clone(),
            records: self.records[r.clone()].to_vec(),
            lines: self.lines[r.clone()].to_vec(),
            readings: self.readings[r.clone()].to_vec(),
            b_ref: self.b_ref.as_ref().map(|b| b[r].to_vec()),
            reference_column: self.reference_column.clone(),
            skipped: self.skipped.clone(),
        })
    }

    /// The reference magnitude of every row: `field` if given, else the `b_ref` column,
    /// else `None` (methods that can, then fit an unknown constant magnitude).
    pub fn reference(&self, field: Option<f64>) -> Result<Option<Vec<f64>>> {
        match field {
            Some(f) if !(f > 0.0 && f.is_finite()) => Err(Error::Usage(format!(
                "--field {f}: the reference field must be a positive number in the data's units"
            ))),
            Some(f) => Ok(Some(vec![f; self.len()])),
            None => Ok(self.b_ref.clone()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every row in the order of the file, or the first error, as `next_row` gives them.
    fn one_by_one(mut r: DataReader<&[u8]>) -> Result<(Vec<[f64; 3]>, Vec<u64>, SkippedRows)> {
        let (mut vectors, mut lines) = (Vec::new(), Vec::new());
        while let Some(row) = r.next_row()? {
            vectors.push(row.vector);
            lines.push(row.line);
        }
        assert_eq!(r.rows_read(), vectors.len());
        Ok((vectors, lines, r.skipped().clone()))
    }

    /// The same, read in batches of `max` records and checked apart, as `apply` does.
    fn in_batches(
        mut r: DataReader<&[u8]>,
        max: usize,
    ) -> Result<(Vec<[f64; 3]>, Vec<u64>, SkippedRows)> {
        let check = r.row_check();
        let mut batch = UncheckedBatch::default();
        let mut next = UncheckedRecord::default();
        let (mut vectors, mut lines, mut skipped) =
            (Vec::new(), Vec::new(), SkippedRows::default());
        let (mut v, mut kept) = (Vec::new(), Vec::new());
        let mut more = true;
        while more {
            batch.clear();
            while batch.len() < max {
                more = r.read_unchecked(&mut next)?;
                if !more {
                    break;
                }
                batch.push(&mut next);
            }
            check.check_batch(&mut batch, vectors.len(), &mut skipped, &mut v, &mut kept)?;
            vectors.extend_from_slice(&v);
            lines.extend(kept.iter().map(|&k| batch.lines[k]));
        }
        r.add_checked(vectors.len(), skipped);
        assert_eq!(r.rows_read(), vectors.len());
        Ok((vectors, lines, r.skipped().clone()))
    }

    #[test]
    fn rows_checked_in_batches_are_those_read_one_by_one_wherever_the_batches_end() {
        // Rows that cannot be read of both kinds: not UTF-8 (the reader finds it) and a
        // bad value or width (the check finds it), some next to each other, and two
        // unreadable rows last, after the last good one.
        let mut text = b"bx,by,bz,b_ref\n".to_vec();
        for i in 0..30 {
            match i % 7 {
                1 | 2 => text.extend_from_slice(b"1,\xb5,3,50\n"),
                3 => text.extend_from_slice(b"1,2,oops,50\n"),
                5 => text.extend_from_slice(b"1,2\n"),
                _ => text.extend_from_slice(format!("{i},2,3,50\n").as_bytes()),
            }
        }
        text.extend_from_slice(b"\xb5,1,2,3\n1,2,3,-4\n");
        for skip in [true, false] {
            let open = || {
                DataReader::new(&text[..], "f.csv", &VectorColumns::default())
                    .unwrap()
                    .skip_bad_rows(skip)
            };
            let expected = one_by_one(open()).map_err(|e| e.to_string());
            if skip {
                let (vectors, _, skipped) = expected.as_ref().unwrap();
                assert_eq!((vectors.len(), skipped.count), (13, 19));
            }
            for max in [1, 2, 3, 5, 64] {
                let got = in_batches(open(), max).map_err(|e| e.to_string());
                assert_eq!(got, expected, "batches of {max}, skip {skip}");
            }
        }
    }
}
