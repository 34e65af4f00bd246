//! Leica PTX (the ASCII interchange format of Cyclone) read in one pass, every scan of a file.
//!
//! A PTX file is a sequence of scans. Each scan is a 10-line header (number of columns, number
//! of rows, the scanner's registered position, its registered axes X, Y and Z, then a 4 x 4
//! transformation matrix written transposed: its last line holds the translation) followed by
//! `columns x rows` point lines `x y z intensity [r g b]`, column after column. The counts of
//! the header are the only framing: a line past them starts the next scan's header, so a point
//! line where a header is due, or a scan that ends before its count, is an error naming the
//! line (P. Bourke's description of the format, paulbourke.net/dataformats/ptx, and Leica's
//! Cyclone help).
//!
//! The file is read in blocks of a few megabytes; the point lines of a block are parsed in
//! parallel straight into the output arrays, so memory is that of the arrays plus one block.

use std::fs::File;
use std::io::Read;
use std::path::Path;

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::pool::run_in_pool;

/// Bytes read at a time.
const BLOCK: usize = 8 << 20;
/// Point lines parsed per parallel task.
const TASK_LINES: usize = 8192;
/// The shortest point line (`0 0 0 0` and its newline), bytes: a bound on the points a file of
/// a given size can hold, checked before the arrays are allocated.
const MIN_POINT_LINE: u64 = 8;

/// One scan's header.
#[derive(Debug, Clone, PartialEq)]
pub struct PtxHeader {
    /// Columns (vertical sweeps) of the grid.
    pub columns: usize,
    /// Points per column.
    pub rows: usize,
    /// The scanner's registered position (header line 3), metres.
    pub scanner_position: [f64; 3],
    /// The scanner's registered axes X, Y, Z (header lines 4-6).
    pub scanner_axes: [[f64; 3]; 3],
    /// `t_registered_scanner`, row-major: maps the scan's points into the registered frame
    /// (the header's matrix, transposed back).
    pub t_registered_scanner: [[f64; 4]; 4],
    /// 1-based line number of the header's first line.
    pub first_line: usize,
    /// Values per point line (4: `x y z i`, 7: `x y z i r g b`); 0 for a scan of no points.
    pub width: usize,
}

impl PtxHeader {
    /// `columns * rows`.
    pub fn points(&self) -> usize {
        self.columns * self.rows
    }
}

/// One scan's points in the file's order (column after column).
#[derive(Debug, Clone, PartialEq)]
pub struct PtxScan {
    /// The scan's header.
    pub header: PtxHeader,
    /// `x, y, z` of every point line, `3 * columns * rows` values, scanner frame, metres.
    pub xyz: Vec<f64>,
    /// Intensity of every point line, `columns * rows` values.
    pub intensity: Vec<f32>,
    /// `r, g, b` of every point line when the scan has colour (`3 * columns * rows`), else empty.
    pub rgb: Vec<u8>,
}

/// Every scan's header of a PTX file, the point lines counted but not parsed.
///
/// # Errors
/// [`Error::Io`] when the file cannot be read; [`Error::FileFormat`] naming the line for a bad
/// header, a point line where a header is due (lines beyond the header's count), or a file
/// that ends before a scan's count.
///
/// ```
/// let dir = std::env::temp_dir().join("rangefuse_ptx_doc_headers");
/// std::fs::create_dir_all(&dir).unwrap();
/// let p = dir.join("two.ptx");
/// let head = "1\n2\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n";
/// let scan = format!("{head}1 0 0 0.5\n1 0 1 0.5\n");
/// std::fs::write(&p, format!("{scan}{scan}")).unwrap();
/// let headers = rangefuse_core::ptx::ptx_headers(&p).unwrap();
/// assert_eq!(headers.len(), 2);
/// assert_eq!((headers[1].columns, headers[1].rows, headers[1].first_line), (1, 2, 13));
/// ```
pub fn ptx_headers(path: &Path) -> Result<Vec<PtxHeader>> {
    Ok(Reader::open(path)?.run(None)?.0)
}

