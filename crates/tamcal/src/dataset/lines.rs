//! The bytes of a data file as the CSV reader is given them: the header line found
//! (and the file's separator and line end with it), line ends made LF, runs of spaces
//! made one separator, and comment and empty lines left out and counted, so that every
//! message can still name the file's own line.

use crate::error::{Error, Result};

/// The bytes of `reader` up to and including the first line that is neither blank nor a
/// comment (the header), and the field separator that line uses: a comma, else a
/// semicolon, else a tab, as loggers and spreadsheets in other locales write them, else
/// a space (runs of spaces, as in the input files of Magneto and many serial loggers).
/// Lines may end in LF, CRLF or a lone CR, as the CSV reader accepts; so that only the
/// header is ever held here, a line ends at whichever comes first.
/// `data`: that line is a row (the caller names the columns), in which a comma beside
/// semicolons, tabs or spaces may be a decimal comma, so they are preferred to it.
pub(super) fn read_header_bytes(
    reader: &mut impl std::io::BufRead,
    path: &str,
    data: bool,
) -> Result<(Vec<u8>, u8)> {
    let mut head = Vec::new();
    loop {
        let line_start = head.len();
        let ended = read_through_line_end(reader, &mut head).map_err(|e| Error::io(path, e))?;
        let line = &head[line_start..];
        let line = line.strip_prefix("\u{feff}".as_bytes()).unwrap_or(line);
        let line = line
            .strip_suffix(b"\n")
            .or_else(|| line.strip_suffix(b"\r"))
            .unwrap_or(line);
        // Spaces alone, or empty fields (a spreadsheet's empty row), do not make a line
        // that can tell the separator, nor a header.
        let blank = line
            .iter()
            .all(|b| b.is_ascii_whitespace() || matches!(b, b',' | b';'));
        if ended && blank && !line.is_empty() {
            // Left as an empty line, which the reader drops and counts: the CSV reader
            // would take it for the header.
            let end = head.last().copied().unwrap_or(b'\n');
            head.truncate(line_start);
            head.push(end);
            continue;
        }
        if !ended || !(blank || line.starts_with(b"#")) {
            let count = |c: u8| line.iter().filter(|&&b| b == c).count();
            let inner_space = line.trim_ascii().contains(&b' ');
            // In a row, a comma between two digits where spaces part the fields
            // (`1,5 2,5 3`) is a decimal comma; `1, 2, 3` and `1,2,3` are separated by
            // commas.
            let decimal_commas = line
                .windows(3)
                .filter(|w| w[1] == b',')
                .all(|w| w[0].is_ascii_digit() && w[2].is_ascii_digit());
            let order = if data {
                [b';', b'\t', b',']
            } else {
                [b',', b';', b'\t']
            };
            let delimiter =
                if data && count(b';') + count(b'\t') == 0 && inner_space && decimal_commas {
                    b' '
                } else {
                    order
                        .into_iter()
                        .find(|&c| count(c) > 0)
                        .unwrap_or(if inner_space { b' ' } else { b',' })
                };
            return Ok((head, delimiter));
        }
    }
}

/// Appends to `buf` the bytes of `reader` through the next `\n` or `\r`; false at the
/// end of the input (whatever was left is appended).
fn read_through_line_end(
    reader: &mut impl std::io::BufRead,
    buf: &mut Vec<u8>,
) -> std::io::Result<bool> {
    loop {
        let available = match reader.fill_buf() {
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            r => r?,
        };
        if available.is_empty() {
            return Ok(false);
        }
        match available.iter().position(|&b| b == b'\n' || b == b'\r') {
            Some(i) => {
                buf.extend_from_slice(&available[..=i]);
                reader.consume(i + 1);
                return Ok(true);
            }
            None => {
                let len = available.len();
                buf.extend_from_slice(available);
                reader.consume(len);
            }
        }
    }
}

/// How a file's lines end.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineEnd {
    Lf,
    /// Windows.
    CrLf,
    /// Classic Mac OS.
    Cr,
}

