//! Readers for recordings: the CSV of docs/reference.md §3 and WAV with a channel map,
//! into [`Recording`].
//!
//! * **CSV**: one header row (`time_s`, `accel_m_s2` or `accel_<ch>_m_s2`…,
//!   `angle_rad`, `tacho_v`, `torque_nm`; other columns are ignored), then one row
//!   per sample. The parser works on the raw bytes without allocating per cell. A
//!   regular file is memory-mapped and parsed in place: cut into pieces of whole lines,
//!   whose lines are counted first so that one thread per core parses each piece
//!   straight into its place in columns allocated once (`parse_body_whole`). A pipe or
//!   another file that cannot be mapped is read in a stream of 1 MiB chunks of whole
//!   lines, parsed by one thread per core and collected in file order (bounded channels;
//!   `parse_body`). Both read the same values and name the same first bad cell. Numbers
//!   are decimal (`-1.25e-3`), converted correctly rounded by `fast-float2`
//!   ([`parse_number`]).
//! * Errors name the file, the line (1-based, the header is line 1) and the column.
//!   NaN and infinite cells are errors; the time column must be uniform (within a
//!   quarter of a sample period) unless `--fs` overrides it.
//! * **WAV** ([`parse_wav`]): float or integer PCM; integer samples are scaled to ±1 full
//!   scale. The channel map names each WAV channel: `accel` or `accel_<ch>`,
//!   `angle` (float WAV only: radians), `tacho`, `torque`, or `-` to skip; it is given
//!   with `--channels` or read from the file's own `cych` chunk (written by `simulate`).
//! * Every reader is bounded by the bytes present, never by a header's claim. Data values
//!   must be finite and at most [`MAX_ABS_VALUE`] in magnitude; the sample rate (derived
//!   from `time_s`, read from the WAV header or given with `--fs`) must be 1 Hz to 10 MHz,
//!   as for the daemon's ingest.

use std::io::Read;
use std::path::{Path, PathBuf};

use super::layout::{ColumnRole, CsvLayout, detect_decimal, detect_delimiter};
use super::recording::{AccelChannel, Recording};
use crate::error::{Classify, ExitCode};

/// A recording that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("{path}: cannot read: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: line {line}: {message}")]
    Line {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: line {line}, column {column} (`{name}`): {message}")]
    Cell {
        path: PathBuf,
        line: usize,
        column: usize,
        name: String,
        message: String,
    },
    #[error("{path}: {message}")]
    Format { path: PathBuf, message: String },
    /// A command-line value the reader was given (`--fs`).
    #[error("{flag}{}: {message}", if value.is_empty() { String::new() } else { format!(" {value}") })]
    Flag {
        flag: &'static str,
        value: String,
        message: String,
    },
}

impl Classify for ReadError {
    fn exit_code(&self) -> ExitCode {
        match self {
            // A recording that cannot be read is bad input like one whose contents are bad.
            ReadError::Flag { .. } => ExitCode::Usage,
            _ => ExitCode::DataErr,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Role {
    Time,
    Accel(usize),
    Angle,
    Tacho,
    Torque,
    Ignore,
}

/// Parses a decimal number (surrounding blanks allowed); `None` when it is not one.
/// NaN and infinities parse (as themselves) so that the caller can name them.
///
/// The conversion is `fast-float2`'s (the Eisel–Lemire algorithm with a big-integer
/// fallback): correctly rounded for every input, mantissas of any length included.
#[inline]
pub fn parse_number(cell: &[u8]) -> Option<f64> {
    fast_float2::parse::<f64, _>(trim(cell)).ok()
}

fn trim(mut s: &[u8]) -> &[u8] {
    while let [b' ' | b'\t' | b'\r', rest @ ..] = s {
        s = rest;
    }
    while let [rest @ .., b' ' | b'\t' | b'\r'] = s {
        s = rest;
    }
    s
}

/// A parse failure inside a chunk: the line (0-based within the chunk), column, message.
struct ChunkError {
    line: usize,
    column: usize,
    message: String,
}

/// A cell with a decimal comma, as the parser reads it (the comma made a point).
fn with_point(cell: &[u8], buf: &mut Vec<u8>) {
    buf.clear();
    buf.extend(cell.iter().map(|&b| if b == b',' { b'.' } else { b }));
}

/// The delimiter and decimal mark of a file's rows.
#[derive(Debug, Clone, Copy)]
struct Marks {
    delimiter: u8,
    decimal: u8,
}

/// The rows of one chunk: one vector per kept column (empty for the others), and the
/// number of lines the chunk held (blank ones too), to number the lines of the next.
struct ParsedChunk {
    cols: Vec<Vec<f64>>,
    lines: usize,
}

/// Lines in `data` as the parser numbers them: one per line end, and the last line when
/// it has none.
fn count_lines(data: &[u8]) -> usize {
    memchr::memchr_iter(b'\n', data).count() + usize::from(data.last().is_some_and(|&b| b != b'\n'))
}

/// Parses the rows in `data` (whole lines) into one vector per column.
/// `bounded[c]`: column `c` holds data, whose magnitude must not exceed [`MAX_ABS_VALUE`],
/// and is kept; the other columns are checked to be finite numbers and dropped.
fn parse_chunk(data: &[u8], bounded: &[bool], marks: Marks) -> Result<ParsedChunk, ChunkError> {
    parse_chunk_with(data, bounded, marks, marks.decimal == b'.')
}

/// [`parse_chunk`], with the fast path for rows of plain numbers (`fast`, needs the
/// decimal point) or without (the general path alone: the tests compare the two).
fn parse_chunk_with(
    data: &[u8],
    bounded: &[bool],
    marks: Marks,
    fast: bool,
) -> Result<ParsedChunk, ChunkError> {
    // A row per line at most: the columns are sized once, from a count of the line ends.
    let lines = count_lines(data);
    let mut cols: Vec<Vec<f64>> = bounded
        .iter()
        .map(|&keep| if keep { vec![0.0; lines] } else { Vec::new() })
        .collect();
    let mut out: Vec<&mut [f64]> = cols.iter_mut().map(Vec::as_mut_slice).collect();
    let (rows, lines) = parse_rows(data, bounded, marks, fast, &mut out)?;
    for c in &mut cols {
        c.truncate(rows);
    }
    Ok(ParsedChunk { cols, lines })
}

/// The parser's kernel: the rows in `data` (whole lines) into `out[c][row]` for every
/// kept column `c` (`bounded[c]`; `out[c]` holds a value for every line of `data`, and is
/// empty for the other columns, which are checked and dropped). Returns the rows read and
/// the lines seen (blank ones too); rows of plain numbers take the fast path (`fast`).
fn parse_rows(
    data: &[u8],
    bounded: &[bool],
    marks: Marks,
    fast: bool,
    out: &mut [&mut [f64]],
) -> Result<(usize, usize), ChunkError> {
    let mut buf = Vec::new();
    let ncols = bounded.len();
    let mut rows = 0;
    let mut pos = 0;
    let mut line_no = 0;
    // Rows of plain numbers (a file as cyclomon and most tools write it) take the fast
    // path; every other row, and every row with a decimal comma, the general one below,
    // which reads the same rows to the same values and names what is wrong.
    let mut row = vec![0.0; ncols];
    while pos < data.len() {
        if fast && let Some(next) = fast_row(data, pos, bounded, marks.delimiter, &mut row) {
            for ((col, &keep), &v) in out.iter_mut().zip(bounded).zip(&row) {
                if keep {
                    col[rows] = v;
                }
            }
            rows += 1;
            line_no += 1;
            pos = next;
            continue;
        }
        let end = memchr::memchr(b'\n', &data[pos..]).map_or(data.len(), |e| pos + e);
        let line = &data[pos..end];
        let err = |column: usize, message: String| ChunkError {
            line: line_no,
            column,
            message,
        };
        if !trim(line).is_empty() {
            let mut c = 0;
            for cell in line.split(|&b| b == marks.delimiter) {
                if c >= ncols {
                    return Err(err(
                        c + 1,
                        format!("more cells than the {ncols} columns of the header"),
                    ));
                }
                let number = if marks.decimal == b',' {
                    with_point(cell, &mut buf);
                    parse_number(&buf)
                } else {
                    parse_number(cell)
                };
                match number {
                    Some(v) if v.is_finite() && !(bounded[c] && v.abs() > MAX_ABS_VALUE) => {
                        if bounded[c] {
                            out[c][rows] = v;
                        }
                    }
                    Some(v) if v.is_finite() => {
                        return Err(err(
                            c + 1,
                            format!(
                                "{v:e} is larger than ±{MAX_ABS_VALUE:e}, the largest value accepted"
                            ),
                        ));
                    }
                    Some(v) => {
                        return Err(err(c + 1, format!("{v} is not a finite number")));
                    }
                    None => {
                        return Err(err(
                            c + 1,
                            format!("`{}` is not a number", String::from_utf8_lossy(trim(cell))),
                        ));
                    }
                }
                c += 1;
            }
            if c < ncols {
                return Err(err(
                    c + 1,
                    format!("missing cell: the row has {c} of {ncols} cells"),
                ));
            }
            rows += 1;
        }
        line_no += 1;
        pos = end + 1;
    }
    Ok((rows, line_no))
}

/// The fast path of one row from `data[pos..]`: every cell a number that the delimiter
/// (the last one the line end, `\r\n` too, or the end of the data) follows directly, finite
/// and, in a `bounded` column, within [`MAX_ABS_VALUE`]. Fills `row` and returns where the
/// next row starts; `None` for anything else (blanks, an empty cell, too few or too many
/// cells, a bad or out-of-range value), which the general path then reads or names.
///
/// The same values as the general path: `fast_float2::parse` of a cell is its
/// `parse_partial` when the number ends where the cell does, and no delimiter (`,` `;`
/// `|` tab) or line end can continue a number.
#[inline]
fn fast_row(
    data: &[u8],
    pos: usize,
    bounded: &[bool],
    delimiter: u8,
    row: &mut [f64],
) -> Option<usize> {
    let mut p = pos;
    let last = bounded.len().checked_sub(1)?;
    for (c, (&keep, slot)) in bounded.iter().zip(row.iter_mut()).enumerate() {
        let (v, n) = fast_float2::parse_partial::<f64, _>(data.get(p..)?).ok()?;
        if !v.is_finite() || (keep && v.abs() > MAX_ABS_VALUE) {
            return None;
        }
        *slot = v;
        p += n;
        match data.get(p) {
            Some(&b) if c < last && b == delimiter => p += 1,
            None if c == last => return Some(p),
            Some(b'\n') if c == last => return Some(p + 1),
            Some(b'\r') if c == last && data.get(p + 1) == Some(&b'\n') => return Some(p + 2),
            _ => return None,
        }
    }
    None
}

/// Bytes of body the reader hands to a parser at a time (cut at the last line end).
const CHUNK_BYTES: usize = 1 << 20;

/// Chunks in flight between the reader and the parsers, and between the parsers and the
/// collector: what the streaming parse holds in memory beyond the columns.
const CHUNKS_IN_FLIGHT: usize = 4;

/// A chunk of whole lines, numbered from 0 in file order.
type Chunk = (usize, Vec<u8>);

/// Reads `src` in chunks of whole lines (the last may lack its line end); `None` at the end.
struct ChunkReader<R> {
    src: R,
    carry: Vec<u8>,
    next: usize,
    done: bool,
}

impl<R: std::io::Read> ChunkReader<R> {
    fn new(src: R) -> Self {
        Self {
            src,
            carry: Vec::new(),
            next: 0,
            done: false,
        }
    }

    /// The next chunk, in `buf` (a recycled buffer, cleared here).
    fn next_chunk(&mut self, mut buf: Vec<u8>) -> std::io::Result<Option<Chunk>> {
        if self.done {
            return Ok(None);
        }
        buf.clear();
        buf.append(&mut self.carry);
        // `read_to_end` on a `take` fills the buffer without zeroing it first.
        let n = (&mut self.src)
            .take(CHUNK_BYTES as u64)
            .read_to_end(&mut buf)?;
        if n < CHUNK_BYTES {
            self.done = true;
        }
        if !self.done {
            // Keep the partial last line for the next chunk.
            match memchr::memrchr(b'\n', &buf) {
                Some(i) => self.carry.extend_from_slice(&buf[i + 1..]),
                None => {
                    // A line longer than a chunk: read on until its end.
                    self.carry = std::mem::take(&mut buf);
                    return self.next_chunk(Vec::new());
                }
            }
            let keep = buf.len() - self.carry.len();
            buf.truncate(keep);
        }
        if buf.is_empty() && self.done {
            return Ok(None);
        }
        let i = self.next;
        self.next += 1;
        Ok(Some((i, buf)))
    }
}

/// Why the streaming parse stopped.
enum BodyError {
    Io(std::io::Error),
    /// A bad cell: the line (0-based from the first body line), column, message.
    Cell(ChunkError),
}

/// Parses the body rows from `src`: a reader thread cuts it into chunks of whole lines,
/// parser threads (as many as there are cores) turn chunks into columns, and this thread
/// appends them in file order; the channels between them are bounded, and the read
/// buffers go back to the reader. `size_hint` (bytes) sizes the columns once.
fn parse_body<R: std::io::Read + Send>(
    src: R,
    size_hint: usize,
    bounded: &[bool],
    marks: Marks,
) -> Result<Vec<Vec<f64>>, BodyError> {
    use std::sync::mpsc::sync_channel;
    use std::sync::{Arc, Mutex};
    let ncols = bounded.len();
    let mut reader = ChunkReader::new(src);
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); ncols];
    let mut lines = 0usize;
    let append = |part: ParsedChunk, cols: &mut Vec<Vec<f64>>, lines: &mut usize| {
        for (c, mut v) in cols.iter_mut().zip(part.cols) {
            if c.is_empty() && c.capacity() < v.len() {
                *c = v;
            } else {
                c.append(&mut v);
            }
        }
        *lines += part.lines;
    };
    let first = reader.next_chunk(Vec::new()).map_err(BodyError::Io)?;
    let Some((_, first)) = first else {
        return Ok(cols);
    };
    let first_part = parse_chunk(&first, bounded, marks).map_err(BodyError::Cell)?;
    if reader.done {
        // A small file: one chunk, no thread to start.
        append(first_part, &mut cols, &mut lines);
        return Ok(cols);
    }
    // Size the columns from the first chunk's rows per byte (at most the bytes present allow).
    let rows = first_part
        .cols
        .iter()
        .map(Vec::len)
        .max()
        .unwrap_or(0)
        .max(1);
    let estimate =
        (size_hint as f64 / first.len().max(1) as f64 * rows as f64 * 1.01) as usize + 16;
    let cap = estimate.min(size_hint / (2 * ncols).max(1) + 16);
    for (c, &keep) in cols.iter_mut().zip(bounded) {
        if keep {
            c.reserve_exact(cap);
        }
    }
    append(first_part, &mut cols, &mut lines);
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get().min(8));
    let (chunk_tx, chunk_rx) = sync_channel::<Chunk>(CHUNKS_IN_FLIGHT);
    let (part_tx, part_rx) =
        sync_channel::<(usize, Result<ParsedChunk, ChunkError>)>(CHUNKS_IN_FLIGHT);
    let (recycle_tx, recycle_rx) = sync_channel::<Vec<u8>>(CHUNKS_IN_FLIGHT + workers + 1);
    let _ = recycle_tx.send(first);
    let chunk_rx = Arc::new(Mutex::new(chunk_rx));
    std::thread::scope(|s| {
        let read = s.spawn(move || -> std::io::Result<usize> {
            loop {
                let buf: Vec<u8> = recycle_rx.try_recv().unwrap_or_default();
                match reader.next_chunk(buf)? {
                    // A closed channel: the collector stopped at an error.
                    Some(chunk) => {
                        if chunk_tx.send(chunk).is_err() {
                            return Ok(reader.next);
                        }
                    }
                    None => return Ok(reader.next),
                }
            }
        });
        for _ in 0..workers {
            let (chunk_rx, part_tx, recycle_tx) =
                (Arc::clone(&chunk_rx), part_tx.clone(), recycle_tx.clone());
            s.spawn(move || {
                loop {
                    // The lock is held only to take the next chunk.
                    let next = chunk_rx.lock().map(|rx| rx.recv());
                    let Ok(Ok((i, buf))) = next else { return };
                    let part = parse_chunk(&buf, bounded, marks);
                    let _ = recycle_tx.try_send(buf);
                    if part_tx.send((i, part)).is_err() {
                        return;
                    }
                }
            });
        }
        drop(part_tx);
        drop(recycle_tx);
        // The parsers hold the only handles on the chunks' receiver: when they stop at
        // an error, the reader's next send fails and it ends (it waited for ever on a
        // full channel while this handle lived: the collector's join never returned).
        drop(chunk_rx);
        // Collect in file order; chunks that come early wait here (at most those in flight).
        let mut waiting = std::collections::BTreeMap::new();
        let mut want = 1usize;
        let mut failed = None;
        for (i, part) in part_rx.iter() {
            waiting.insert(i, part);
            while let Some(part) = waiting.remove(&want) {
                match part {
                    Ok(p) => append(p, &mut cols, &mut lines),
                    Err(mut e) => {
                        e.line += lines;
                        failed = Some(BodyError::Cell(e));
                        break;
                    }
                }
                want += 1;
            }
            if failed.is_some() {
                break;
            }
        }
        // Dropping the receiver ends the parsers, whose end ends the reader.
        drop(part_rx);
        let read = read
            .join()
            .unwrap_or_else(|_| Err(std::io::Error::other("the CSV reader thread failed")));
        match (failed, read) {
            (Some(e), _) => Err(e),
            (None, Err(e)) => Err(BodyError::Io(e)),
            (None, Ok(chunks)) if chunks == want => Ok(cols),
            (None, Ok(_)) => Err(BodyError::Io(std::io::Error::other(
                "a CSV parser thread failed",
            ))),
        }
    })
}