/// Scan `scan` (0-based) of a PTX file, with every scan's header; the rest of the file is
/// checked against its headers' counts too.
///
/// # Errors
/// As [`ptx_headers`], and [`Error::IndexOutOfRange`] for a scan the file does not hold,
/// [`Error::FileFormat`] for a point line that is not 4 or 7 numbers (or not as wide as the
/// scan's first), [`Error::ThreadPool`] for `num_threads` = 0.
///
/// ```
/// let dir = std::env::temp_dir().join("rangefuse_ptx_doc_read");
/// std::fs::create_dir_all(&dir).unwrap();
/// let p = dir.join("one.ptx");
/// let head = "1\n2\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 0\n5 6 7 1\n";
/// std::fs::write(&p, format!("{head}1 0 0 0.25\n1 0 1 0.75\n")).unwrap();
/// let (scan, _) = rangefuse_core::ptx::read_ptx(&p, 0, None).unwrap();
/// assert_eq!(scan.xyz, vec![1.0, 0.0, 0.0, 1.0, 0.0, 1.0]);
/// assert_eq!(scan.intensity, vec![0.25, 0.75]);
/// assert_eq!(scan.header.t_registered_scanner[0][3], 5.0);
/// // One point line too many: the error names the line.
/// std::fs::write(&p, format!("{head}1 0 0 0.25\n1 0 1 0.75\n1 1 1 0.5\n")).unwrap();
/// let err = rangefuse_core::ptx::read_ptx(&p, 0, None).unwrap_err().to_string();
/// assert!(err.contains(":13:"), "{err}");
/// ```
pub fn read_ptx(
    path: &Path,
    scan: usize,
    num_threads: Option<usize>,
) -> Result<(PtxScan, Vec<PtxHeader>)> {
    let reader = Reader::open(path)?;
    run_in_pool(num_threads, || {
        let (headers, found) = reader.run(Some(scan))?;
        match found {
            Some(s) => Ok((s, headers)),
            None => Err(Error::IndexOutOfRange { arg: "scan", index: scan, len: headers.len() }),
        }
    })?
}

/// How a grid stored as `stored.0 x stored.1` cells (PTX: columns x points per column) becomes
/// the image seen from the scanner (row 0 at the top, columns left to right).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GridOrder {
    /// The stored axis (0 or 1) along which the elevation steps: it becomes the image's rows.
    pub elevation_axis: usize,
    /// Reverse the rows (the file's sweep runs bottom up).
    pub rows_flipped: bool,
    /// Reverse the columns (the file's columns run right to left as seen from the scanner).
    pub columns_flipped: bool,
}

/// The cells of a stored grid (`stored.0 x stored.1` cells of `channels` values each, the second
/// axis contiguous) in the image order of `order`, as a new row-major `rows x cols x channels`
/// array; rows are filled in parallel in a pool of `num_threads` (default: the caller's).
///
/// # Errors
/// [`Error::ShapeMismatch`] when `data` is not `stored.0 * stored.1 * channels` long or
/// `channels` is 0, [`Error::InvalidParameter`] for an `elevation_axis` other than 0 or 1.
///
/// ```
/// use rangefuse_core::ptx::{orient_grid, GridOrder};
/// // Two stored columns of three points, each column bottom up: the image is 3 x 2, top down.
/// let stored = [1, 2, 3, 4, 5, 6];
/// let order = GridOrder { elevation_axis: 1, rows_flipped: true, columns_flipped: false };
/// assert_eq!(orient_grid(&stored, (2, 3), 1, order, None).unwrap(), vec![3, 6, 2, 5, 1, 4]);
/// ```
pub fn orient_grid<T: Copy + Send + Sync>(
    data: &[T],
    stored: (usize, usize),
    channels: usize,
    order: GridOrder,
    num_threads: Option<usize>,
) -> Result<Vec<T>> {
    let (a, b) = stored;
    if channels == 0 || a.checked_mul(b).and_then(|n| n.checked_mul(channels)) != Some(data.len()) {
        return Err(Error::ShapeMismatch {
            arg: "data",
            expected: format!("{a} x {b} cells of {channels} values"),
            got: format!("{} values", data.len()),
        });
    }
    if order.elevation_axis > 1 {
        return Err(Error::InvalidParameter {
            arg: "elevation_axis",
            value: order.elevation_axis as f64,
            expected: "0 or 1",
        });
    }
    let (rows, cols) = if order.elevation_axis == 0 { (a, b) } else { (b, a) };
    let Some(&first) = data.first() else { return Ok(Vec::new()) };
    let mut out = vec![first; data.len()];
    run_in_pool(num_threads, || {
        out.par_chunks_mut(cols * channels).enumerate().for_each(|(r, line)| {
            let rr = if order.rows_flipped { rows - 1 - r } else { r };
            for (c, cell) in line.chunks_exact_mut(channels).enumerate() {
                let cc = if order.columns_flipped { cols - 1 - c } else { c };
                let (x, y) = if order.elevation_axis == 0 { (rr, cc) } else { (cc, rr) };
                let at = (x * b + y) * channels;
                cell.copy_from_slice(&data[at..at + channels]);
            }
        })
    })?;
    Ok(out)
}