/// The input with CR LF and lone CR line ends turned into LF when `active`. The CSV
/// reader accepts all three, but counts lines by LF only, and with CR LF it reports each
/// record one line early (rust-csv issue #395): error messages would name the wrong
/// line of every Windows file. Files with LF line ends pass through untouched.
pub(super) struct LfLineEnds<R> {
    active: bool,
    /// The last byte passed on was a CR turned into LF: an LF right after it is dropped.
    after_cr: bool,
    inner: R,
}

impl<R> LfLineEnds<R> {
    pub(super) fn new(inner: R, active: bool) -> Self {
        LfLineEnds {
            active,
            after_cr: false,
            inner,
        }
    }
}

impl<R: std::io::BufRead> std::io::Read for LfLineEnds<R> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        if !self.active {
            return self.inner.read(out);
        }
        loop {
            let input = self.inner.fill_buf()?;
            if input.is_empty() || out.is_empty() {
                return Ok(0);
            }
            let (mut taken, mut written) = (0, 0);
            while taken < input.len() && written < out.len() {
                let b = input[taken];
                taken += 1;
                match (b, self.after_cr) {
                    (b'\n', true) => self.after_cr = false,
                    (b'\r', _) => {
                        out[written] = b'\n';
                        written += 1;
                        self.after_cr = true;
                    }
                    _ => {
                        out[written] = b;
                        written += 1;
                        self.after_cr = false;
                    }
                }
            }
            self.inner.consume(taken);
            // A chunk that was a single dropped LF gave nothing: read on, as returning 0
            // would mean the end of the input.
            if written > 0 {
                return Ok(written);
            }
        }
    }
}

/// The input with every run of spaces (and tabs) between fields turned into one
/// [`SPACE_RUN_SEPARATOR`], and those at the start and end of a line dropped, when
/// `active`: for files whose fields are separated by spaces, which the CSV reader (one
/// separator byte) would read as empty fields between any two spaces. Line and field
/// counts are unchanged, so messages still name the right line and column. Fields
/// cannot be quoted in such a file.
pub(super) struct SpaceRuns<R> {
    active: bool,
    inner: R,
    buf: Vec<u8>,
    pos: usize,
    len: usize,
    /// Spaces were dropped since the last field byte on this line.
    pending: bool,
    at_line_start: bool,
}

/// What [`SpaceRuns`] puts between fields, and so the CSV reader's separator for such a
/// file: a tab, not a comma, so that a decimal comma (`1,5 2,5 3`) stays in its field.
pub(super) const SPACE_RUN_SEPARATOR: u8 = b'\t';

impl<R: std::io::Read> SpaceRuns<R> {
    pub(super) fn new(inner: R, active: bool) -> Self {
        SpaceRuns {
            active,
            inner,
            buf: if active { vec![0; 1 << 16] } else { Vec::new() },
            pos: 0,
            len: 0,
            pending: false,
            at_line_start: true,
        }
    }
}

impl<R: std::io::Read> std::io::Read for SpaceRuns<R> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        if !self.active {
            return self.inner.read(out);
        }
        let mut written = 0;
        while written < out.len() {
            if self.pos == self.len {
                // Hand over what there is before blocking on more input (a pipe).
                if written > 0 {
                    break;
                }
                self.len = loop {
                    match self.inner.read(&mut self.buf) {
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        r => break r?,
                    }
                };
                self.pos = 0;
                if self.len == 0 {
                    break;
                }
            }
            let b = self.buf[self.pos];
            match b {
                b' ' | b'\t' => {
                    self.pending = !self.at_line_start;
                    self.pos += 1;
                }
                b'\n' | b'\r' => {
                    self.pending = false;
                    self.at_line_start = true;
                    out[written] = b;
                    written += 1;
                    self.pos += 1;
                }
                _ if self.pending => {
                    // The separator for the spaces before this byte; the byte next.
                    out[written] = SPACE_RUN_SEPARATOR;
                    written += 1;
                    self.pending = false;
                }
                _ => {
                    self.at_line_start = false;
                    out[written] = b;
                    written += 1;
                    self.pos += 1;
                }
            }
        }
        Ok(written)
    }
}

