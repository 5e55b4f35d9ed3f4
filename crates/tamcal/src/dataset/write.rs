//! Writing rows out in the layout of the file they came from: its separator and line
//! ends, with CSV quoting.

use super::LineEnd;

/// Builds CSV rows in a byte buffer, quoting as the csv crate's writer does by default:
/// a field is quoted when it holds the separator, a quote, CR or LF, and a quote inside
/// it is doubled. A row's first field is also quoted when it starts with `#`, which
/// tamcal's reader would otherwise take for the start of a comment line.
///
/// `apply` writes every input field again for each row. Through `csv::Writer` that
/// stepped a state machine for every byte, the largest part of writing a row; here a
/// field that needs no quotes (almost every one) is one table look-up per byte and a
/// copy.
pub struct RowWriter {
    delimiter: u8,
    line_end: &'static [u8],
    needs_quotes: [bool; 256],
    buffer: Vec<u8>,
    at_row_start: bool,
}

impl RowWriter {
    pub fn new(delimiter: u8, line_end: LineEnd) -> Self {
        let mut needs_quotes = [false; 256];
        for b in [delimiter, b'"', b'\r', b'\n'] {
            needs_quotes[b as usize] = true;
        }
        RowWriter {
            delimiter,
            line_end: match line_end {
                LineEnd::Lf => b"\n",
                LineEnd::CrLf => b"\r\n",
                LineEnd::Cr => b"\r",
            },
            needs_quotes,
            buffer: Vec::new(),
            at_row_start: true,
        }
    }

    /// Starts a field: the separator, unless it is the row's first. Whether it is.
    /// Forced inline: left to the compiler, 1 M rows applied 3 % slower (perf stat,
    /// three alternated runs against the binary before it was split out).
    #[inline(always)]
    fn start_field(&mut self) -> bool {
        let first = std::mem::replace(&mut self.at_row_start, false);
        if !first {
            self.buffer.push(self.delimiter);
        }
        first
    }

    /// Appends one field to the row being built.
    pub fn field(&mut self, field: &[u8]) {
        let first = self.start_field();
        let quoted = field.iter().any(|&b| self.needs_quotes[b as usize])
            || (first && field.first() == Some(&b'#'));
        if !quoted {
            self.buffer.extend_from_slice(field);
            return;
        }
        self.buffer.push(b'"');
        for part in field.split_inclusive(|&b| b == b'"') {
            self.buffer.extend_from_slice(part);
            if part.last() == Some(&b'"') {
                self.buffer.push(b'"');
            }
        }
        self.buffer.push(b'"');
    }

    /// Appends every field of `record`, as [`RowWriter::field`] would one by one.
    pub fn fields(&mut self, record: &csv::StringRecord) {
        // One pass over the record's bytes, without a branch per byte (so that it
        // vectorises), finds the usual case: nothing to quote.
        let bytes = record.as_slice().as_bytes();
        let d = self.delimiter;
        let special = bytes.iter().fold(false, |any, &b| {
            any | ((b == d) | (b == b'"') | (b == b'\r') | (b == b'\n'))
        });
        if special || (self.at_row_start && bytes.first() == Some(&b'#')) {
            for f in record.iter() {
                self.field(f.as_bytes());
            }
            return;
        }
        self.buffer.reserve(bytes.len() + record.len());
        for f in record.iter() {
            self.start_field();
            self.buffer.extend_from_slice(f.as_bytes());
        }
    }

    /// Appends a number in the shortest form that reads back as the same `f64` (zmij,
    /// 2 × faster than ryu here: 25 against 53 ns, a sixth of writing a row), with a
    /// decimal comma for `decimal_comma`. Such a field never needs quotes: a file whose
    /// numbers have decimal commas is not separated by commas.
    pub fn number(&mut self, value: f64, decimal_comma: bool, format: &mut zmij::Buffer) {
        let text = format.format(value).as_bytes();
        self.start_field();
        let start = self.buffer.len();
        self.buffer.extend_from_slice(text);
        if decimal_comma {
            for b in &mut self.buffer[start..] {
                if *b == b'.' {
                    *b = b',';
                }
            }
        }
    }

    /// Ends the row being built.
    pub fn end_row(&mut self) {
        self.buffer.extend_from_slice(self.line_end);
        self.at_row_start = true;
    }