/// What the reader expects next.
enum State {
    /// Header line `k` (0-9) of a scan whose first line is `first`.
    Header { k: usize, first: usize },
    /// Point lines of the current scan, `done` of `header.points()` read.
    Points { done: usize },
}

struct Reader {
    file: File,
    name: String,
    size: u64,
}

/// The scan being read: its header lines so far and, if it is the one wanted, its arrays.
#[derive(Default)]
struct Current {
    values: Vec<Vec<f64>>,
    header: Option<PtxHeader>,
    out: Option<PtxScan>,
}

impl Reader {
    fn open(path: &Path) -> Result<Self> {
        let name = path.display().to_string();
        let io = |e: std::io::Error| Error::Io { path: name.clone(), reason: e.to_string() };
        let file = File::open(path).map_err(io)?;
        let size = file.metadata().map_err(io)?.len();
        Ok(Self { file, name, size })
    }

    fn format(&self, line: usize, reason: String) -> Error {
        Error::FileFormat { path: self.name.clone(), line, reason }
    }

    /// Reads the whole file: every header, and scan `want`'s points.
    fn run(mut self, want: Option<usize>) -> Result<(Vec<PtxHeader>, Option<PtxScan>)> {
        let mut headers: Vec<PtxHeader> = Vec::new();
        let mut found = None;
        let mut cur = Current::default();
        let mut state = State::Header { k: 0, first: 1 };
        let mut line_no = 0usize; // lines completed before the block's first
        let mut buf: Vec<u8> = Vec::with_capacity(BLOCK + 4096);
        let mut consumed = 0u64;
        let mut eof = false;
        while !eof {
            let start = buf.len();
            buf.resize(start + BLOCK, 0);
            let got = self.read_some(&mut buf[start..])?;
            buf.truncate(start + got);
            consumed += got as u64;
            eof = got == 0;
            // Complete lines only, except at the end of the file.
            let end = if eof {
                buf.len()
            } else {
                match memchr::memrchr(b'\n', &buf) {
                    Some(i) => i + 1,
                    None => continue,
                }
            };
            let lines = split_lines(&buf[..end]);
            let mut i = 0;
            while i < lines.len() {
                let no = line_no + i + 1;
                match state {
                    State::Header { k, first } => {
                        let text = lines[i];
                        if k == 0 && is_blank(text) {
                            i += 1; // blank lines between scans and at the end
                            state = State::Header { k: 0, first: no + 1 };
                            continue;
                        }
                        if k == 0 && !headers.is_empty() && count_numbers(text) > 1 {
                            let h = &headers[headers.len() - 1];
                            return Err(self.format(
                                no,
                                format!(
                                    "a point line beyond scan {}'s {} columns x {} rows = {} \
                                     points (header at line {}); the next scan's header was due",
                                    headers.len() - 1,
                                    h.columns,
                                    h.rows,
                                    h.points(),
                                    h.first_line
                                ),
                            ));
                        }
                        cur.values.push(self.header_line(text, k, no)?);
                        i += 1;
                        if k < 9 {
                            state = State::Header { k: k + 1, first };
                            continue;
                        }
                        let h = self.make_header(&cur.values, first, consumed)?;
                        cur.values.clear();
                        let wanted = want == Some(headers.len());
                        cur.out = wanted.then(|| PtxScan {
                            header: h.clone(),
                            xyz: Vec::new(),
                            intensity: Vec::new(),
                            rgb: Vec::new(),
                        });
                        cur.header = Some(h);
                        state = State::Points { done: 0 };
                        if cur.header.as_ref().is_some_and(|h| h.points() == 0) {
                            self.finish_scan(&mut cur, &mut headers, &mut found);
                            state = State::Header { k: 0, first: no + 1 };
                        }
                    }
                    State::Points { done } => {
                        let Some(h) = cur.header.as_mut() else { unreachable_state()? };
                        let n = h.points();
                        let take = (n - done).min(lines.len() - i);
                        let chunk = &lines[i..i + take];
                        if let Some(out) = cur.out.as_mut() {
                            if done == 0 {
                                h.width = self.first_width(chunk[0], line_no + i + 1)?;
                                out.header.width = h.width;
                                out.xyz = vec![0.0; 3 * n];
                                out.intensity = vec![0.0; n];
                                if h.width == 7 {
                                    out.rgb = vec![0; 3 * n];
                                }
                            }
                            self.parse_points(chunk, line_no + i + 1, done, out)?;
                        } else if let Some(j) = chunk.iter().position(|l| is_blank(l)) {
                            return Err(self.blank_in_points(line_no + i + j + 1));
                        } else if done == 0 {
                            h.width = self.first_width(chunk[0], line_no + i + 1)?;
                        }
                        i += take;
                        if done + take == n {
                            self.finish_scan(&mut cur, &mut headers, &mut found);
                            state = State::Header { k: 0, first: line_no + i + 1 };
                        } else {
                            state = State::Points { done: done + take };
                        }
                    }
                }
            }
            line_no += lines.len();
            buf.drain(..end);
        }
        match state {
            State::Header { k: 0, .. } if !headers.is_empty() => Ok((headers, found)),
            State::Header { k: 0, .. } => Err(self.format(1, "the file holds no PTX scan".into())),
            State::Header { k, first } => Err(self.format(
                line_no,
                format!(
                    "the file ends inside the header of scan {} (line {first}) after {k} of its \
                     10 lines",
                    headers.len()
                ),
            )),
            State::Points { done } => {
                let h =
                    cur.header.as_ref().map_or((0, 0, 0), |h| (h.columns, h.rows, h.first_line));
                Err(self.format(
                    line_no,
                    format!(
                        "truncated PTX: scan {} (header at line {}) has {} columns x {} rows = {} \
                         point lines, the file ends after {done}",
                        headers.len(),
                        h.2,
                        h.0,
                        h.1,
                        h.0 * h.1
                    ),
                ))
            }
        }
    }