/// The input without its comment lines (starting with `#`) and empty lines, which it
/// counts so that [`SkippedLines::line_in_file`] maps a line of what it passes on back
/// to the file's line. The CSV reader could skip them itself, but then reports the
/// first record after them at the line where they began (rust-csv issue #208): an
/// error in a log with a comment between its rows would name the wrong line.
/// A line that starts inside a quoted field (a note spanning lines) is part of that
/// field, whatever it holds, and is passed on: quotes are followed as the CSV reader
/// follows them.
pub(super) struct SkippedLines<R> {
    inner: R,
    /// The CSV reader's field separator: a quote opens a quoted field only after it
    /// or at a record's start.
    delimiter: u8,
    quoting: Quoting,
    /// The last byte passed on (an LF before the first).
    last: u8,
    /// Lines passed on and lines of the input, both complete ones, so far.
    passed: u64,
    seen: u64,
    at_line_start: bool,
    /// The current line is being dropped.
    dropping: bool,
    /// Where the offset (file line − line passed on) changed: from that line passed on
    /// (1-based), the offset. Entries for lines already read are dropped as it goes.
    offsets: std::collections::VecDeque<(u64, u64)>,
}

/// Where the bytes passed on stand in the CSV reader's quoting (RFC 4180, as the
/// `csv` crate reads it by default).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Quoting {
    Outside,
    Inside,
    /// A quote inside a quoted field: the next byte tells whether it closed the field
    /// or, a second quote, stands for one.
    QuoteInside,
}

impl<R: std::io::Read> SkippedLines<R> {
    pub(super) fn new(inner: R, delimiter: u8) -> Self {
        SkippedLines {
            inner,
            delimiter,
            quoting: Quoting::Outside,
            last: b'\n',
            passed: 0,
            seen: 0,
            at_line_start: true,
            dropping: false,
            offsets: std::collections::VecDeque::from([(1, 0)]),
        }
    }

    /// The file's line number of line `line` passed on. Lines must be asked in
    /// increasing order (as a reader meets them), which lets it forget the ones before.
    pub(super) fn line_in_file(&mut self, line: u64) -> u64 {
        while self.offsets.len() > 1 && self.offsets[1].0 <= line {
            self.offsets.pop_front();
        }
        line + self.offsets.front().map_or(0, |o| o.1)
    }

    /// Follows the quoting through `bytes`, which are passed on and follow the last
    /// bytes passed on.
    fn follow_quotes(&mut self, bytes: &[u8]) {
        let mut i = 0;
        while i < bytes.len() {
            match self.quoting {
                Quoting::QuoteInside if bytes[i] == b'"' => {
                    self.quoting = Quoting::Inside;
                    i += 1;
                }
                // The field closed; this byte is read outside it.
                Quoting::QuoteInside => self.quoting = Quoting::Outside,
                Quoting::Inside => match memchr::memchr(b'"', &bytes[i..]) {
                    Some(k) => {
                        self.quoting = Quoting::QuoteInside;
                        i += k + 1;
                    }
                    None => i = bytes.len(),
                },
                Quoting::Outside => match memchr::memchr(b'"', &bytes[i..]) {
                    Some(k) => {
                        let at = i + k;
                        let before = if at == 0 { self.last } else { bytes[at - 1] };
                        // Elsewhere in a field a quote is a character of it.
                        if before == self.delimiter || before == b'\n' {
                            self.quoting = Quoting::Inside;
                        }
                        i = at + 1;
                    }
                    None => i = bytes.len(),
                },
            }
        }
        if let Some(&b) = bytes.last() {
            self.last = b;
        }
    }