/// Bytes of a piece of a whole body ([`parse_body_whole`]) at least: below twice this a
/// body is parsed on the calling thread alone.
const PIECE_MIN_BYTES: usize = 256 << 10;

/// Runs `job(i)` for `i` in `0..n` on `workers` threads (this one among them), each
/// taking the next `i` as it gets free; the results in the order of `i`.
fn in_parallel<T: Send>(n: usize, workers: usize, job: &(dyn Fn(usize) -> T + Sync)) -> Vec<T> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let next = AtomicUsize::new(0);
    let work = || {
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= n {
                return done;
            }
            done.push((i, job(i)));
        }
    };
    let mut all: Vec<(usize, T)> = std::thread::scope(|s| {
        let others: Vec<_> = (1..workers.min(n)).map(|_| s.spawn(work)).collect();
        let mut all = work();
        for h in others {
            // A job that panicked is a bug; its panic goes on here.
            all.extend(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
        }
        all
    });
    all.sort_unstable_by_key(|(i, _)| *i);
    all.into_iter().map(|(_, t)| t).collect()
}

/// Parses a body that is in memory as a whole (a memory-mapped file, or bytes): cut into
/// pieces of whole lines, the lines of every piece counted (in parallel), which gives
/// each piece its place in the columns; then every piece parsed straight into its place
/// in the final columns (in parallel, one thread per core), which are allocated once.
/// Blank lines make a piece hold fewer rows than lines: its rows then move down once.
/// The first bad cell in file order is the one named, as in the stream.
fn parse_body_whole(
    body: &[u8],
    bounded: &[bool],
    marks: Marks,
) -> Result<Vec<Vec<f64>>, ChunkError> {
    let fast = marks.decimal == b'.';
    let workers = std::thread::available_parallelism().map_or(1, |n| n.get().min(8));
    // Pieces of about an eighth of a worker's share (so that the workers end together),
    // cut at the next line end.
    let piece = (body.len() / (8 * workers)).clamp(PIECE_MIN_BYTES, CHUNK_BYTES);
    let mut pieces = Vec::new();
    let mut start = 0;
    while start < body.len() {
        let mut end = (start + piece).min(body.len());
        if body.len() - end < PIECE_MIN_BYTES / 2 {
            end = body.len();
        }
        if end < body.len() {
            end = memchr::memchr(b'\n', &body[end..]).map_or(body.len(), |i| end + i + 1);
        }
        pieces.push(&body[start..end]);
        start = end;
    }
    let lines: Vec<usize> = if pieces.len() > 1 {
        in_parallel(pieces.len(), workers, &|i| count_lines(pieces[i]))
    } else {
        pieces.iter().map(|p| count_lines(p)).collect()
    };
    let total: usize = lines.iter().sum();
    let mut cols: Vec<Vec<f64>> = bounded
        .iter()
        .map(|&keep| if keep { vec![0.0; total] } else { Vec::new() })
        .collect();
    // Every piece's place in every kept column: disjoint slices, one lock per piece.
    let mut places: Vec<Vec<&mut [f64]>> = (0..pieces.len()).map(|_| Vec::new()).collect();
    for col in &mut cols {
        let mut rest: &mut [f64] = col.as_mut_slice();
        for (place, &n) in places.iter_mut().zip(&lines) {
            let k = n.min(rest.len());
            let (mine, after) = std::mem::take(&mut rest).split_at_mut(k);
            place.push(mine);
            rest = after;
        }
    }
    let places: Vec<std::sync::Mutex<Vec<&mut [f64]>>> =
        places.into_iter().map(std::sync::Mutex::new).collect();
    let parse = |i: usize| {
        let mut out = places[i].lock().unwrap_or_else(|p| p.into_inner());
        parse_rows(pieces[i], bounded, marks, fast, &mut out).map(|(rows, _)| rows)
    };
    let rows: Vec<Result<usize, ChunkError>> = if pieces.len() > 1 {
        in_parallel(pieces.len(), workers, &parse)
    } else {
        (0..pieces.len()).map(parse).collect()
    };
    drop(places);
    // In file order: the first error, else the rows moved down over the blank lines.
    let (mut line0, mut row0) = (0, 0);
    for (r, &n) in rows.into_iter().zip(&lines) {
        let r = r.map_err(|mut e| {
            e.line += line0;
            e
        })?;
        if row0 < line0 {
            for col in cols.iter_mut().filter(|c| !c.is_empty()) {
                col.copy_within(line0..line0 + r, row0);
            }
        }
        line0 += n;
        row0 += r;
    }
    for col in &mut cols {
        col.truncate(row0);
    }
    Ok(cols)
}