    fn read_some(&mut self, into: &mut [u8]) -> Result<usize> {
        loop {
            match self.file.read(into) {
                Ok(n) => return Ok(n),
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(Error::Io { path: self.name.clone(), reason: e.to_string() }),
            }
        }
    }

    fn finish_scan(
        &self,
        cur: &mut Current,
        headers: &mut Vec<PtxHeader>,
        found: &mut Option<PtxScan>,
    ) {
        if let Some(h) = cur.header.take() {
            headers.push(h);
        }
        if let Some(out) = cur.out.take() {
            *found = Some(out);
        }
    }

    fn blank_in_points(&self, no: usize) -> Error {
        self.format(no, "a blank line inside a scan's point lines".into())
    }

    /// Header line `k`: one positive integer (lines 1-2), 3 numbers (3-6) or 4 (7-10).
    fn header_line(&self, text: &[u8], k: usize, no: usize) -> Result<Vec<f64>> {
        let shown = String::from_utf8_lossy(&text[..text.len().min(60)]).into_owned();
        if k < 2 {
            let s = std::str::from_utf8(text).unwrap_or("").trim();
            return match s.parse::<u64>() {
                Ok(v) if v >= 1 => Ok(vec![v as f64]),
                _ => Err(self.format(
                    no,
                    format!(
                        "a PTX scan starts with its number of {} (one positive integer a line); \
                         got {shown:?}",
                        if k == 0 { "columns" } else { "rows" }
                    ),
                )),
            };
        }
        let width = if k < 6 { 3 } else { 4 };
        let mut vals = [0.0; 7];
        match parse_numbers(text, &mut vals) {
            Some(n) if n == width && vals[..n].iter().all(|v| v.is_finite()) => {
                Ok(vals[..n].to_vec())
            }
            _ => Err(self.format(
                no,
                format!(
                    "PTX header line {} must hold {width} finite numbers, got {shown:?}",
                    k + 1
                ),
            )),
        }
    }