    fn start_line(&mut self, first: u8) {
        self.at_line_start = false;
        // `\r` starts an empty CR LF line in a file whose other lines end in LF alone.
        self.dropping = matches!(first, b'#' | b'\n' | b'\r');
        if !self.dropping {
            let offset = self.seen - self.passed;
            if self.offsets.back().is_none_or(|o| o.1 != offset) {
                self.offsets.push_back((self.passed + 1, offset));
            }
        }
    }
}

impl<R: std::io::Read> std::io::Read for SkippedLines<R> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        loop {
            let n = self.inner.read(out)?;
            if n == 0 {
                return Ok(0);
            }
            // Kept bytes are moved down over dropped ones, in place.
            let (mut read, mut written) = (0, 0);
            while read < n {
                if self.at_line_start {
                    if self.quoting == Quoting::Outside {
                        self.start_line(out[read]);
                    } else {
                        // Inside a quoted field: not a record's start, and never dropped.
                        self.at_line_start = false;
                    }
                }
                let end = memchr::memchr(b'\n', &out[read..n]).map(|i| read + i + 1);
                let stop = end.unwrap_or(n);
                if !self.dropping {
                    self.follow_quotes(&out[read..stop]);
                    if written != read {
                        out.copy_within(read..stop, written);
                    }
                    written += stop - read;
                }
                if end.is_some() {
                    self.seen += 1;
                    self.passed += u64::from(!self.dropping);
                    self.at_line_start = true;
                }
                read = stop;
            }
            // A read that was all dropped lines gave nothing: read on, as returning 0
            // would mean the end of the input.
            if written > 0 {
                return Ok(written);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cr_and_crlf_line_ends_become_lf_across_any_chunking() {
        use std::io::Read;
        let text = b"a\r\nb\rc\n\r\n\rd\r";
        // Capacity 1: every byte is its own chunk, so a CR and its LF always fall into
        // different reads, and some reads carry only a dropped LF.
        for capacity in [1, 2, 3, 64] {
            let mut r = LfLineEnds {
                active: true,
                after_cr: false,
                inner: std::io::BufReader::with_capacity(capacity, &text[..]),
            };
            let mut out = Vec::new();
            r.read_to_end(&mut out).unwrap();
            assert_eq!(out, b"a\nb\nc\n\n\nd\n", "capacity {capacity}");
        }
        let mut r = LfLineEnds {
            active: false,
            after_cr: false,
            inner: &text[..],
        };
        let mut out = Vec::new();
        r.read_to_end(&mut out).unwrap();
        assert_eq!(out, text, "inactive: untouched");
    }

    /// Gives at most `step` bytes a read, as a pipe may.
    struct Trickle<'a> {
        data: &'a [u8],
        step: usize,
    }