/// Reads a CSV recording. `fs` overrides the sample rate (then `time_s` may be absent).
pub fn read_csv(path: &Path, fs: Option<f64>) -> Result<Recording, ReadError> {
    read_csv_with(path, fs, &CsvLayout::default())
}

/// Reads a CSV recording of the given layout (delimiter, decimal mark, column map).
pub fn read_csv_with(
    path: &Path,
    fs: Option<f64>,
    layout: &CsvLayout,
) -> Result<Recording, ReadError> {
    layout.check().map_err(|message| ReadError::Flag {
        flag: "--column",
        value: String::new(),
        message,
    })?;
    let io = |source| ReadError::Io {
        path: path.to_owned(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(io)?;
    let meta = file.metadata().ok();
    let size = meta.as_ref().map_or(0, |m| m.len() as usize);
    // A regular file is mapped and parsed in place (no read copy, no reader thread);
    // a pipe, a device or a file that cannot be mapped is read in a stream.
    if meta.is_some_and(|m| m.is_file()) && size > 0 {
        // SAFETY: the map is read only and lives until the parse returns. As with any
        // reader of a memory map, a file truncated by another process while it is read
        // ends this one with SIGBUS (docs/operations.md); a file written meanwhile may be
        // read half old, half new, as a read(2) in chunks could be.
        if let Ok(map) = unsafe { memmap2::MmapOptions::new().populate().map(&file) } {
            return parse_csv_stream(&map, None::<std::fs::File>, size, path, fs, layout);
        }
    }
    // The head: enough for the header and the first row (their marks are detected there).
    let mut head = Vec::new();
    let mut limit = 64 << 10;
    loop {
        (&mut file)
            .take((limit - head.len()) as u64)
            .read_to_end(&mut head)
            .map_err(io)?;
        let rows = memchr::memchr_iter(b'\n', &head).take(2).count();
        if rows == 2 || head.len() < limit {
            break;
        }
        limit *= 2;
    }
    parse_csv_stream(&head, Some(file), size, path, fs, layout)
}

/// Parses CSV bytes (see [`read_csv`]); `path` only names the source in errors.
pub fn parse_csv(data: &[u8], path: &Path, fs: Option<f64>) -> Result<Recording, ReadError> {
    parse_csv_with(data, path, fs, &CsvLayout::default())
}

/// The role a header name has under `layout`: a mapped name takes its role; a default
/// name (`time_s`, `accel_<ch>_m_s2`, …) takes its own unless the map gives that role
/// to another column.
fn role_of(name: &str, layout: &CsvLayout) -> Option<ColumnRole> {
    if let Some(m) = layout.columns.iter().find(|m| m.name == name) {
        return Some(m.role.clone());
    }
    let role = default_role(name)?;
    layout.map_of(&role).is_none().then_some(role)
}

/// The role of a column, variable or channel by cyclomon's own name (`time_s`,
/// `angle_rad`, `tacho_v`, `torque_nm`, `accel_m_s2`, `accel_<ch>_m_s2`), the names
/// `simulate` writes in every format.
pub(crate) fn default_role(name: &str) -> Option<ColumnRole> {
    Some(match name {
        "time_s" => ColumnRole::Time,
        "angle_rad" => ColumnRole::Angle,
        "tacho_v" => ColumnRole::Tacho,
        "torque_nm" => ColumnRole::Torque,
        "accel_m_s2" => ColumnRole::Accel(String::new()),
        n if n.starts_with("accel_") && n.ends_with("_m_s2") && n.len() > 11 => {
            ColumnRole::Accel(n[6..n.len() - 5].to_owned())
        }
        _ => return None,
    })
}

/// A header cell: trimmed, without surrounding double quotes.
fn header_name(cell: &str) -> String {
    let t = cell.trim();
    t.strip_prefix('"')
        .and_then(|t| t.strip_suffix('"'))
        .unwrap_or(t)
        .to_owned()
}

/// Parses CSV bytes of the given layout (see [`read_csv_with`]).
pub fn parse_csv_with(
    data: &[u8],
    path: &Path,
    fs: Option<f64>,
    layout: &CsvLayout,
) -> Result<Recording, ReadError> {
    parse_csv_stream(data, None::<std::io::Empty>, data.len(), path, fs, layout)
}

/// Parses a CSV whose first bytes are `data` (the header and, for the detection of the
/// decimal mark, the first row) and whose other bytes come from `rest`; `size` is the
/// whole file's length (it sizes the columns). Without `rest`, `data` is the whole
/// file, parsed in place ([`parse_body_whole`]).
fn parse_csv_stream<R: std::io::Read + Send>(
    data: &[u8],
    rest: Option<R>,
    size: usize,
    path: &Path,
    fs: Option<f64>,
    layout: &CsvLayout,
) -> Result<Recording, ReadError> {
    let p = || path.to_owned();
    check_fs_flag(fs)?;
    let data = data.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(data);
    let header_end = memchr::memchr(b'\n', data).unwrap_or(data.len());
    let header = std::str::from_utf8(&data[..header_end]).map_err(|_| ReadError::Line {
        path: p(),
        line: 1,
        message: "the header is not UTF-8".into(),
    })?;
    let delimiter = layout
        .delimiter
        .unwrap_or_else(|| detect_delimiter(header.as_bytes()));
    let decimal = layout.decimal.unwrap_or_else(|| {
        let rest = &data[(header_end + 1).min(data.len())..];
        let row_end = memchr::memchr(b'\n', rest).unwrap_or(rest.len());
        detect_decimal(delimiter, &rest[..row_end])
    });
    if delimiter == decimal {
        return Err(ReadError::Flag {
            flag: "--decimal",
            value: (decimal as char).to_string(),
            message: format!(
                "{}: the delimiter is `{}` too; give another --delimiter",
                path.display(),
                delimiter as char
            ),
        });
    }
    let marks = Marks { delimiter, decimal };
    let names: Vec<String> = header.split(delimiter as char).map(header_name).collect();
    for m in &layout.columns {
        if !names.contains(&m.name) {
            return Err(ReadError::Flag {
                flag: "--column",
                value: format!("{}={}", m.role, m.name),
                message: format!(
                    "{} has no column `{}`; its header has: {}",
                    path.display(),
                    m.name,
                    names.join(", ")
                ),
            });
        }
    }
    let mut accel_names = Vec::new();
    let mut roles = Vec::with_capacity(names.len());
    let mut factors = Vec::with_capacity(names.len());
    for name in &names {
        let role = match role_of(name, layout) {
            Some(ColumnRole::Time) => Role::Time,
            Some(ColumnRole::Angle) => Role::Angle,
            Some(ColumnRole::Tacho) => Role::Tacho,
            Some(ColumnRole::Torque) => Role::Torque,
            Some(ColumnRole::Accel(ch)) => {
                accel_names.push(ch);
                Role::Accel(accel_names.len() - 1)
            }
            None => Role::Ignore,
        };
        factors.push(
            layout
                .columns
                .iter()
                .find(|m| &m.name == name)
                .map_or(1.0, |m| layout.factor_for(m)),
        );
        if role != Role::Ignore && roles.contains(&role) {
            return Err(ReadError::Line {
                path: p(),
                line: 1,
                message: format!("column `{name}` appears twice"),
            });
        }
        roles.push(role);
    }
    if accel_names.is_empty() {
        return Err(ReadError::Line {
            path: p(),
            line: 1,
            message: format!(
                "missing column `accel_m_s2` (or `accel_<channel>_m_s2`, or name it with \
                 --column accel=NAME[:UNIT]); the header has: {}",
                names.join(", ")
            ),
        });
    }
    if fs.is_none() && !roles.contains(&Role::Time) {
        return Err(ReadError::Line {
            path: p(),
            line: 1,
            message: "missing column `time_s` (name it with --column time=NAME[:UNIT], or \
                      give the sample rate with --fs)"
                .into(),
        });
    }
    let body_start = (header_end + 1).min(data.len());
    let ncols = names.len();
    let bounded: Vec<bool> = roles.iter().map(|r| *r != Role::Ignore).collect();
    let cols = match rest {
        Some(rest) => {
            let body = std::io::Read::chain(&data[body_start..], rest);
            parse_body(body, size, &bounded, marks)
        }
        None => parse_body_whole(&data[body_start..], &bounded, marks).map_err(BodyError::Cell),
    };
    let mut cols = cols.map_err(|e| match e {
        BodyError::Io(source) => ReadError::Io { path: p(), source },
        BodyError::Cell(e) => ReadError::Cell {
            path: p(),
            line: e.line + 2,
            column: e.column,
            name: names
                .get(e.column.wrapping_sub(1))
                .cloned()
                .unwrap_or_default(),
            message: e.message,
        },
    })?;
    debug_assert_eq!(cols.len(), ncols);
    for (c, &f) in cols.iter_mut().zip(&factors) {
        if f != 1.0 {
            c.iter_mut().for_each(|v| *v *= f);
        }
    }
    // Rows: the length of a kept column (ignored ones are not kept).
    let n = cols
        .iter()
        .zip(&bounded)
        .find(|(_, keep)| **keep)
        .map_or(0, |(c, _)| c.len());
    if n == 0 {
        return Err(ReadError::Format {
            path: p(),
            message: "no data rows after the header".into(),
        });
    }
    let col = |role: Role| roles.iter().position(|r| *r == role);
    let time_name = col(Role::Time).map_or_else(|| "time_s".to_owned(), |i| names[i].clone());
    let time = col(Role::Time).map(|i| std::mem::take(&mut cols[i]));
    let start_s = time.as_ref().map_or(0.0, |t| t[0]);
    let sample_rate_hz = match fs {
        Some(f) => f,
        None => {
            let t = time.as_deref().unwrap_or(&[]);
            let time_col = col(Role::Time).map_or(0, |c| c + 1);
            match uniform_rate(t) {
                Ok(fs) => fs,
                Err(TimeFault::TooShort) => {
                    return Err(ReadError::Format {
                        path: p(),
                        message: "one row only: the sample rate cannot be derived (give --fs)"
                            .into(),
                    });
                }
                Err(TimeFault::NotIncreasing { first, last }) => {
                    return Err(ReadError::Cell {
                        path: p(),
                        line: n + 1,
                        column: time_col,
                        name: time_name.clone(),
                        message: format!("time does not increase ({first} → {last})"),
                    });
                }
                Err(TimeFault::Rate { message }) => {
                    return Err(ReadError::Format {
                        path: p(),
                        message: format!("column {time_col} (`{time_name}`) {message}"),
                    });
                }
                Err(TimeFault::NonUniform { index, message }) => {
                    return Err(ReadError::Cell {
                        path: p(),
                        line: index + 2,
                        column: time_col,
                        name: time_name.clone(),
                        message,
                    });
                }
            }
        }
    };
    let mut accel: Vec<AccelChannel> = accel_names
        .into_iter()
        .map(|name| AccelChannel {
            name,
            values: Vec::new(),
        })
        .collect();
    for (i, role) in roles.iter().enumerate() {
        if let Role::Accel(a) = role {
            accel[*a].values = std::mem::take(&mut cols[i]);
        }
    }
    let mut take = |role: Role| col(role).map(|i| std::mem::take(&mut cols[i]));
    Ok(Recording {
        sample_rate_hz,
        start_s,
        accel,
        angle_rad: take(Role::Angle),
        tacho_v: take(Role::Tacho),
        torque_nm: take(Role::Torque),
    })
}

/// Why a time column gives no sample rate ([`uniform_rate`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum TimeFault {
    /// Fewer than two samples.
    TooShort,
    /// The last time is not after the first.
    NotIncreasing { first: f64, last: f64 },
    /// The rate is outside 1 Hz to 10 MHz; `message` starts with "goes from".
    Rate { message: String },
    /// Sample `index` (0-based) is off the uniform grid by more than a quarter period.
    NonUniform { index: usize, message: String },
}

impl TimeFault {
    /// The fault of a time vector of a file with values rather than rows (MAT, TDMS).
    pub(crate) fn of_values(self) -> String {
        match self {
            Self::TooShort => {
                "one sample only: the sample rate cannot be derived (give --fs)".to_owned()
            }
            Self::NotIncreasing { first, last } => {
                format!("time does not increase ({first} → {last})")
            }
            Self::Rate { message } => message.replace(" rows:", " values:"),
            Self::NonUniform { index, message } => format!("value {}: {message}", index + 1),
        }
    }
}

/// The sample rate of a uniformly sampled time vector [Hz]: (n − 1) / span, every sample
/// within a quarter of a period of the uniform grid from the first (CSV and MAT readers).
pub(crate) fn uniform_rate(t: &[f64]) -> Result<f64, TimeFault> {
    let n = t.len();
    if n < 2 {
        return Err(TimeFault::TooShort);
    }
    let span = t[n - 1] - t[0];
    if span.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Err(TimeFault::NotIncreasing {
            first: t[0],
            last: t[n - 1],
        });
    }
    let fs = (n - 1) as f64 / span;
    if !rate_ok(fs) {
        return Err(TimeFault::Rate {
            message: format!(
                "goes from {} s to {} s in {n} rows: a sample rate of {} Hz; allowed \
                 {MIN_SAMPLE_RATE_HZ} Hz to {MAX_SAMPLE_RATE_HZ} Hz (or give the true rate \
                 with --fs)",
                num(t[0]),
                num(t[n - 1]),
                num(fs)
            ),
        });
    }
    let dt = 1.0 / fs;
    for (i, &ti) in t.iter().enumerate() {
        let expect = t[0] + i as f64 * dt;
        if (ti - expect).abs() > 0.25 * dt {
            return Err(TimeFault::NonUniform {
                index: i,
                message: format!(
                    "non-uniform time: {ti} s where uniform sampling at {fs:.6} Hz puts {expect} s"
                ),
            });
        }
    }
    Ok(fs)
}