    fn make_header(&self, v: &[Vec<f64>], first: usize, size_read: u64) -> Result<PtxHeader> {
        let (columns, rows) = (v[0][0] as usize, v[1][0] as usize);
        let n = (columns as u64).checked_mul(rows as u64);
        let bytes_left = self.size.saturating_sub(size_read.min(self.size));
        // A bound, not the count: the block holding the header was read in full already.
        if n.is_none_or(|n| n.saturating_mul(MIN_POINT_LINE) > bytes_left + BLOCK as u64) {
            return Err(self.format(
                first,
                format!(
                    "the header's {columns} columns x {rows} rows need more point lines than \
                     the file's {} bytes can hold",
                    self.size
                ),
            ));
        }
        for (k, row) in v[6..10].iter().enumerate() {
            let want = if k == 3 { 1.0 } else { 0.0 };
            if (row[3] - want).abs() > 1e-6 {
                return Err(self
                    .format(first + 6 + k, "the PTX matrix's last column must be 0 0 0 1".into()));
            }
        }
        let mut t = [[0.0; 4]; 4];
        for i in 0..3 {
            for j in 0..3 {
                t[i][j] = v[6 + j][i];
            }
            t[i][3] = v[9][i];
        }
        t[3][3] = 1.0;
        let three = |r: &Vec<f64>| [r[0], r[1], r[2]];
        Ok(PtxHeader {
            columns,
            rows,
            scanner_position: three(&v[2]),
            scanner_axes: [three(&v[3]), three(&v[4]), three(&v[5])],
            t_registered_scanner: t,
            first_line: first,
            width: 0,
        })
    }

    fn first_width(&self, text: &[u8], no: usize) -> Result<usize> {
        match count_numbers(text) {
            w @ (4 | 7) => Ok(w),
            w => Err(self.format(
                no,
                format!("a PTX point line holds x y z intensity [r g b], got {w} values"),
            )),
        }
    }

    /// Parses point lines `first_index..` of the wanted scan in parallel into `out`.
    fn parse_points(
        &self,
        lines: &[&[u8]],
        first_no: usize,
        first_index: usize,
        out: &mut PtxScan,
    ) -> Result<()> {
        let width = out.header.width;
        let n = lines.len();
        let xyz = &mut out.xyz[3 * first_index..3 * (first_index + n)];
        let inten = &mut out.intensity[first_index..first_index + n];
        let mut rgb_empty: Vec<u8> = Vec::new();
        let rgb: &mut [u8] = if width == 7 {
            &mut out.rgb[3 * first_index..3 * (first_index + n)]
        } else {
            &mut rgb_empty
        };
        let rgb_step = if width == 7 { 3 * TASK_LINES } else { 0 };
        let mut rgb_chunks: Vec<&mut [u8]> = if width == 7 {
            rgb.chunks_mut(rgb_step).collect()
        } else {
            (0..n.div_ceil(TASK_LINES)).map(|_| &mut [][..]).collect()
        };
        let bad = lines
            .par_chunks(TASK_LINES)
            .zip(xyz.par_chunks_mut(3 * TASK_LINES))
            .zip(inten.par_chunks_mut(TASK_LINES))
            .zip(rgb_chunks.par_iter_mut())
            .enumerate()
            .filter_map(|(t, (((ls, xyz), inten), rgb))| {
                let mut vals = [0.0; 7];
                for (j, text) in ls.iter().enumerate() {
                    match parse_numbers(text, &mut vals) {
                        Some(w) if w == width => {}
                        other => return Some((t * TASK_LINES + j, other)),
                    }
                    xyz[3 * j..3 * j + 3].copy_from_slice(&vals[..3]);
                    inten[j] = vals[3] as f32;
                    if width == 7 {
                        for c in 0..3 {
                            rgb[3 * j + c] = vals[4 + c].clamp(0.0, 255.0) as u8;
                        }
                    }
                }
                None
            })
            .min_by_key(|(j, _)| *j);
        match bad {
            None => Ok(()),
            Some((j, got)) => {
                let text =
                    String::from_utf8_lossy(&lines[j][..lines[j].len().min(60)]).into_owned();
                if is_blank(lines[j]) {
                    return Err(self.blank_in_points(first_no + j));
                }
                let reason = match got {
                    Some(w) => format!(
                        "a PTX point line of {w} values where the scan's lines hold {width}: \
                         {text:?}"
                    ),
                    None => format!("a PTX point line is not {width} numbers: {text:?}"),
                };
                Err(self.format(first_no + j, reason))
            }
        }
    }
}

fn unreachable_state<T>() -> Result<T> {
    Err(Error::Degenerate { arg: "path", reason: "PTX reader state lost its header".into() })
}