    impl std::io::Read for Trickle<'_> {
        fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
            let k = self.step.min(out.len()).min(self.data.len());
            out[..k].copy_from_slice(&self.data[..k]);
            self.data = &self.data[k..];
            Ok(k)
        }
    }

    /// Everything `r` gives, asked for `len` bytes at a time.
    fn read_in_reads_of(r: &mut impl std::io::Read, len: usize) -> Vec<u8> {
        let mut out = Vec::new();
        let mut buf = vec![0; len];
        loop {
            let k = r.read(&mut buf).unwrap();
            if k == 0 {
                return out;
            }
            out.extend_from_slice(&buf[..k]);
        }
    }

    #[test]
    fn runs_of_spaces_become_one_separator_across_any_chunking() {
        use std::io::Read;
        let text = b"  bx   by bz  \n# a  comment\n1 \t 2   3,5\n\n    \n-4 5 6";
        let want = b"bx\tby\tbz\n#\ta\tcomment\n1\t2\t3,5\n\n\n-4\t5\t6";
        // Reads of 1 byte (each space its own read, the separator owed across reads) and
        // output buffers of 1 byte (the separator and the field after it in separate
        // calls). A tab among spaces is one of them, and a comma stays in its field.
        for step in [1, 2, 3, 64] {
            for out_len in [1, 2, 5, 4096] {
                let mut r = SpaceRuns::new(Trickle { data: text, step }, true);
                let out = read_in_reads_of(&mut r, out_len);
                assert_eq!(
                    String::from_utf8_lossy(&out),
                    String::from_utf8_lossy(want),
                    "step {step}, out {out_len}"
                );
            }
        }
        let mut r = SpaceRuns::new(&text[..], false);
        let mut out = Vec::new();
        r.read_to_end(&mut out).unwrap();
        assert_eq!(out, text, "inactive: untouched");
    }

    #[test]
    fn comment_and_empty_lines_are_left_out_and_counted_across_any_chunking() {
        let text = b"# c\nh\n\n# x\na,1\nb,2\n#\n\n\nc,3\nd";
        // Passed on: h a,1 b,2 c,3 d, at lines 2, 5, 6, 10, 11 of the file.
        let want_lines = [2, 5, 6, 10, 11];
        for step in [1, 2, 3, 5, 64] {
            for out_len in [1, 2, 7, 4096] {
                let mut r = SkippedLines::new(Trickle { data: text, step }, b',');
                let out = read_in_reads_of(&mut r, out_len);
                assert_eq!(
                    String::from_utf8_lossy(&out),
                    "h\na,1\nb,2\nc,3\nd",
                    "step {step}, out {out_len}"
                );
                let lines: Vec<u64> = (1..=5).map(|l| r.line_in_file(l)).collect();
                assert_eq!(lines, want_lines, "step {step}, out {out_len}");
            }
        }
    }

    #[test]
    fn lines_inside_a_quoted_field_are_kept_whatever_they_hold() {
        // A note spanning lines holds a `#` line and an empty one; `""` stands for a
        // quote inside quotes; a quote within an unquoted field is a character, so the
        // `#d` after it is a comment again.
        let text = "h,n\na,\"x\n# y\n\nz\"\n# c\nb,\"q\"\"\n#r\"\nc,1\"2\n#d\ne,\"\"\n#f\n";
        let want = "h,n\na,\"x\n# y\n\nz\"\nb,\"q\"\"\n#r\"\nc,1\"2\ne,\"\"\n";
        // The lines passed on are lines 1-5, 7-9 and 11 of the file.
        let want_lines = [1, 2, 3, 4, 5, 7, 8, 9, 11];
        for step in [1, 2, 3, 5, 64] {
            for out_len in [1, 2, 7, 4096] {
                let mut r = SkippedLines::new(
                    Trickle {
                        data: text.as_bytes(),
                        step,
                    },
                    b',',
                );
                let out = read_in_reads_of(&mut r, out_len);
                assert_eq!(
                    String::from_utf8_lossy(&out),
                    want,
                    "step {step}, out {out_len}"
                );
                let lines: Vec<u64> = (1..=9).map(|l| r.line_in_file(l)).collect();
                assert_eq!(lines, want_lines, "step {step}, out {out_len}");
            }
        }
        // Another separator: after a comma that is not one, a quote is a character.
        let text = "h;n\na,\"x\n#y\n";
        let mut r = SkippedLines::new(
            Trickle {
                data: text.as_bytes(),
                step: 64,
            },
            b';',
        );
        assert_eq!(read_in_reads_of(&mut r, 64), b"h;n\na,\"x\n");
    }

    proptest::proptest! {
        /// Any records, written as the csv crate writes them (quoting fields that hold
        /// quotes, separators or line ends, and so lines that start with `#` or are
        /// empty inside them), with comment and empty lines between them: exactly the
        /// lines between go, and each record is still found at its own line.
        #[test]
        fn only_the_lines_between_records_are_left_out(
            records in proptest::collection::vec(
                proptest::collection::vec("[a1#\", \n]{0,5}", 1..4),
                1..8,
            ),
            between in proptest::collection::vec(
                proptest::sample::select(vec!["", "\n", "#\n", "# a \"b\n", "#,\"\n\n"]),
                8,
            ),
            step in 1usize..9,
        ) {
            let (mut text, mut want) = (String::new(), String::new());
            let (mut file_line, mut passed_line) = (1u64, 1u64);
            let mut starts = Vec::new();
            for (record, skipped) in records.iter().zip(&between) {
                text += skipped;
                file_line += skipped.matches('\n').count() as u64;
                // A first field written as `#…` would be a comment line: such a row
                // cannot be told from one.
                let mut fields = record.clone();
                fields[0].insert(0, 'v');
                let mut w = csv::WriterBuilder::new()
                    .terminator(csv::Terminator::Any(b'\n'))
                    .from_writer(Vec::new());
                w.write_record(&fields).unwrap();
                let line = String::from_utf8(w.into_inner().unwrap()).unwrap();
                starts.push((passed_line, file_line));
                let lines = line.matches('\n').count() as u64;
                file_line += lines;
                passed_line += lines;
                text += &line;
                want += &line;
            }
            let mut r = SkippedLines::new(Trickle { data: text.as_bytes(), step }, b',');
            let out = read_in_reads_of(&mut r, 7);
            proptest::prop_assert_eq!(String::from_utf8_lossy(&out), want);
            for (passed, file) in starts {
                proptest::prop_assert_eq!(r.line_in_file(passed), file);
            }
        }
    }

    #[test]
    fn the_separator_is_the_header_lines_not_the_comments() {
        // A comment full of commas, then a semicolon header: the header decides.
        let text = "\u{feff}# a, b, c\r\nbx;by;bz\r\n1,5;2;3\r\n";
        let (head, sep) = read_header_bytes(&mut text.as_bytes(), "t.csv", false).unwrap();
        assert_eq!(sep, b';');
        // Up to and including the header's line end (its CR: the LF that follows is left
        // to the CSV reader, which takes CR LF as one line end), and not a byte further.
        assert_eq!(head, "\u{feff}# a, b, c\r\nbx;by;bz\r".as_bytes());
        // Lone-CR line ends (old loggers): the header still ends at its own line end.
        let text = "# c\rbx;by;bz\r1;2;3\r4;5;6\r";
        let (head, sep) = read_header_bytes(&mut text.as_bytes(), "t.csv", false).unwrap();
        assert_eq!((head.as_slice(), sep), ("# c\rbx;by;bz\r".as_bytes(), b';'));
        // CRLF: the LF after a comment's CR is a blank line, not the header.
        let text = "# c\r\nbx\tby\tbz\r\n1\t2\t3\r\n";
        let (head, sep) = read_header_bytes(&mut text.as_bytes(), "t.csv", false).unwrap();
        assert_eq!(
            (head.as_slice(), sep),
            ("# c\r\nbx\tby\tbz\r".as_bytes(), b'\t')
        );
        for (text, sep) in [
            ("bx\tby\tbz", b'\t'),
            ("bx,by;bz", b','),
            ("# only a comment\n", b','),
            ("", b','),
        ] {
            let (head, got) = read_header_bytes(&mut text.as_bytes(), "t.csv", false).unwrap();
            assert_eq!(got, sep, "{text:?}");
            assert_eq!(
                head,
                text.as_bytes(),
                "{text:?}: the whole text, having no more lines"
            );
            // A first line that is a row: commas beside semicolons are decimal commas.
            if text.contains(';') {
                let (_, got) = read_header_bytes(&mut text.as_bytes(), "t.csv", true).unwrap();
                assert_eq!(got, b';', "{text:?} as a row");
            }
        }
        // Rows: decimal commas between spaces, and commas that part fields.
        for (text, sep) in [
            ("1,5 -2,25  3", b' '),
            ("1, 2, 3", b','),
            ("1,2,3", b','),
            ("1.5 2.5 3", b' '),
            ("1,5\t2,5\t3", b'\t'),
        ] {
            let (_, got) = read_header_bytes(&mut text.as_bytes(), "t.csv", true).unwrap();
            assert_eq!(got, sep, "{text:?} as a row");
        }
    }
}