    /// The rows built so far.
    pub fn buffer(&self) -> &[u8] {
        &self.buffer
    }

    /// Forgets the rows built so far, keeping the buffer's storage.
    pub fn clear(&mut self) {
        self.buffer.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What the csv crate's writer makes of the same rows (none of which starts with `#`).
    fn by_csv_crate(rows: &[Vec<&str>], delimiter: u8, line_end: LineEnd) -> Vec<u8> {
        let mut w = csv::WriterBuilder::new()
            .delimiter(delimiter)
            .terminator(match line_end {
                LineEnd::Lf => csv::Terminator::Any(b'\n'),
                LineEnd::CrLf => csv::Terminator::CRLF,
                LineEnd::Cr => csv::Terminator::Any(b'\r'),
            })
            .from_writer(Vec::new());
        for row in rows {
            w.write_record(row).unwrap();
        }
        w.into_inner().unwrap()
    }

    #[test]
    fn rows_are_written_as_the_csv_crate_writes_them() {
        let rows = vec![
            vec!["1.5", "-2", "3e4", "plain text"],
            vec!["a,b", "say \"hi\"", "two\nlines", "cr\rhere"],
            vec!["", "", "\"", "a;b\tc"],
            vec!["x\r\ny", "\"\"", " ", "end"],
        ];
        for delimiter in [b',', b';', b'\t', b' '] {
            for line_end in [LineEnd::Lf, LineEnd::CrLf, LineEnd::Cr] {
                let mut w = RowWriter::new(delimiter, line_end);
                for row in &rows {
                    for f in row {
                        w.field(f.as_bytes());
                    }
                    w.end_row();
                }
                assert_eq!(
                    String::from_utf8_lossy(w.buffer()),
                    String::from_utf8_lossy(&by_csv_crate(&rows, delimiter, line_end)),
                    "delimiter {:?}, {line_end:?}",
                    delimiter as char
                );
            }
        }
    }

    #[test]
    fn a_record_written_at_once_is_written_as_field_by_field() {
        let records = [
            vec!["1.5", "-2", "3e4", "plain text"],
            vec!["a,b", "x", "y", "z"],
            vec!["#1", "2", "3", "4"],
            vec!["", "", "", ""],
            vec!["q\"", "2", "3", "4"],
        ];
        for delimiter in [b',', b';', b'\t', b' '] {
            for fields in &records {
                let record = csv::StringRecord::from(fields.clone());
                let (mut at_once, mut one_by_one) = (
                    RowWriter::new(delimiter, LineEnd::Lf),
                    RowWriter::new(delimiter, LineEnd::Lf),
                );
                // After a field, as apply writes its own columns after the input's
                // too, and at a row's start.
                for lead in [false, true] {
                    if lead {
                        at_once.field(b"0");
                        one_by_one.field(b"0");
                    }
                    at_once.fields(&record);
                    for f in fields {
                        one_by_one.field(f.as_bytes());
                    }
                    at_once.end_row();
                    one_by_one.end_row();
                }
                assert_eq!(at_once.buffer(), one_by_one.buffer(), "{fields:?}");
            }
        }
    }

    #[test]
    fn a_first_field_starting_with_a_hash_is_quoted_so_that_it_is_not_read_as_a_comment() {
        let mut w = RowWriter::new(b',', LineEnd::Lf);
        for f in ["#3", "#4"] {
            w.field(f.as_bytes());
        }
        w.end_row();
        w.field(b"1");
        w.number(0.25, false, &mut zmij::Buffer::new());
        w.end_row();
        assert_eq!(w.buffer(), b"\"#3\",#4\n1,0.25\n");
    }

    #[test]
    fn numbers_take_the_file_s_decimal_separator() {
        let mut format = zmij::Buffer::new();
        let mut w = RowWriter::new(b';', LineEnd::CrLf);
        w.number(45664.89, true, &mut format);
        w.number(-0.5, true, &mut format);
        w.number(1e-7, true, &mut format);
        w.number(50000.0, false, &mut format);
        w.number(2.5e20, true, &mut format);
        w.end_row();
        assert_eq!(w.buffer(), b"45664,89;-0,5;1e-7;50000.0;2,5e+20\r\n");
        w.clear();
        assert!(w.buffer().is_empty());
    }
}