/// The lines of `buf` (without their `\n` or `\r\n`).
fn split_lines(buf: &[u8]) -> Vec<&[u8]> {
    let mut out = Vec::with_capacity(buf.len() / 32 + 1);
    let mut start = 0;
    for i in memchr::memchr_iter(b'\n', buf) {
        out.push(strip_cr(&buf[start..i]));
        start = i + 1;
    }
    if start < buf.len() {
        out.push(strip_cr(&buf[start..]));
    }
    out
}

fn strip_cr(line: &[u8]) -> &[u8] {
    line.strip_suffix(b"\r").unwrap_or(line)
}

fn is_blank(line: &[u8]) -> bool {
    line.iter().all(|b| b.is_ascii_whitespace())
}

fn count_numbers(line: &[u8]) -> usize {
    line.split(|b| b.is_ascii_whitespace()).filter(|t| !t.is_empty()).count()
}

/// Parses up to 7 whitespace-separated numbers into `vals`; their count, or `None` for a token
/// that is not a number or more than 7 of them.
fn parse_numbers(line: &[u8], vals: &mut [f64; 7]) -> Option<usize> {
    let mut n = 0;
    for tok in line.split(|b| *b == b' ' || *b == b'\t').filter(|t| !t.is_empty()) {
        if n == 7 {
            return None;
        }
        vals[n] = match parse_decimal(tok) {
            Some(v) => v,
            None => std::str::from_utf8(tok).ok()?.parse::<f64>().ok()?,
        };
        n += 1;
    }
    Some(n)
}