/// Reads a WAV recording; `channels` names each WAV channel (see the module docs), or
/// `None` to take the names the file gives itself (its `cych` chunk, see [`parse_wav`]).
pub fn read_wav(path: &Path, channels: Option<&[String]>) -> Result<Recording, ReadError> {
    let data = std::fs::read(path).map_err(|source| ReadError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_wav(&data, path, channels)
}

/// The id of the chunk in which a WAV names its channels: ASCII, the channel map
/// (`accel,angle,torque`), padded with a NUL to an even length ([`crate::io::write`]).
pub const CHANNELS_CHUNK_ID: &[u8; 4] = b"cych";

/// Lowest sample rate a recording may have [Hz] (as the daemon's ingest).
pub const MIN_SAMPLE_RATE_HZ: f64 = crate::service::ingest::MIN_SAMPLE_RATE_HZ;
/// Highest sample rate a recording may have [Hz] (as the daemon's ingest).
pub const MAX_SAMPLE_RATE_HZ: f64 = crate::service::ingest::MAX_SAMPLE_RATE_HZ;

/// Largest magnitude a data value may have. Larger values are no measurement, and their
/// squares overflow the spectra (a sample of 1e308 made every amplitude infinite).
pub const MAX_ABS_VALUE: f64 = 1e12;

/// A number for a message: plain in the usual range, else in scientific notation.
fn num(v: f64) -> String {
    if v == 0.0 || (1e-4..1e9).contains(&v.abs()) {
        format!("{v}")
    } else {
        format!("{v:.3e}")
    }
}

pub(crate) fn rate_ok(fs: f64) -> bool {
    fs.is_finite() && (MIN_SAMPLE_RATE_HZ..=MAX_SAMPLE_RATE_HZ).contains(&fs)
}

/// The sample format of a WAV's data chunk.
#[derive(Debug, Clone, Copy, PartialEq)]
enum WavSample {
    /// Integer PCM of this many bytes (8-bit is unsigned, the others signed).
    Int(usize),
    /// IEEE float of this many bytes (4 or 8).
    Float(usize),
}

impl WavSample {
    fn bytes(self) -> usize {
        match self {
            WavSample::Int(b) | WavSample::Float(b) => b,
        }
    }
    fn decode(self, b: &[u8]) -> f64 {
        match self {
            WavSample::Int(1) => (f64::from(b[0]) - 128.0) / 128.0,
            WavSample::Int(2) => f64::from(i16::from_le_bytes([b[0], b[1]])) / 32768.0,
            WavSample::Int(3) => {
                f64::from(i32::from_le_bytes([0, b[0], b[1], b[2]]) >> 8) / 8_388_608.0
            }
            WavSample::Int(_) => {
                f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])) / 2_147_483_648.0
            }
            WavSample::Float(4) => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            WavSample::Float(_) => {
                f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
            }
        }
    }
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn chunk_name(id: &[u8]) -> String {
    id.iter()
        .map(|&c| {
            if c.is_ascii_graphic() || c == b' ' {
                char::from(c)
            } else {
                '?'
            }
        })
        .collect()
}