/// A plain decimal (`-12.3456`: a sign, at most 15 digits, one point, no exponent) parsed
/// exactly: its digits make an integer `m < 10^15 < 2^53` and its `k` decimals a power
/// `10^k <= 10^15`, both exact in f64, and IEEE division rounds `m / 10^k` correctly, so the
/// result is the same f64 as `str::parse` gives. Anything else is `None` (parsed by the
/// standard library instead).
fn parse_decimal(tok: &[u8]) -> Option<f64> {
    const POW10: [f64; 16] =
        [1.0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15];
    let (neg, digits) = match tok.first()? {
        b'-' => (true, &tok[1..]),
        b'+' => (false, &tok[1..]),
        _ => (false, tok),
    };
    let mut m: u64 = 0;
    let mut count = 0usize;
    let mut decimals: Option<usize> = None;
    for &b in digits {
        match b {
            b'0'..=b'9' => {
                m = m * 10 + u64::from(b - b'0');
                count += 1;
                if count > 15 {
                    return None;
                }
                if let Some(d) = decimals.as_mut() {
                    *d += 1;
                }
            }
            b'.' if decimals.is_none() => decimals = Some(0),
            _ => return None,
        }
    }
    if count == 0 {
        return None;
    }
    let v = m as f64 / POW10[decimals.unwrap_or(0)];
    Some(if neg { -v } else { v })
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEAD: &str = "2\n2\n1 2 3\n1 0 0\n0 1 0\n0 0 1\n0 -1 0 0\n1 0 0 0\n0 0 1 0\n10 20 30 1\n";

    fn write(name: &str, text: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("rangefuse_ptx_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    fn points(k: usize) -> String {
        (0..4).map(|i| format!("{k} {i} 1.5 0.{i}\n")).collect()
    }

    #[test]
    fn reads_every_scan_and_its_matrix() {
        let text = format!("{HEAD}{}{HEAD}{}\n\n", points(1), points(2));
        let p = write("two.ptx", &text);
        let hs = ptx_headers(&p).unwrap();
        assert_eq!(hs.len(), 2);
        assert_eq!(hs[1].first_line, 15);
        assert_eq!(hs[0].width, 4);
        assert_eq!(hs[0].scanner_position, [1.0, 2.0, 3.0]);
        // p_reg = p @ M[:3, :3] + M[3, :3]: rotation transposed, translation the last line.
        assert_eq!(hs[0].t_registered_scanner[0], [0.0, 1.0, 0.0, 10.0]);
        assert_eq!(hs[0].t_registered_scanner[1], [-1.0, 0.0, 0.0, 20.0]);
        for threads in [Some(1), Some(2)] {
            let (s, _) = read_ptx(&p, 1, threads).unwrap();
            assert_eq!(&s.xyz[..6], &[2.0, 0.0, 1.5, 2.0, 1.0, 1.5]);
            assert_eq!(s.intensity[3], 0.3);
        }
        assert!(matches!(read_ptx(&p, 2, None), Err(Error::IndexOutOfRange { index: 2, .. })));
    }

    #[test]
    fn colour_and_crlf() {
        let text = format!("{HEAD}{}", "1 1 1 0.5 10 20 300\n".repeat(4)).replace('\n', "\r\n");
        let (s, _) = read_ptx(&write("rgb.ptx", &text), 0, None).unwrap();
        assert_eq!(s.header.width, 7);
        assert_eq!(&s.rgb[..3], &[10, 20, 255]);
    }

    fn err(text: &str) -> String {
        read_ptx(&write("bad.ptx", text), 0, None).unwrap_err().to_string()
    }

    #[test]
    fn lines_beyond_or_short_of_the_counts_name_the_line() {
        let extra = format!("{HEAD}{}9 9 9 0.5\n", points(1));
        assert!(err(&extra).contains("bad.ptx:15: a point line beyond scan 0"), "{}", err(&extra));
        let short = format!("{HEAD}{}", &points(1)[..24]); // 2 of the 4 point lines
        let e = err(&short);
        assert!(e.contains(":12: truncated PTX: scan 0") && e.contains("after 2"), "{e}");
        let e = err(&format!("{HEAD}1 1 1 0.5\n\n1 1 1 0.5\n1 1 1 0.5\n"));
        assert!(e.contains(":12: a blank line"), "{e}");
        let e = err(&format!("{HEAD}1 1 1 0.5\n1 1 x 0.5\n1 1 1 0.5\n1 1 1 0.5\n"));
        assert!(e.contains(":12: a PTX point line is not 4 numbers"), "{e}");
        let e = err(&format!("{HEAD}1 1 1 0.5\n1 1 1 0.5 1 1 1\n1 1 1 0.5\n1 1 1 0.5\n"));
        assert!(e.contains(":12: a PTX point line of 7 values"), "{e}");
        let e = err("2\n2\n1 2 3\n");
        assert!(e.contains("ends inside the header of scan 0 (line 1) after 3"), "{e}");
        assert!(err("x\n").contains(":1: a PTX scan starts with its number of columns"));
        let huge = HEAD.replacen("2\n2\n", "100000\n100000\n", 1);
        assert!(err(&huge).contains("bad.ptx:1: the header's 100000 columns"), "{}", err(&huge));
        let e = err(&HEAD.replace("10 20 30 1", "10 20 30 2"));
        assert!(e.contains(":10: the PTX matrix's last column"), "{e}");
        assert!(err("").contains("no PTX scan"));
    }

    #[test]
    fn the_fast_decimals_are_the_standard_parse() {
        for t in ["0", "-0", "1.5", "-12.3456", "0.1", "123456789.012345", "+3.25", "7.", ".5"] {
            let want: f64 = t.parse().unwrap();
            assert_eq!(parse_decimal(t.as_bytes()).map(f64::to_bits), Some(want.to_bits()), "{t}");
        }
        for t in ["1e3", "1234567890.1234567", "nan", "-", ".", "1.2.3", "inf"] {
            assert_eq!(parse_decimal(t.as_bytes()), None, "{t}");
        }
        let mut vals = [0.0; 7];
        assert_eq!(parse_numbers(b"1e-3 2.5 -0.125 4", &mut vals), Some(4));
        assert_eq!(&vals[..4], &[1e-3, 2.5, -0.125, 4.0]);
    }

    #[test]
    fn blocks_split_anywhere_give_the_same_points() {
        // More lines than one parallel task, so that chunk boundaries are crossed.
        let n = 3 * TASK_LINES + 17;
        let mut text =
            format!("{n}\n1\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n");
        for i in 0..n {
            text.push_str(&format!("{i} {}.5 -1e-3 0.25\n", i % 7));
        }
        let (s, _) = read_ptx(&write("long.ptx", &text), 0, Some(2)).unwrap();
        assert_eq!(s.xyz.len(), 3 * n);
        for i in [0, TASK_LINES - 1, TASK_LINES, n - 1] {
            assert_eq!(s.xyz[3 * i], i as f64);
            assert_eq!(s.xyz[3 * i + 1], (i % 7) as f64 + 0.5);
        }
    }
}