/// Parses WAV bytes (RIFF/WAVE; integer PCM of 8, 16, 24 or 32 bits, scaled to ±1 full
/// scale, or IEEE float of 32 or 64 bits; `WAVE_FORMAT_EXTENSIBLE` too). `channels`
/// names each channel; without it the names come from the file's `cych` chunk, which
/// `cyclomon simulate` writes. `path` only names the source in errors.
///
/// Bounded by the bytes present: a chunk whose size says more than the file holds is an
/// error (a truncated data chunk names both sizes), never an allocation of that size.
/// The header's sample rate must be 1 Hz to 10 MHz.
pub fn parse_wav(
    data: &[u8],
    path: &Path,
    channels: Option<&[String]>,
) -> Result<Recording, ReadError> {
    let fmt_err = |message: String| ReadError::Format {
        path: path.to_owned(),
        message,
    };
    if data.len() < 12 || &data[0..4] != b"RIFF" || &data[8..12] != b"WAVE" {
        let head = chunk_name(&data[..data.len().min(4)]);
        return Err(fmt_err(format!(
            "not a RIFF/WAVE file: it starts with `{head}` ({} bytes), a WAV file starts with \
             `RIFF`, a size and `WAVE`",
            data.len()
        )));
    }
    let mut fmt: Option<&[u8]> = None;
    let mut samples: Option<&[u8]> = None;
    let mut names: Option<&[u8]> = None;
    let mut pos = 12usize;
    while data.len() - pos >= 8 {
        let id = &data[pos..pos + 4];
        let size = u32_at(data, pos + 4) as usize;
        let body = pos + 8;
        let avail = data.len() - body;
        if size > avail {
            let what = if id == b"data" {
                "truncated data chunk".to_owned()
            } else {
                format!("truncated `{}` chunk", chunk_name(id))
            };
            return Err(fmt_err(format!(
                "{what}: its header says {size} bytes, the file holds {avail} after it (at byte {pos})"
            )));
        }
        let chunk = &data[body..body + size];
        match id {
            b"fmt " if fmt.is_none() => fmt = Some(chunk),
            b"data" if samples.is_none() => samples = Some(chunk),
            id if id == CHANNELS_CHUNK_ID && names.is_none() => names = Some(chunk),
            _ => {}
        }
        // Chunks are padded to an even length.
        pos = body + size + (size & 1);
        if pos > data.len() {
            break;
        }
    }
    let fmt = fmt.ok_or_else(|| fmt_err("no `fmt ` chunk: not a usable WAV file".into()))?;
    if fmt.len() < 16 {
        return Err(fmt_err(format!(
            "the `fmt ` chunk holds {} bytes, at least 16 are needed",
            fmt.len()
        )));
    }
    let mut tag = u16_at(fmt, 0);
    let nch = usize::from(u16_at(fmt, 2));
    let rate = u32_at(fmt, 4);
    let block_align = usize::from(u16_at(fmt, 12));
    let bits = u16_at(fmt, 14);
    if tag == 0xFFFE {
        // WAVE_FORMAT_EXTENSIBLE: the real format is the sub-format GUID's first two bytes.
        if fmt.len() < 40 {
            return Err(fmt_err(format!(
                "the `fmt ` chunk says WAVE_FORMAT_EXTENSIBLE but holds {} bytes, not 40",
                fmt.len()
            )));
        }
        tag = u16_at(fmt, 24);
    }
    let kind = match (tag, bits) {
        (1, 8 | 16 | 24 | 32) => WavSample::Int(usize::from(bits / 8)),
        (3, 32 | 64) => WavSample::Float(usize::from(bits / 8)),
        (1 | 3, _) => {
            return Err(fmt_err(format!(
                "{bits}-bit samples are not supported (integer PCM: 8, 16, 24 or 32 bits; \
                 float: 32 or 64)"
            )));
        }
        (other, _) => {
            return Err(fmt_err(format!(
                "WAV format tag {other:#06x} is not supported (integer PCM or IEEE float only)"
            )));
        }
    };
    if nch == 0 {
        return Err(fmt_err("the WAV header says 0 channels".into()));
    }
    if block_align != nch * kind.bytes() {
        return Err(fmt_err(format!(
            "the WAV header's block size {block_align} is not {nch} channels × {} bytes",
            kind.bytes()
        )));
    }
    let fs = f64::from(rate);
    if !rate_ok(fs) {
        return Err(fmt_err(format!(
            "the WAV header's sample rate is {rate} Hz; allowed {MIN_SAMPLE_RATE_HZ} Hz to \
             {MAX_SAMPLE_RATE_HZ} Hz (give the true rate with --fs)"
        )));
    }
    let by_flag = channels.is_some();
    let own: Vec<String>;
    let channels: &[String] = match channels {
        Some(c) => c,
        None => {
            let Some(n) = names else {
                return Err(fmt_err(
                    "the file does not name its channels: give a channel map, e.g. \
                     --channels accel,angle"
                        .into(),
                ));
            };
            let text = std::str::from_utf8(n)
                .map_err(|_| fmt_err("its `cych` chunk (the channel names) is not UTF-8".into()))?;
            own = text
                .trim_end_matches('\0')
                .split(',')
                .map(|s| s.trim().to_owned())
                .collect();
            &own
        }
    };
    let source = if by_flag {
        "--channels"
    } else {
        "the file's `cych` chunk"
    };
    if channels.len() != nch {
        return Err(fmt_err(format!(
            "the file has {nch} channels but {source} names {} ({}); name each, `-` to skip",
            channels.len(),
            channels.join(",")
        )));
    }
    let mut roles = Vec::with_capacity(nch);
    let mut accel_names = Vec::new();
    for c in channels {
        let role = match c.as_str() {
            "angle" => Role::Angle,
            "tacho" => Role::Tacho,
            "torque" => Role::Torque,
            "time" => {
                return Err(fmt_err(format!(
                    "{source}: a WAV file has no time channel: its header gives the sample rate"
                )));
            }
            "-" => Role::Ignore,
            "accel" => {
                accel_names.push(String::new());
                Role::Accel(accel_names.len() - 1)
            }
            a if a.starts_with("accel_") && a.len() > 6 => {
                accel_names.push(a[6..].to_owned());
                Role::Accel(accel_names.len() - 1)
            }
            other => {
                return Err(fmt_err(format!(
                    "{source}: unknown channel name `{other}` (allowed: accel, accel_<ch>, angle, \
                     tacho, torque, -)"
                )));
            }
        };
        if role != Role::Ignore && roles.contains(&role) {
            return Err(fmt_err(format!("{source}: channel `{c}` is named twice")));
        }
        roles.push(role);
    }
    if accel_names.is_empty() {
        return Err(fmt_err(format!("{source} names no `accel` channel")));
    }
    if matches!(kind, WavSample::Int(_)) && roles.contains(&Role::Angle) {
        return Err(fmt_err(
            "an angle channel needs a float WAV (radians); this one is integer PCM".into(),
        ));
    }
    let samples =
        samples.ok_or_else(|| fmt_err("no `data` chunk: the file holds no samples".into()))?;
    if samples.len() % block_align != 0 {
        return Err(fmt_err(format!(
            "truncated data chunk: {} bytes are not a whole number of {block_align}-byte frames",
            samples.len()
        )));
    }
    // Bounded by the bytes present (the chunk's size was checked against the file).
    let frames = samples.len() / block_align;
    if frames == 0 {
        return Err(fmt_err("the file holds no samples".into()));
    }
    let mut cols: Vec<Vec<f64>> = roles
        .iter()
        .map(|r| {
            if *r == Role::Ignore {
                Vec::new()
            } else {
                Vec::with_capacity(frames)
            }
        })
        .collect();
    let width = kind.bytes();
    for (f, frame) in samples.chunks_exact(block_align).enumerate() {
        for (c, (role, col)) in roles.iter().zip(cols.iter_mut()).enumerate() {
            if *role == Role::Ignore {
                continue;
            }
            let v = kind.decode(&frame[c * width..(c + 1) * width]);
            if !(v.is_finite() && v.abs() <= MAX_ABS_VALUE) {
                return Err(fmt_err(format!(
                    "sample {} of channel {} (`{}`) is {v}: {}",
                    f + 1,
                    c + 1,
                    channels[c],
                    if v.is_finite() {
                        format!("larger than ±{MAX_ABS_VALUE:e}, the largest value accepted")
                    } else {
                        "not a finite number".to_owned()
                    }
                )));
            }
            col.push(v);
        }
    }
    let mut accel: Vec<AccelChannel> = accel_names
        .into_iter()
        .map(|name| AccelChannel {
            name,
            values: Vec::new(),
        })
        .collect();
    let mut angle_rad = None;
    let mut tacho_v = None;
    let mut torque_nm = None;
    for (role, col) in roles.iter().zip(cols) {
        match role {
            Role::Accel(a) => accel[*a].values = col,
            Role::Angle => angle_rad = Some(col),
            Role::Tacho => tacho_v = Some(col),
            Role::Torque => torque_nm = Some(col),
            _ => {}
        }
    }
    Ok(Recording {
        sample_rate_hz: fs,
        start_s: 0.0,
        accel,
        angle_rad,
        tacho_v,
        torque_nm,
    })
}

/// `--fs`, when given, must be a sample rate the readers accept (1 Hz to 10 MHz).
pub(crate) fn check_fs_flag(fs: Option<f64>) -> Result<(), ReadError> {
    match fs {
        Some(f) if !rate_ok(f) => Err(ReadError::Flag {
            flag: "--fs",
            value: format!("{f}"),
            message: format!(
                "the sample rate must be {MIN_SAMPLE_RATE_HZ} Hz to {MAX_SAMPLE_RATE_HZ} Hz"
            ),
        }),
        _ => Ok(()),
    }
}

/// Reads a recording by extension: `.wav`, `.mat` (MATLAB level 5, [`super::mat`]),
/// `.tdms` (NI TDMS, [`super::tdms`]) or CSV otherwise. `fs` overrides the sample
/// rate; `channels` names the WAV channels (default: the names the file gives).
pub fn read_recording(
    path: &Path,
    fs: Option<f64>,
    channels: Option<&[String]>,
) -> Result<Recording, ReadError> {
    read_recording_with(path, fs, channels, &CsvLayout::default())
}

/// Like [`read_recording`], a CSV of the given layout (`--delimiter`, `--decimal`,
/// `--column`, `--sensitivity`). A layout other than the default is refused for a WAV
/// (which names its channels with `--channels`).
pub fn read_recording_with(
    path: &Path,
    fs: Option<f64>,
    channels: Option<&[String]>,
    layout: &CsvLayout,
) -> Result<Recording, ReadError> {
    check_fs_flag(fs)?;
    let is_wav = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("wav"));
    if is_wav && *layout != CsvLayout::default() {
        return Err(ReadError::Flag {
            flag: "--column",
            value: String::new(),
            message: format!(
                "{}: --delimiter, --decimal, --column and --sensitivity are for CSV files; \
                 a WAV names its channels with --channels",
                path.display()
            ),
        });
    }
    let is_tdms = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("tdms"));
    if is_tdms {
        if channels.is_some() {
            return Err(ReadError::Flag {
                flag: "--channels",
                value: String::new(),
                message: format!(
                    "{}: --channels is for WAV files; a TDMS file's channels are named with \
                     --column ROLE=GROUP/CHANNEL",
                    path.display()
                ),
            });
        }
        return super::tdms::read_tdms(path, fs, layout);
    }
    let is_mat = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("mat"));
    if is_mat {
        if channels.is_some() {
            return Err(ReadError::Flag {
                flag: "--channels",
                value: String::new(),
                message: format!(
                    "{}: --channels is for WAV files; a MAT-file's variables are named with \
                     --column ROLE=NAME",
                    path.display()
                ),
            });
        }
        return super::mat::read_mat(path, fs, layout);
    }
    if is_wav {
        let mut r = read_wav(path, channels)?;
        if let Some(f) = fs {
            r.sample_rate_hz = f;
        }
        Ok(r)
    } else {
        read_csv_with(path, fs, layout)
    }
}

const REFERENCE_POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// The hand-written parser cyclomon had before `fast-float2` (Clinger's fast path,
/// else the standard library), kept as the one reference that the parser test and the
/// CSV bench compare the new one with. Not part of the API.
#[doc(hidden)]
pub fn reference_parse_number(cell: &[u8]) -> Option<f64> {
    let s = trim(cell);
    let mut i = 0;
    let n = s.len();
    let neg = match s.first() {
        Some(b'-') => {
            i += 1;
            true
        }
        Some(b'+') => {
            i += 1;
            false
        }
        _ => false,
    };
    let mut m: u64 = 0;
    let mut digits = 0u32;
    let mut exp: i32 = 0;
    let mut any = false;
    while i < n && s[i].is_ascii_digit() {
        any = true;
        if digits < 19 {
            m = m * 10 + u64::from(s[i] - b'0');
            if m != 0 {
                digits += 1;
            }
        } else {
            exp += 1;
        }
        i += 1;
    }
    if i < n && s[i] == b'.' {
        i += 1;
        while i < n && s[i].is_ascii_digit() {
            any = true;
            if digits < 19 {
                m = m * 10 + u64::from(s[i] - b'0');
                if m != 0 {
                    digits += 1;
                }
                exp -= 1;
            }
            i += 1;
        }
    }
    if !any {
        return std::str::from_utf8(s).ok()?.parse().ok();
    }
    if i < n && (s[i] == b'e' || s[i] == b'E') {
        i += 1;
        let eneg = match s.get(i) {
            Some(b'-') => {
                i += 1;
                true
            }
            Some(b'+') => {
                i += 1;
                false
            }
            _ => false,
        };
        let mut e: i32 = 0;
        let start = i;
        while i < n && s[i].is_ascii_digit() {
            e = e.saturating_mul(10).saturating_add(i32::from(s[i] - b'0'));
            i += 1;
        }
        if i == start {
            return None;
        }
        exp = exp.saturating_add(if eneg { -e } else { e });
    }
    if i != n {
        return None;
    }
    let v = if m == 0 {
        0.0
    } else if (-22..=22).contains(&exp) {
        let mf = m as f64;
        if exp >= 0 {
            mf * REFERENCE_POW10[exp as usize]
        } else {
            mf / REFERENCE_POW10[(-exp) as usize]
        }
    } else {
        return std::str::from_utf8(s).ok()?.parse().ok();
    };
    Some(if neg { -v } else { v })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fast path reads every row to the values and errors of the general path.
    #[test]
    fn the_fast_row_path_reads_as_the_general_one() {
        let rows = [
            "1,2,3\n4,5,6\n",
            "1,2,3",
            "1,2,3\r\n4,5,6\r\n",
            "\n\n1,2,3\n \n",
            " 1,2 ,3 \n",
            "1,2\n",
            "1,2,3,4\n",
            "1,,3\n",
            "nan,1,2\n",
            "1,inf,2\n",
            "1e400,1,2\n",
            "1e-400,1,2\n",
            "+1.5,-0,.5\n",
            "1.,2,3\n",
            "1.5x,2,3\n",
            "1e,2,3\n",
            "-,1,2\n",
            "0.12345678901234567890123456789,1,2\n",
            "1e13,1,2\n",
            "1,2,1e300\n",
            "1,2,3\r",
            "1,2,3\r\r\n",
            "-0.00011230471844146142,0.0012566370614359172,9.0\n",
        ];
        let bounded = [true, true, false];
        for delimiter in [b',', b';', b'\t', b'|'] {
            for row in rows {
                let data: Vec<u8> = row
                    .bytes()
                    .map(|b| if b == b',' { delimiter } else { b })
                    .collect();
                let marks = Marks {
                    delimiter,
                    decimal: b'.',
                };
                let show = |r: Result<ParsedChunk, ChunkError>| match r {
                    Ok(p) => Ok((
                        p.cols
                            .iter()
                            .map(|c| c.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
                            .collect::<Vec<_>>(),
                        p.lines,
                    )),
                    Err(e) => Err((e.line, e.column, e.message)),
                };
                let fast = show(parse_chunk_with(&data, &bounded, marks, true));
                let general = show(parse_chunk_with(&data, &bounded, marks, false));
                assert_eq!(fast, general, "{row:?} with {:?}", delimiter as char);
            }
        }
    }

    /// A body of `rows` rows of plain numbers (4 columns, 15–17 digits), with blank lines,
    /// a `\r\n` and a row with blanks here and there (the general path), and optionally
    /// a bad cell at row `bad`.
    fn big_body(rows: usize, bad: Option<usize>) -> Vec<u8> {
        let mut b = Vec::new();
        for i in 0..rows {
            let x = (i as f64 * 0.37).sin() / 3.0;
            match i % 997 {
                0 => b.extend_from_slice(b"\n"),
                1 => b.extend_from_slice(format!(" {x} , 1,2,3\r\n").as_bytes()),
                _ => {}
            }
            if Some(i) == bad {
                b.extend_from_slice(b"1,2,x3,4\n");
            } else {
                let line = format!("{},{x},{},9.0\n", i as f64 * 5e-5, i as f64 * 1.25e-3);
                b.extend_from_slice(line.as_bytes());
            }
        }
        b
    }

    /// The whole body parsed in place, in parallel pieces, gives the stream's columns
    /// and names the stream's first bad cell (blank lines and all).
    #[test]
    fn the_in_place_parse_reads_as_the_stream() {
        let marks = Marks {
            delimiter: b',',
            decimal: b'.',
        };
        let bounded = [true, true, false, true];
        let show_cols = |c: Vec<Vec<f64>>| {
            c.iter()
                .map(|c| c.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
                .collect::<Vec<_>>()
        };
        // 3 MB: pieces of 256 KiB on every machine; and one small enough for one piece.
        for (rows, bad) in [
            (60_000, None),
            (60_000, Some(55_555)),
            (60_000, Some(3)),
            (500, None),
        ] {
            let body = big_body(rows, bad);
            let whole = parse_body_whole(&body, &bounded, marks)
                .map(show_cols)
                .map_err(|e| (e.line, e.column, e.message));
            let stream = match parse_body(&body[..], body.len(), &bounded, marks) {
                Ok(c) => Ok(show_cols(c)),
                Err(BodyError::Cell(e)) => Err((e.line, e.column, e.message)),
                Err(BodyError::Io(e)) => panic!("{e}"),
            };
            assert_eq!(whole, stream, "{rows} rows, bad row {bad:?}");
            match (&whole, bad) {
                (Ok(c), None) => {
                    assert_eq!(c[0].len(), rows + rows.div_ceil(997));
                    assert!(c[2].is_empty());
                }
                (Err((line, column, _)), Some(b)) => {
                    // Blank lines before it count: they are lines of the file.
                    assert_eq!(*line, b + 2 * (b / 997 + 1), "{whole:?}");
                    assert_eq!(*column, 3);
                }
                _ => panic!("{rows} rows, bad row {bad:?}: {whole:?}"),
            }
        }
    }

    /// A file on disk (memory-mapped) reads as its bytes do, errors included.
    #[test]
    fn a_mapped_file_reads_as_its_bytes() {
        let dir = tempfile::tempdir().unwrap();
        for bad in [None, Some(40_000)] {
            let mut csv = b"time_s,accel_m_s2,extra,torque_nm\n".to_vec();
            csv.extend_from_slice(&big_body(50_000, bad));
            let path = dir.path().join("r.csv");
            std::fs::write(&path, &csv).unwrap();
            let from_file = read_csv(&path, Some(20_000.0)).map_err(|e| e.to_string());
            let from_bytes = parse_csv(&csv, &path, Some(20_000.0)).map_err(|e| e.to_string());
            assert_eq!(from_file, from_bytes);
            if bad.is_some() {
                let e = from_file.unwrap_err();
                assert!(e.contains("line 40084, column 3 (`extra`)"), "{e}");
            }
        }
    }

    /// A pipe (not mapped: read in a stream) reads as the file's bytes do.
    #[cfg(unix)]
    #[test]
    fn a_pipe_reads_in_a_stream_as_its_bytes() {
        use std::os::unix::ffi::OsStrExt;
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("p.csv");
        let name = std::ffi::CString::new(fifo.as_os_str().as_bytes()).unwrap();
        // SAFETY: a NUL-terminated path that lives across the call.
        assert_eq!(unsafe { libc::mkfifo(name.as_ptr(), 0o600) }, 0);
        let mut csv = b"time_s,accel_m_s2,extra,torque_nm\n".to_vec();
        csv.extend_from_slice(&big_body(50_000, None));
        let writer = {
            let (fifo, csv) = (fifo.clone(), csv.clone());
            std::thread::spawn(move || std::fs::write(fifo, csv))
        };
        let from_pipe = read_csv(&fifo, Some(20_000.0)).map_err(|e| e.to_string());
        writer.join().unwrap().unwrap();
        let from_bytes = parse_csv(&csv, &fifo, Some(20_000.0)).map_err(|e| e.to_string());
        assert_eq!(from_pipe, from_bytes);
        assert_eq!(from_pipe.unwrap().accel[0].values.len(), 50_000 + 51);
    }

    /// A bad cell early in a long stream ends the read with its error: the reader, with
    /// many chunks still to send, stops too (it once waited for ever on a full channel).
    #[test]
    fn a_bad_cell_early_in_a_long_stream_ends_the_read() {
        let body = big_body(300_000, Some(40_000));
        assert!(body.len() > 8 * CHUNK_BYTES, "{} bytes", body.len());
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let marks = Marks {
                delimiter: b',',
                decimal: b'.',
            };
            let r = parse_body(&body[..], body.len(), &[true, true, false, true], marks);
            let _ = tx.send(match r {
                Err(BodyError::Cell(e)) => Ok((e.line, e.column)),
                Err(BodyError::Io(e)) => Err(e.to_string()),
                Ok(_) => Err("no error".into()),
            });
        });
        let got = rx
            .recv_timeout(std::time::Duration::from_secs(60))
            .expect("the stream's parse ended within 60 s");
        assert_eq!(got, Ok((40_000 + 2 * 41, 3)));
    }

    #[test]
    fn numbers() {
        for (s, v) in [
            ("1", 1.0),
            (" -2.5e-3 ", -2.5e-3),
            ("0.1", 0.1),
            ("3.", 3.0),
            (".5", 0.5),
            ("1E5", 1e5),
            ("0.12345678901234568", 0.12345678901234568),
            ("1e-300", 1e-300),
        ] {
            let got = parse_number(s.as_bytes()).unwrap();
            assert!((got - v).abs() <= v.abs() * 2.3e-16, "{s}: {got}");
        }
        for s in ["", "abc", "1.2.3", "1e", "--1", "1,2"] {
            assert!(parse_number(s.as_bytes()).is_none(), "{s}");
        }
        assert!(parse_number(b"NaN").unwrap().is_nan());
    }

    /// Units in the last place between two finite doubles of one sign.
    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    #[test]
    fn the_new_parser_agrees_with_the_old_and_is_correctly_rounded() {
        use rand::{Rng, SeedableRng};
        let tricky = [
            "0",
            "-0",
            "+0",
            "1",
            "-1",
            "+2.5",
            " 7 ",
            "\t-3.25\r",
            "1e5",
            "1E+5",
            "1e-5",
            "-2.5e-3",
            "3.",
            ".5",
            "-.5",
            "0.1",
            "0.3",
            "1e22",
            "1e23",
            "1e-22",
            "1e-23",
            "9007199254740993",
            "0.12345678901234568",
            "123456789012345678901234567890",
            "0.000000000000000000000000000001234567890123456789",
            "1.7976931348623157e308",
            "2.2250738585072014e-308",
            "4.9e-324",
            "1e-400",
            "1e400",
            "-1e400",
            "00012.5000",
            "6.02214076e23",
            "1.000000000000000000000000000000001",
            "2.00000000000000011102230246251565404236316680908203125",
            "-9.87654321987654321e-200",
        ];
        for t in tricky {
            let exact: f64 = t.trim().parse().unwrap();
            let new = parse_number(t.as_bytes()).unwrap();
            let old = reference_parse_number(t.as_bytes()).unwrap();
            assert_eq!(
                new.to_bits(),
                exact.to_bits(),
                "{t}: new {new:e}, exact {exact:e}"
            );
            assert!(ulps(old, new) <= 1, "{t}: old {old:e}, new {new:e}");
        }
        // Not numbers, for both.
        for t in [
            "", " ", "abc", "1.2.3", "1e", "1e+", "--1", "+-1", "1,2", "0x10", "1_000", "1 2",
            "e5", ".",
        ] {
            assert!(parse_number(t.as_bytes()).is_none(), "new parsed `{t}`");
            assert!(
                reference_parse_number(t.as_bytes()).is_none(),
                "old parsed `{t}`"
            );
        }
        // NaN and infinities parse as themselves, for the caller to refuse.
        for t in ["NaN", "nan", "inf", "-inf", "+inf", "infinity", "-Infinity"] {
            let new = parse_number(t.as_bytes()).unwrap();
            let old = reference_parse_number(t.as_bytes()).unwrap();
            assert!(!new.is_finite() && !old.is_finite(), "{t}");
            assert_eq!(new.is_nan(), old.is_nan(), "{t}");
        }
        // What `simulate` writes (ryu's shortest form) and long random decimals, seeded.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(14);
        let mut fmt = ryu::Buffer::new();
        for _ in 0..200_000 {
            let v: f64 = rng.random::<f64>()
                * 10f64.powi(rng.random_range(-30..30))
                * if rng.random::<bool>() { -1.0 } else { 1.0 };
            for t in [
                fmt.format_finite(v).to_string(),
                format!("{v:.25e}"),
                format!("{v:.12}"),
            ] {
                let exact: f64 = t.parse().unwrap();
                let new = parse_number(t.as_bytes()).unwrap();
                assert_eq!(new.to_bits(), exact.to_bits(), "{t}");
                let old = reference_parse_number(t.as_bytes()).unwrap();
                assert!(ulps(old, new) <= 1, "{t}: old {old:e}, new {new:e}");
            }
        }
    }

    #[test]
    fn decimal_commas_read_as_their_points() {
        let point =
            "time_s;accel_m_s2\n0;-1.5e-3\n0.001;2.25\n0.002;+.5\n0.003;123456789.123456789\n";
        let comma = point.replace('.', ",");
        let a = parse_csv(point.as_bytes(), Path::new("p.csv"), None).unwrap();
        let b = parse_csv(comma.as_bytes(), Path::new("c.csv"), None).unwrap();
        assert_eq!(a, b);
        assert_eq!(
            b.accel[0].values,
            [-1.5e-3, 2.25, 0.5, 123_456_789.123_456_79]
        );
        let e = parse_csv(
            "time_s;accel_m_s2\n0,0;1\n0,001;inf\n".as_bytes(),
            Path::new("c.csv"),
            None,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("line 3, column 2") && e.contains("not a finite number"),
            "{e}"
        );
        let e = parse_csv(
            "time_s;accel_m_s2\n0,0;1\n0,001;NaN\n".as_bytes(),
            Path::new("c.csv"),
            None,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("line 3, column 2") && e.contains("NaN is not a finite number"),
            "{e}"
        );
    }

    fn parse(s: &str) -> Result<Recording, ReadError> {
        parse_csv(s.as_bytes(), Path::new("r.csv"), None)
    }

    #[test]
    fn reads_columns_and_rate() {
        let r = parse("time_s,accel_m_s2,angle_rad,extra\n0,1,0,9\n0.001,2,0.1,9\n0.002,3,0.2,9\n")
            .unwrap();
        assert!((r.sample_rate_hz - 1000.0).abs() < 1e-9);
        assert_eq!(r.accel[0].values, [1.0, 2.0, 3.0]);
        assert_eq!(r.angle_rad.unwrap(), [0.0, 0.1, 0.2]);
        assert!(r.tacho_v.is_none());
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = parse("time_s,accel_m_s2\n0,1\n0.001,x1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3, column 2 (`accel_m_s2`)"), "{e}");
        let e = parse("time_s,accel_m_s2\n0,1\n0.001,inf\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("finite"), "{e}");
        let e = parse("time_s,angle_rad\n0,1\n").unwrap_err().to_string();
        assert!(e.contains("missing column `accel_m_s2`"), "{e}");
        let e = parse("time_s,accel_m_s2\n0,1\n0.001,1\n0.0035,1\n0.004,1\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("non-uniform") && e.contains("line 4"), "{e}");
        let e = parse("time_s,accel_m_s2\n0,1\n0.001\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 3") && e.contains("missing cell"), "{e}");
    }

    /// A RIFF/WAVE file with a 16-byte `fmt ` chunk (or a 40-byte extensible one), the
    /// chunks in `extra`, then `data`.
    fn wav(tag: u16, nch: u16, rate: u32, bits: u16, extra: &[u8], body: &[u8]) -> Vec<u8> {
        let align = nch * bits / 8;
        let mut fmt = Vec::new();
        fmt.extend_from_slice(&(if tag == 0xFFFE { 0xFFFE } else { tag }).to_le_bytes());
        fmt.extend_from_slice(&nch.to_le_bytes());
        fmt.extend_from_slice(&rate.to_le_bytes());
        fmt.extend_from_slice(&(rate * u32::from(align)).to_le_bytes());
        fmt.extend_from_slice(&align.to_le_bytes());
        fmt.extend_from_slice(&bits.to_le_bytes());
        if tag == 0xFFFE {
            fmt.extend_from_slice(&22u16.to_le_bytes());
            fmt.extend_from_slice(&bits.to_le_bytes());
            fmt.extend_from_slice(&0u32.to_le_bytes());
            fmt.extend_from_slice(&1u16.to_le_bytes()); // PCM sub-format
            fmt.extend_from_slice(&[0; 14]);
        }
        let mut w = b"RIFF\0\0\0\0WAVEfmt ".to_vec();
        w.extend_from_slice(&(fmt.len() as u32).to_le_bytes());
        w.extend_from_slice(&fmt);
        w.extend_from_slice(extra);
        w.extend_from_slice(b"data");
        w.extend_from_slice(&(body.len() as u32).to_le_bytes());
        w.extend_from_slice(body);
        let riff = (w.len() - 8) as u32;
        w[4..8].copy_from_slice(&riff.to_le_bytes());
        w
    }

    fn map(s: &str) -> Vec<String> {
        s.split(',').map(str::to_owned).collect()
    }

    fn wav_err(bytes: &[u8], channels: Option<&str>) -> String {
        let m = channels.map(map);
        parse_wav(bytes, Path::new("w.wav"), m.as_deref())
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn wav_integer_formats_scale_to_full_scale() {
        let one = |bits: u16, body: &[u8]| {
            let r = parse_wav(
                &wav(1, 1, 1000, bits, b"", body),
                Path::new("w"),
                Some(&map("accel")),
            )
            .unwrap();
            r.accel[0].values.clone()
        };
        assert_eq!(one(8, &[0, 128, 255]), [-1.0, 0.0, 127.0 / 128.0]);
        assert_eq!(one(16, &[0x00, 0x80, 0x00, 0x40]), [-1.0, 0.5]);
        assert_eq!(one(24, &[0x00, 0x00, 0x80, 0x00, 0x00, 0xC0]), [-1.0, -0.5]);
        assert_eq!(one(32, &[0, 0, 0, 0x80, 0, 0, 0, 0x40]), [-1.0, 0.5]);
        let ext = wav(0xFFFE, 1, 1000, 16, b"", &[0x00, 0x40]);
        let r = parse_wav(&ext, Path::new("w"), Some(&map("accel"))).unwrap();
        assert_eq!(r.accel[0].values, [0.5]);
        assert_eq!(r.sample_rate_hz, 1000.0);
    }

    #[test]
    fn wav_names_its_channels_and_the_flag_overrides() {
        let mut body = Vec::new();
        for v in [0.25f32, 1.0, 9.0, -0.5, 2.0, 9.0] {
            body.extend_from_slice(&v.to_le_bytes());
        }
        // "accel,angle,torque" is 18 bytes; an odd name is NUL-padded.
        let mut chunk = b"cych".to_vec();
        chunk.extend_from_slice(&18u32.to_le_bytes());
        chunk.extend_from_slice(b"accel,angle,torque");
        let w = wav(3, 3, 50, 32, &chunk, &body);
        let r = parse_wav(&w, Path::new("w"), None).unwrap();
        assert_eq!(r.accel[0].values, [0.25, -0.5]);
        assert_eq!(r.angle_rad.as_deref(), Some(&[1.0, 2.0][..]));
        assert_eq!(r.torque_nm.as_deref(), Some(&[9.0, 9.0][..]));
        let r = parse_wav(&w, Path::new("w"), Some(&map("-,accel_x,tacho"))).unwrap();
        assert_eq!(r.accel[0].name, "x");
        assert_eq!(r.accel[0].values, [1.0, 2.0]);
        assert!(r.torque_nm.is_none());
        let mut odd = b"cych".to_vec();
        odd.extend_from_slice(&5u32.to_le_bytes());
        odd.extend_from_slice(b"accel\0");
        let r = parse_wav(&wav(3, 1, 50, 32, &odd, &body[..4]), Path::new("w"), None).unwrap();
        assert_eq!(r.accel[0].values, [0.25]);
        let e = wav_err(&wav(3, 3, 50, 32, b"", &body), None);
        assert!(
            e.contains("does not name its channels") && e.contains("--channels"),
            "{e}"
        );
        let e = wav_err(&w, Some("accel"));
        assert!(e.contains("3 channels but --channels names 1"), "{e}");
    }

    #[test]
    fn wav_errors_say_what_is_wrong() {
        let body = [0u8; 8];
        let good = wav(3, 1, 1000, 32, b"", &body);
        // The header's claim is checked against the bytes present, before any allocation.
        let mut huge = wav(1, 1, 8000, 8, b"", &[7; 4000]);
        let at = huge.len() - 4004;
        huge[at..at + 4].copy_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
        let e = wav_err(&huge, Some("accel"));
        assert!(
            e.starts_with(
                "w.wav: truncated data chunk: its header says 4294967280 bytes, the file holds 4000"
            ),
            "{e}"
        );
        let e = wav_err(&good[..good.len() - 3], Some("accel"));
        assert!(e.contains("truncated data chunk"), "{e}");
        let e = wav_err(&good[..20], Some("accel"));
        assert!(e.contains("truncated `fmt ` chunk"), "{e}");
        let e = wav_err(b"", Some("accel"));
        assert!(e.contains("not a RIFF/WAVE file"), "{e}");
        let e = wav_err(b"OggS\0\0\0\0\0\0\0\0\0\0", Some("accel"));
        assert!(
            e.contains("not a RIFF/WAVE file: it starts with `OggS`"),
            "{e}"
        );
        let e = wav_err(&good[..36], Some("accel"));
        assert!(e.contains("no `data` chunk"), "{e}");
        let e = wav_err(&wav(3, 1, 0, 32, b"", &body), Some("accel"));
        assert!(
            e.contains("the WAV header's sample rate is 0 Hz") && e.contains("--fs"),
            "{e}"
        );
        let e = wav_err(&wav(3, 1, 20_000_000, 32, b"", &body), Some("accel"));
        assert!(e.contains("20000000 Hz"), "{e}");
        let e = wav_err(&wav(1, 1, 1000, 12, b"", &body), Some("accel"));
        assert!(e.contains("12-bit samples are not supported"), "{e}");
        let e = wav_err(&wav(2, 1, 1000, 16, b"", &body), Some("accel"));
        assert!(e.contains("format tag 0x0002"), "{e}");
        let e = wav_err(&wav(3, 1, 1000, 32, b"", &body[..6]), Some("accel"));
        assert!(e.contains("not a whole number of 4-byte frames"), "{e}");
        let e = wav_err(
            &wav(3, 1, 1000, 32, b"", &1e30f32.to_le_bytes()),
            Some("accel"),
        );
        assert!(
            e.contains("sample 1 of channel 1 (`accel`)") && e.contains("largest"),
            "{e}"
        );
        let e = wav_err(
            &wav(3, 1, 1000, 32, b"", &f32::NAN.to_le_bytes()),
            Some("accel"),
        );
        assert!(e.contains("not a finite number"), "{e}");
        let e = wav_err(&wav(1, 1, 1000, 16, b"", &[0, 0]), Some("angle,accel"));
        assert!(e.contains("1 channels but --channels names 2"), "{e}");
        for e in [
            parse_wav(&good[..5], Path::new("w"), None).unwrap_err(),
            parse_wav(&huge, Path::new("w"), Some(&map("accel"))).unwrap_err(),
        ] {
            assert_eq!(e.exit_code(), ExitCode::DataErr);
        }
    }

    #[test]
    fn csv_values_and_rates_are_bounded() {
        let e = parse("time_s,accel_m_s2\n0,1\n0.001,1e308\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("line 3, column 2 (`accel_m_s2`): 1e308 is larger than ±1e12"),
            "{e}"
        );
        // An ignored column may hold anything finite.
        assert!(parse("time_s,accel_m_s2,ns\n0,1,1e300\n0.001,1,1e300\n").is_ok());
        let e = parse("time_s,accel_m_s2\n0,1\n1e-300,1\n2e-300,1\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("column 1 (`time_s`)")
                && e.contains("from 0 s to 2.000e-300 s in 3 rows: a sample rate of 1.000e300 Hz")
                && e.contains("--fs"),
            "{e}"
        );
        let e = parse("time_s,accel_m_s2\n0,1\n10,1\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`time_s`") && e.contains("a sample rate of 0.1 Hz"),
            "{e}"
        );
        let e = parse("time_s,accel_m_s2\n-1e300,1\n1e300,1\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("column 1 (`time_s`)") && e.contains("larger than"),
            "{e}"
        );
        for fs in [0.0, 0.5, 1e12, f64::NAN, f64::INFINITY] {
            let e = parse_csv(b"accel_m_s2\n1\n", Path::new("r.csv"), Some(fs)).unwrap_err();
            assert_eq!(e.exit_code(), ExitCode::Usage);
            assert!(e.to_string().starts_with("--fs "), "{e}");
            let e = read_recording(Path::new("absent.wav"), Some(fs), None).unwrap_err();
            assert_eq!(e.exit_code(), ExitCode::Usage, "{e}");
        }
        let r = parse_csv(b"accel_m_s2\n1\n2\n", Path::new("r.csv"), Some(10e6)).unwrap();
        assert_eq!(r.sample_rate_hz, 10e6);
    }

    #[test]
    fn written_wav_reads_back_by_its_own_names() {
        let rec = Recording {
            sample_rate_hz: 1000.0,
            start_s: 0.0,
            accel: vec![
                AccelChannel {
                    name: "a".into(),
                    values: vec![0.5, -0.25],
                },
                AccelChannel {
                    name: "b".into(),
                    values: vec![1.0, 2.0],
                },
            ],
            angle_rad: None,
            tacho_v: Some(vec![0.0, 5.0]),
            torque_nm: None,
        };
        let mut bytes = Vec::new();
        crate::io::write::write_wav_to(&rec, &mut bytes).unwrap();
        let back = parse_wav(&bytes, Path::new("w"), None).unwrap();
        assert_eq!(back, rec);
    }

    fn layout(columns: &[&str]) -> CsvLayout {
        CsvLayout {
            columns: columns.iter().map(|c| c.parse().unwrap()).collect(),
            ..CsvLayout::default()
        }
    }

    #[test]
    fn a_german_csv_reads_through_its_column_map() {
        // Semicolons, decimal commas, a time in ms, acceleration in g, an angle in degrees.
        let csv = "Zeit;Kanal 1;Winkel;Notiz\n0;0,5;0;1\n0,5;-1,0;90;2\n1;0,25;180;3\n";
        let l = layout(&["time=Zeit:ms", "accel=Kanal 1:g", "angle=Winkel:deg"]);
        let r = parse_csv_with(csv.as_bytes(), Path::new("de.csv"), None, &l).unwrap();
        assert!(
            (r.sample_rate_hz - 2000.0).abs() < 1e-9,
            "{}",
            r.sample_rate_hz
        );
        let g = super::super::layout::STANDARD_GRAVITY;
        assert_eq!(r.accel[0].values, vec![0.5 * g, -g, 0.25 * g]);
        let a = r.angle_rad.unwrap();
        assert!((a[1] - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
        assert!((a[2] - std::f64::consts::PI).abs() < 1e-15);
    }

    #[test]
    fn tabs_and_counts_and_millivolts_convert() {
        let csv = "t\tacc\tenc\n0\t100\t0\n0.001\t-50\t1024\n";
        let mut l = layout(&["time=t", "accel=acc:mV", "angle=enc:counts:4096"]);
        l.sensitivity_mv_per_g = Some(100.0);
        let r = parse_csv_with(csv.as_bytes(), Path::new("t.csv"), None, &l).unwrap();
        let g = super::super::layout::STANDARD_GRAVITY;
        assert!((r.accel[0].values[0] - g).abs() < 1e-12);
        assert!((r.accel[0].values[1] + 0.5 * g).abs() < 1e-12);
        let a = r.angle_rad.unwrap();
        assert!((a[1] - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(l.angle_counts_per_rev(), Some(4096.0));
    }

    #[test]
    fn a_map_replaces_the_default_name_of_its_role_only() {
        // `accel_m_s2` is there but the map gives the role to `raw`; `angle_rad` keeps its role.
        let csv = "time_s,accel_m_s2,raw,angle_rad\n0,1,2,0\n0.5,1,3,1\n";
        let r = parse_csv_with(
            csv.as_bytes(),
            Path::new("m.csv"),
            None,
            &layout(&["accel=raw"]),
        )
        .unwrap();
        assert_eq!(r.accel.len(), 1);
        assert_eq!(r.accel[0].values, vec![2.0, 3.0]);
        assert_eq!(r.angle_rad, Some(vec![0.0, 1.0]));
    }

    #[test]
    fn layout_errors_name_the_flag_and_the_columns() {
        let csv = "Zeit;Kanal 1\n0;1\n1;2\n";
        let e = parse_csv_with(
            csv.as_bytes(),
            Path::new("de.csv"),
            None,
            &layout(&["accel=Ch1"]),
        )
        .unwrap_err();
        let m = e.to_string();
        assert!(
            m.contains("--column accel=Ch1") && m.contains("Zeit, Kanal 1"),
            "{m}"
        );
        assert_eq!(e.exit_code(), ExitCode::Usage);
        // Without a map the file has no acceleration column: the message says how to name one.
        let e = parse_csv_with(
            csv.as_bytes(),
            Path::new("de.csv"),
            None,
            &CsvLayout::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("--column accel=NAME"), "{e}");
        // A comma for both marks.
        let l = CsvLayout {
            delimiter: Some(b';'),
            decimal: Some(b';'),
            ..CsvLayout::default()
        };
        let e = parse_csv_with(csv.as_bytes(), Path::new("de.csv"), None, &l).unwrap_err();
        assert!(e.to_string().contains("--delimiter"), "{e}");
        // A bad cell still names its line and column, under the file's own name.
        let csv = "Zeit;Kanal 1\n0;1\n1;zwei\n";
        let e = parse_csv_with(
            csv.as_bytes(),
            Path::new("de.csv"),
            Some(10.0),
            &layout(&["accel=Kanal 1"]),
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("line 3, column 2 (`Kanal 1`)"),
            "{e}"
        );
    }

    #[test]
    fn a_wav_refuses_csv_layout_flags() {
        let dir = tempfile::tempdir().unwrap();
        let wav = dir.path().join("x.wav");
        std::fs::write(&wav, b"RIFF").unwrap();
        let e = read_recording_with(&wav, None, None, &layout(&["accel=a"])).unwrap_err();
        assert!(e.to_string().contains("for CSV files"), "{e}");
        assert_eq!(e.exit_code(), ExitCode::Usage);
    }
}
