//! MATLAB MAT-files of level 5 (what MATLAB's `save -v6` and `save -v7` write, and scipy's
//! `savemat`), read into a [`Recording`] and written by `cyclomon simulate --out x.mat`.
//!
//! **Reading** ([`parse_mat`]): a 128-byte header (text, then version 0x0100 and the
//! endian mark `IM` or `MI`), then data elements; a `miCOMPRESSED` element is zlib-inflated
//! (`flate2`), bounded by the bytes it really inflates to and by [`MAX_VARIABLE_BYTES`],
//! never by a claim of its header. Each top-level variable is a `miMATRIX`: flags (its
//! class), dimensions, name, real part. Numeric classes (`double`, `single`, `int8` …
//! `uint64`, `logical`) are read in whatever storage type the file chose (MATLAB stores a
//! double array of small integers as `miUINT8`) and converted to f64. A channel is a vector
//! (1×N or N×1).
//!
//! Variables are chosen by name through the column map of [`CsvLayout`]
//! (`--column accel=Data1`, `--column angle=Enc:counts:4096`, `--column time=t:ms`),
//! with the same units and `--sensitivity`; a role without a map takes its default name
//! (`time_s`, `accel_m_s2`, `accel_<ch>_m_s2`, `angle_rad`, `tacho_v`, `torque_nm`). A file
//! whose accelerometer is not named that way but that holds a single numeric vector (scalars
//! aside) reads that vector as the accelerometer. The sample rate is `--fs`, else the time
//! vector's (uniform within a quarter of a period, as for CSV), else a scalar variable
//! `sample_rate_hz` or `fs`/`Fs`/`FS`; `start_s` (a scalar) or the time vector's first value
//! gives the first sample's time.
//!
//! Errors name the file and the variable: a variable that is not there lists those that are;
//! a char, cell, struct, sparse or complex variable, a matrix where a vector is needed,
//! channels of different lengths, a non-finite value: exit 65. `--delimiter`/`--decimal`
//! with a MAT file are usage errors (exit 64). MAT v7.3 files are HDF5: their variables
//! are listed by [`super::mat73`] and then chosen and checked here as level-5 ones;
//! level-4 files are refused.
//!
//! **Writing** ([`write_mat_to`]): level 5, little-endian, uncompressed, one double N×1
//! variable per channel under its CSV name (`accel_m_s2`, `angle_rad` unwrapped, `tacho_v`,
//! `torque_nm`), and the scalars `sample_rate_hz` and `start_s`. Doubles are written as
//! they are, so a recording round-trips exactly.

use std::io::{Read, Write};
use std::path::Path;

use super::layout::{ColumnMap, ColumnRole, CsvLayout};
use super::read::{MAX_ABS_VALUE, ReadError, check_fs_flag, default_role, uniform_rate};
use super::recording::{AccelChannel, Recording};

/// Most bytes one variable may inflate to (a `miCOMPRESSED` element) [bytes]: 2 GiB, 250
/// million doubles (an hour at 65 kHz).
pub const MAX_VARIABLE_BYTES: usize = 1 << 31;

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;
const MI_UTF8: u32 = 16;

/// `mxDOUBLE_CLASS`.
const MX_DOUBLE: u8 = 6;

/// The byte order of a MAT file.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Endian {
    Little,
    Big,
}

impl Endian {
    fn u32(self, b: &[u8]) -> u32 {
        let a = [b[0], b[1], b[2], b[3]];
        match self {
            Endian::Little => u32::from_le_bytes(a),
            Endian::Big => u32::from_be_bytes(a),
        }
    }
}

/// What a variable is, as its class and flags say.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Class {
    Numeric,
    Other(&'static str),
}

fn class_of(code: u8) -> Class {
    match code {
        6..=15 => Class::Numeric,
        1 => Class::Other("cell array"),
        2 => Class::Other("struct"),
        3 => Class::Other("object"),
        4 => Class::Other("char array"),
        5 => Class::Other("sparse matrix"),
        16..=18 => Class::Other("function handle or opaque object"),
        _ => Class::Other("variable of an unknown class"),
    }
}

fn class_name(code: u8, logical: bool) -> &'static str {
    if logical {
        return "logical";
    }
    match code {
        6 => "double",
        7 => "single",
        8 => "int8",
        9 => "uint8",
        10 => "int16",
        11 => "uint16",
        12 => "int32",
        13 => "uint32",
        14 => "int64",
        15 => "uint64",
        _ => match class_of(code) {
            Class::Other(s) => s,
            Class::Numeric => "numeric",
        },
    }
}

/// One top-level variable: its head, and where its body is.
#[derive(Debug)]
struct Variable<'a> {
    name: String,
    class: u8,
    logical: bool,
    complex: bool,
    dims: Vec<usize>,
    /// The `miMATRIX` contents (uncompressed: in the file; compressed: a prefix of the
    /// inflated element, see `compressed`).
    body: Body<'a>,
}

#[derive(Debug)]
enum Body<'a> {
    /// The `miMATRIX` element's data in the file.
    Plain(&'a [u8]),
    /// The `miCOMPRESSED` element's zlib bytes.
    Compressed(&'a [u8]),
    /// A dataset of a version 7.3 (HDF5) file, read by name.
    Hdf5,
}

/// Where the variables' values are: a level-5 file's bytes in its byte order, or a
/// version 7.3 file opened as HDF5.
enum Store {
    Level5(Endian),
    Hdf5(hdf5_pure::File),
}

impl Variable<'_> {
    fn numeric(&self) -> bool {
        class_of(self.class) == Class::Numeric && !self.complex
    }
    fn elements(&self) -> usize {
        self.dims
            .iter()
            .try_fold(1usize, |a, &d| a.checked_mul(d))
            .unwrap_or(usize::MAX)
    }
    fn is_vector(&self) -> bool {
        self.dims.iter().filter(|&&d| d != 1).count() <= 1
    }
    /// `double 1000×1`, as the messages print it.
    fn describe(&self) -> String {
        let dims: Vec<String> = self.dims.iter().map(|d| d.to_string()).collect();
        format!(
            "{}{} {}",
            if self.complex { "complex " } else { "" },
            class_name(self.class, self.logical),
            dims.join("×")
        )
    }
}

/// A data element: its type, its data, and where the next one starts.
struct Element<'a> {
    ty: u32,
    data: &'a [u8],
    next: usize,
}

/// The element at `pos` of `buf` (the small form too: type and size in one word, up to 4
/// bytes of data in the next). `padded`: the next element starts at a multiple of 8.
fn element(buf: &[u8], pos: usize, e: Endian, padded: bool) -> Result<Element<'_>, String> {
    if buf.len().saturating_sub(pos) < 8 {
        return Err(format!(
            "truncated: a data element at byte {pos} needs an 8-byte tag, {} bytes are left",
            buf.len().saturating_sub(pos)
        ));
    }
    let word = e.u32(&buf[pos..]);
    if word >> 16 != 0 {
        let n = (word >> 16) as usize;
        if n > 4 {
            return Err(format!(
                "a small data element at byte {pos} claims {n} bytes (at most 4)"
            ));
        }
        return Ok(Element {
            ty: word & 0xFFFF,
            data: &buf[pos + 4..pos + 4 + n],
            next: pos + 8,
        });
    }
    let n = e.u32(&buf[pos + 4..]) as usize;
    let start = pos + 8;
    let left = buf.len() - start;
    if n > left {
        return Err(format!(
            "truncated: the data element at byte {pos} says {n} bytes, {left} follow"
        ));
    }
    let end = start + n;
    let next = if padded {
        end.div_ceil(8).saturating_mul(8)
    } else {
        end
    };
    Ok(Element {
        ty: word,
        data: &buf[start..end],
        next,
    })
}

/// Bytes of one value of a numeric storage type.
fn width(ty: u32) -> Option<usize> {
    Some(match ty {
        MI_INT8 | MI_UINT8 => 1,
        MI_INT16 | MI_UINT16 => 2,
        MI_INT32 | MI_UINT32 | MI_SINGLE => 4,
        MI_DOUBLE | MI_INT64 | MI_UINT64 => 8,
        _ => return None,
    })
}

fn decode(ty: u32, b: &[u8], e: Endian) -> f64 {
    macro_rules! get {
        ($t:ty, $n:literal) => {{
            let mut a = [0u8; $n];
            a.copy_from_slice(&b[..$n]);
            match e {
                Endian::Little => <$t>::from_le_bytes(a),
                Endian::Big => <$t>::from_be_bytes(a),
            }
        }};
    }
    match ty {
        MI_INT8 => f64::from(b[0] as i8),
        MI_UINT8 => f64::from(b[0]),
        MI_INT16 => f64::from(get!(i16, 2)),
        MI_UINT16 => f64::from(get!(u16, 2)),
        MI_INT32 => f64::from(get!(i32, 4)),
        MI_UINT32 => f64::from(get!(u32, 4)),
        MI_SINGLE => f64::from(get!(f32, 4)),
        MI_INT64 => get!(i64, 8) as f64,
        MI_UINT64 => get!(u64, 8) as f64,
        _ => get!(f64, 8),
    }
}

/// The head of a `miMATRIX`'s contents: flags, dimensions, name; and the offset of what
/// follows the name (the real part of a numeric array).
#[allow(clippy::type_complexity)]
fn matrix_head(m: &[u8], e: Endian) -> Result<(u8, bool, bool, Vec<usize>, String, usize), String> {
    if m.is_empty() {
        // An empty miMATRIX (MATLAB writes one for an empty cell element).
        return Err("an empty array element".into());
    }
    let flags = element(m, 0, e, true)?;
    if flags.ty != MI_UINT32 || flags.data.len() < 4 {
        return Err(format!(
            "the array flags are of type {} with {} bytes (expected miUINT32, 8 bytes)",
            flags.ty,
            flags.data.len()
        ));
    }
    let f = e.u32(flags.data);
    let class = (f & 0xFF) as u8;
    let complex = f & 0x0800 != 0;
    let logical = f & 0x0200 != 0;
    let dims_el = element(m, flags.next, e, true)?;
    if dims_el.ty != MI_INT32 || dims_el.data.len() % 4 != 0 || dims_el.data.len() < 8 {
        return Err(format!(
            "the dimensions are of type {} with {} bytes (expected miINT32, 2 or more values)",
            dims_el.ty,
            dims_el.data.len()
        ));
    }
    let mut dims = Vec::with_capacity(dims_el.data.len() / 4);
    for d in dims_el.data.chunks_exact(4) {
        let v = e.u32(d) as i32;
        let v = usize::try_from(v).map_err(|_| format!("a negative dimension {v}"))?;
        dims.push(v);
    }
    let name_el = element(m, dims_el.next, e, true)?;
    if name_el.ty != MI_INT8 && name_el.ty != MI_UINT8 && name_el.ty != MI_UTF8 {
        return Err(format!(
            "the array name is of type {} (expected miINT8)",
            name_el.ty
        ));
    }
    let name = String::from_utf8_lossy(name_el.data)
        .trim_end_matches('\0')
        .to_owned();
    Ok((class, logical, complex, dims, name, name_el.next))
}

/// The first bytes of a compressed element: enough for the head of its array.
const HEAD_BYTES: u64 = 4096;

/// Inflates at most `limit` bytes of a zlib stream into `out` (cleared first), and returns it.
fn inflate<'o>(z: &[u8], limit: u64, out: &'o mut Vec<u8>) -> Result<&'o [u8], String> {
    out.clear();
    flate2::read::ZlibDecoder::new(z)
        .take(limit)
        .read_to_end(out)
        .map_err(|e| format!("it does not inflate: {e}"))?;
    Ok(out)
}

/// Every top-level variable of a level-5 file, with its head read.
fn variables<'a>(
    data: &'a [u8],
    fmt: &dyn Fn(String) -> ReadError,
) -> Result<(Store, Vec<Variable<'a>>), ReadError> {
    // Version 7.3: HDF5 after a 512-byte header (the signature may also sit at 0, a plain
    // HDF5 file).
    if hdf5_pure::is_hdf5_bytes(data) {
        let (file, heads) = super::mat73::variables(data).map_err(fmt)?;
        let vars = heads
            .into_iter()
            .map(|h| Variable {
                name: h.name,
                class: h.class,
                logical: h.logical,
                complex: h.complex,
                dims: h.dims,
                body: Body::Hdf5,
            })
            .collect();
        return Ok((Store::Hdf5(file), vars));
    }
    if data.len() < 128 {
        return Err(fmt(format!(
            "not a MAT-file: {} bytes, a MAT-file of level 5 starts with a 128-byte header",
            data.len()
        )));
    }
    let text = String::from_utf8_lossy(&data[..116]);
    let e = match &data[126..128] {
        b"IM" => Endian::Little,
        b"MI" => Endian::Big,
        _ => {
            return Err(fmt(if text.starts_with("MATLAB 7.3") {
                "a MAT-file of version 7.3 whose HDF5 part is missing (no HDF5 signature at \
                 byte 512): the file is cut short or not what its header says"
                    .into()
            } else {
                "not a MAT-file (no `MATLAB 5.0 MAT-file` header with its endian mark, and \
                 not HDF5 as version 7.3 is): save it with `save(file, '-v7')` or \
                 `save(file, '-v7.3')`"
                    .into()
            }));
        }
    };
    if text.starts_with("MATLAB 7.3") {
        return Err(fmt(
            "a MAT-file of version 7.3 whose HDF5 part is missing (no HDF5 signature at byte \
             512): the file is cut short or not what its header says"
                .into(),
        ));
    }
    let mut vars = Vec::new();
    let mut pos = 128;
    while data.len() - pos >= 8 {
        let ty = e.u32(&data[pos..]);
        let el = element(data, pos, e, ty != MI_COMPRESSED).map_err(fmt)?;
        let at = pos;
        pos = el.next.min(data.len());
        let (body, head) = match el.ty {
            MI_MATRIX => (Body::Plain(el.data), std::borrow::Cow::Borrowed(el.data)),
            MI_COMPRESSED => {
                // The head of the inflated element: its tag, the array's flags, dimensions
                // and name (a prefix: the data is inflated only for a variable in use).
                let mut scratch = Vec::new();
                let head = inflate(el.data, HEAD_BYTES, &mut scratch)
                    .map_err(|m| fmt(format!("the compressed element at byte {at}: {m}")))?;
                if head.len() < 8 || e.u32(head) != MI_MATRIX {
                    continue;
                }
                (
                    Body::Compressed(el.data),
                    std::borrow::Cow::Owned(head[8..].to_vec()),
                )
            }
            // Subsystem data, text, anything else: not a variable.
            _ => continue,
        };
        let (class, logical, complex, dims, name, _) = match matrix_head(&head, e) {
            Ok(h) => h,
            Err(m) if m == "an empty array element" => continue,
            Err(m) => return Err(fmt(format!("the variable at byte {at}: {m}"))),
        };
        vars.push(Variable {
            name,
            class,
            logical,
            complex,
            dims,
            body,
        });
    }
    Ok((Store::Level5(e), vars))
}

/// The values of a numeric variable (its real part), as f64.
fn values(v: &Variable<'_>, store: &Store, limit: usize) -> Result<Vec<f64>, String> {
    let e = match store {
        Store::Level5(e) => *e,
        Store::Hdf5(file) => return super::mat73::values(file, &v.name, v.elements(), limit),
    };
    let mut all = Vec::new();
    let m: &[u8] = match v.body {
        Body::Hdf5 => return Err("a level-5 file holds no HDF5 dataset".into()),
        Body::Plain(m) => m,
        Body::Compressed(z) => {
            let all = inflate(z, limit as u64 + 1, &mut all)?;
            if all.len() > limit {
                return Err(format!(
                    "it inflates to more than {limit} bytes, the most one variable may hold"
                ));
            }
            element(all, 0, e, false)?.data
        }
    };
    let (_, _, _, _, _, at) = matrix_head(m, e)?;
    let real = element(m, at, e, true)?;
    let w = width(real.ty).ok_or_else(|| {
        format!(
            "its real part is of storage type {}, not a numeric one",
            real.ty
        )
    })?;
    let n = v.elements();
    if real.data.len() != n.saturating_mul(w) {
        return Err(format!(
            "its dimensions say {n} values, its data holds {} bytes of {w}-byte values",
            real.data.len()
        ));
    }
    Ok(real
        .data
        .chunks_exact(w)
        .map(|b| decode(real.ty, b, e))
        .collect())
}

/// The variables a file has, for a message: `a (double 1000×1), b (char 1×4)`.
fn listing(vars: &[Variable<'_>]) -> String {
    if vars.is_empty() {
        return "none".into();
    }
    vars.iter()
        .map(|v| format!("{} ({})", v.name, v.describe()))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Reads a MAT-file recording (see the module docs) of the given column map.
pub fn read_mat(path: &Path, fs: Option<f64>, layout: &CsvLayout) -> Result<Recording, ReadError> {
    let data = std::fs::read(path).map_err(|source| ReadError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_mat(&data, path, fs, layout)
}

/// Parses MAT-file bytes (see [`read_mat`]); `path` only names the source in errors.
pub fn parse_mat(
    data: &[u8],
    path: &Path,
    fs: Option<f64>,
    layout: &CsvLayout,
) -> Result<Recording, ReadError> {
    parse_mat_limited(data, path, fs, layout, MAX_VARIABLE_BYTES)
}

/// [`parse_mat`] with another bound on what one compressed variable may inflate to (the
/// fuzz target's is small).
pub fn parse_mat_limited(
    data: &[u8],
    path: &Path,
    fs: Option<f64>,
    layout: &CsvLayout,
    limit: usize,
) -> Result<Recording, ReadError> {
    check_fs_flag(fs)?;
    let flag = |flag: &'static str, value: String, message: String| ReadError::Flag {
        flag,
        value,
        message,
    };
    layout
        .check()
        .map_err(|m| flag("--column", String::new(), m))?;
    if layout.delimiter.is_some() || layout.decimal.is_some() {
        return Err(flag(
            if layout.delimiter.is_some() {
                "--delimiter"
            } else {
                "--decimal"
            },
            String::new(),
            format!(
                "{}: --delimiter and --decimal are for CSV files; a MAT-file's variables are \
                 named with --column ROLE=NAME",
                path.display()
            ),
        ));
    }
    let fmt = |message: String| ReadError::Format {
        path: path.to_owned(),
        message,
    };
    let (store, vars) = variables(data, &fmt)?;
    let find = |name: &str| vars.iter().find(|v| v.name == name);
    // Each role: the mapped variable (which must be there), else the default name.
    let mut chosen: Vec<(ColumnRole, &Variable<'_>, Option<&ColumnMap>)> = Vec::new();
    for m in &layout.columns {
        let v = find(&m.name).ok_or_else(|| {
            fmt(format!(
                "--column {}={}: no variable `{}`; the file has: {}",
                m.role,
                m.name,
                m.name,
                listing(&vars)
            ))
        })?;
        chosen.push((m.role.clone(), v, Some(m)));
    }
    for v in &vars {
        let Some(role) = default_role(&v.name) else {
            continue;
        };
        let taken = chosen
            .iter()
            .any(|(r, c, _)| *r == role || c.name == v.name);
        if !taken && layout.map_of(&role).is_none() {
            chosen.push((role, v, None));
        }
    }
    if !chosen
        .iter()
        .any(|(r, _, _)| matches!(r, ColumnRole::Accel(_)))
    {
        // A single numeric vector (scalars aside) is the accelerometer.
        let candidates: Vec<&Variable<'_>> = vars
            .iter()
            .filter(|v| v.numeric() && v.is_vector() && v.elements() > 1)
            .filter(|v| !chosen.iter().any(|(_, c, _)| c.name == v.name))
            .collect();
        match candidates.as_slice() {
            [only] => chosen.push((ColumnRole::Accel(String::new()), only, None)),
            _ => {
                return Err(fmt(format!(
                    "no accelerometer: name its variable with --column accel=NAME[:UNIT] \
                     (the file has: {})",
                    listing(&vars)
                )));
            }
        }
    }
    let mut accel = Vec::new();
    let mut time = None;
    let (mut angle_rad, mut tacho_v, mut torque_nm) = (None, None, None);
    let mut len: Option<(usize, String)> = None;
    for (role, v, map) in &chosen {
        let what = format!("variable `{}` ({})", v.name, v.describe());
        if !v.numeric() {
            return Err(fmt(format!(
                "{what}, given as {role}: not a real numeric array; cyclomon reads double, \
                 single, integer or logical vectors"
            )));
        }
        if !v.is_vector() {
            return Err(fmt(format!(
                "{what}, given as {role}: not a vector; a channel is N×1 or 1×N"
            )));
        }
        let n = v.elements();
        match &len {
            Some((m, other)) if *m != n => {
                return Err(fmt(format!(
                    "{what} holds {n} values, variable `{other}` {m}: the channels of a \
                     recording are equally long"
                )));
            }
            None => len = Some((n, v.name.clone())),
            _ => {}
        }
        let mut x = values(v, &store, limit).map_err(|m| fmt(format!("{what}: {m}")))?;
        let bounded = *role != ColumnRole::Time;
        if let Some(i) = x
            .iter()
            .position(|x| !x.is_finite() || (bounded && x.abs() > MAX_ABS_VALUE))
        {
            let bad = x[i];
            return Err(fmt(format!(
                "{what}, value {}: {bad:e} is {}",
                i + 1,
                if bad.is_finite() {
                    format!("larger than ±{MAX_ABS_VALUE:e}, the largest value accepted")
                } else {
                    "not a finite number".into()
                }
            )));
        }
        if let Some(m) = map {
            let f = layout.factor_for(m);
            if f != 1.0 {
                x.iter_mut().for_each(|v| *v *= f);
            }
        }
        match role {
            ColumnRole::Time => time = Some((x, v.name.clone())),
            ColumnRole::Accel(ch) => accel.push(AccelChannel {
                name: ch.clone(),
                values: x,
            }),
            ColumnRole::Angle => angle_rad = Some(x),
            ColumnRole::Tacho => tacho_v = Some(x),
            ColumnRole::Torque => torque_nm = Some(x),
        }
    }
    let n = len.map_or(0, |(n, _)| n);
    if n == 0 {
        return Err(fmt("the channels hold no samples".into()));
    }
    // A scalar given as the rate or start.
    let scalar = |names: &[&str]| -> Result<Option<(f64, String)>, ReadError> {
        let Some(v) = vars.iter().find(|v| names.contains(&v.name.as_str())) else {
            return Ok(None);
        };
        let x = if v.numeric() && v.elements() == 1 {
            values(v, &store, limit)
                .ok()
                .and_then(|x| x.first().copied())
        } else {
            None
        };
        match x {
            Some(x) if x.is_finite() => Ok(Some((x, v.name.clone()))),
            _ => Err(fmt(format!(
                "variable `{}` ({}): a scalar was expected (the {})",
                v.name,
                v.describe(),
                if names[0] == "start_s" {
                    "time of the first sample [s]"
                } else {
                    "sample rate [Hz]"
                }
            ))),
        }
    };
    let (sample_rate_hz, start_s) = match (&time, fs) {
        (Some((t, _)), Some(f)) => (f, t[0]),
        (Some((t, name)), None) => {
            let rate = uniform_rate(t)
                .map_err(|fault| fmt(format!("time variable `{name}`: {}", fault.of_values())))?;
            (rate, t[0])
        }
        (None, f) => {
            let rate = match f {
                Some(f) => f,
                None => match scalar(&["sample_rate_hz", "fs", "Fs", "FS"])? {
                    Some((r, name)) => {
                        if !super::read::rate_ok(r) {
                            return Err(fmt(format!(
                                "variable `{name}` = {r} Hz: allowed {} Hz to {} Hz (or give \
                                 the true rate with --fs)",
                                super::read::MIN_SAMPLE_RATE_HZ,
                                super::read::MAX_SAMPLE_RATE_HZ
                            )));
                        }
                        r
                    }
                    None => {
                        return Err(fmt(format!(
                            "no sample rate: the file has no time vector (`time_s`, or \
                             --column time=NAME) and no `sample_rate_hz` or `fs` scalar; give \
                             it with --fs HZ (the file has: {})",
                            listing(&vars)
                        )));
                    }
                },
            };
            (rate, scalar(&["start_s"])?.map_or(0.0, |(s, _)| s))
        }
    };
    // The roles were chosen in the order maps, then default names: accel channels keep
    // the order of their names in the file for the defaults.
    Ok(Recording {
        sample_rate_hz,
        start_s,
        accel,
        angle_rad,
        tacho_v,
        torque_nm,
    })
}

/// One element: tag, data, padding to 8 bytes.
fn put_element(out: &mut Vec<u8>, ty: u32, data: &[u8]) {
    out.extend_from_slice(&ty.to_le_bytes());
    out.extend_from_slice(&(data.len() as u32).to_le_bytes());
    out.extend_from_slice(data);
    out.resize(out.len().div_ceil(8) * 8, 0);
}

/// One double N×1 variable (`miMATRIX`) of a level-5 file.
fn put_double(out: &mut Vec<u8>, name: &str, values: &[f64]) -> Result<(), String> {
    let n = i32::try_from(values.len()).map_err(|_| {
        format!(
            "`{name}` holds {} values, a MAT-file at most 2^31 − 1",
            values.len()
        )
    })?;
    let mut m = Vec::with_capacity(64 + 8 * values.len());
    put_element(&mut m, MI_UINT32, &[MX_DOUBLE, 0, 0, 0, 0, 0, 0, 0]);
    let mut dims = n.to_le_bytes().to_vec();
    dims.extend_from_slice(&1i32.to_le_bytes());
    put_element(&mut m, MI_INT32, &dims);
    put_element(&mut m, MI_INT8, name.as_bytes());
    let mut body = Vec::with_capacity(8 * values.len());
    for v in values {
        body.extend_from_slice(&v.to_le_bytes());
    }
    put_element(&mut m, MI_DOUBLE, &body);
    let size = u32::try_from(m.len()).map_err(|_| {
        format!(
            "`{name}` needs {} bytes, a MAT-file element at most 4 GiB",
            m.len()
        )
    })?;
    out.extend_from_slice(&MI_MATRIX.to_le_bytes());
    out.extend_from_slice(&size.to_le_bytes());
    out.extend_from_slice(&m);
    Ok(())
}

/// Writes the MAT-file form of a recording (see the module docs) to any writer. Fails
/// (`InvalidInput`) on a channel of 2^31 values or more.
pub fn write_mat_to<W: Write>(rec: &Recording, mut out: W) -> std::io::Result<()> {
    let mut header = format!(
        "MATLAB 5.0 MAT-file, written by cyclomon {}: {} samples at {} Hz",
        env!("CARGO_PKG_VERSION"),
        rec.len(),
        rec.sample_rate_hz
    )
    .into_bytes();
    header.resize(116, b' ');
    header.extend_from_slice(&[0; 8]);
    header.extend_from_slice(&0x0100u16.to_le_bytes());
    header.extend_from_slice(b"IM");
    out.write_all(&header)?;
    let bad = |m: String| std::io::Error::new(std::io::ErrorKind::InvalidInput, m);
    let mut buf = Vec::new();
    put_double(&mut buf, "sample_rate_hz", &[rec.sample_rate_hz]).map_err(bad)?;
    put_double(&mut buf, "start_s", &[rec.start_s]).map_err(bad)?;
    out.write_all(&buf)?;
    let mut cols: Vec<(String, &[f64])> = rec
        .accel
        .iter()
        .map(|c| (c.column_name(), c.values.as_slice()))
        .collect();
    for (name, col) in [
        ("angle_rad", &rec.angle_rad),
        ("tacho_v", &rec.tacho_v),
        ("torque_nm", &rec.torque_nm),
    ] {
        if let Some(v) = col {
            cols.push((name.to_owned(), v));
        }
    }
    for (name, v) in cols {
        buf.clear();
        put_double(&mut buf, &name, v).map_err(bad)?;
        out.write_all(&buf)?;
    }
    out.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::{Classify, ExitCode};

    /// A level-5 header, little- or big-endian.
    fn header(big: bool) -> Vec<u8> {
        let mut h = b"MATLAB 5.0 MAT-file, test".to_vec();
        h.resize(124, b' ');
        if big {
            h.extend_from_slice(&[0x01, 0x00]);
            h.extend_from_slice(b"MI");
        } else {
            h.extend_from_slice(&[0x00, 0x01]);
            h.extend_from_slice(b"IM");
        }
        h
    }

    /// A big-endian element (the writer writes little-endian only).
    fn be_element(out: &mut Vec<u8>, ty: u32, data: &[u8]) {
        out.extend_from_slice(&ty.to_be_bytes());
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        out.extend_from_slice(data);
        out.resize(out.len().div_ceil(8) * 8, 0);
    }

    /// A little-endian array of any class, storage type and dimensions.
    fn array(class: u8, flags: u32, dims: &[i32], name: &str, ty: u32, data: &[u8]) -> Vec<u8> {
        let mut m = Vec::new();
        let f = u32::from(class) | flags;
        let mut fl = f.to_le_bytes().to_vec();
        fl.extend_from_slice(&[0; 4]);
        put_element(&mut m, MI_UINT32, &fl);
        let d: Vec<u8> = dims.iter().flat_map(|d| d.to_le_bytes()).collect();
        put_element(&mut m, MI_INT32, &d);
        // The small form for a short name, as MATLAB writes it.
        if name.len() <= 4 {
            m.extend_from_slice(&(MI_INT8 | ((name.len() as u32) << 16)).to_le_bytes());
            let mut n = name.as_bytes().to_vec();
            n.resize(4, 0);
            m.extend_from_slice(&n);
        } else {
            put_element(&mut m, MI_INT8, name.as_bytes());
        }
        if !data.is_empty() || ty != 0 {
            put_element(&mut m, ty, data);
        }
        let mut out = Vec::new();
        put_element(&mut out, MI_MATRIX, &m);
        out
    }

    fn compressed(element: &[u8]) -> Vec<u8> {
        let mut z = flate2::write::ZlibEncoder::new(Vec::new(), flate2::Compression::default());
        z.write_all(element).unwrap();
        let z = z.finish().unwrap();
        let mut out = MI_COMPRESSED.to_le_bytes().to_vec();
        out.extend_from_slice(&(z.len() as u32).to_le_bytes());
        out.extend_from_slice(&z);
        out
    }

    fn layout(cols: &[&str]) -> CsvLayout {
        CsvLayout {
            columns: cols.iter().map(|c| c.parse().unwrap()).collect(),
            ..CsvLayout::default()
        }
    }

    fn parse(bytes: &[u8], fs: Option<f64>, cols: &[&str]) -> Result<Recording, ReadError> {
        parse_mat(bytes, Path::new("r.mat"), fs, &layout(cols))
    }

    fn doubles(v: &[f64]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn written_recordings_read_back_exactly() {
        let rec = Recording {
            sample_rate_hz: 2000.0,
            start_s: 1.5,
            accel: vec![
                AccelChannel {
                    name: "a".into(),
                    values: vec![0.1, -2.5e-7, 3.0],
                },
                AccelChannel {
                    name: "b".into(),
                    values: vec![1.0, 2.0, 1e11],
                },
            ],
            angle_rad: Some(vec![0.0, 7.0, 14.123456789012345]),
            tacho_v: None,
            torque_nm: Some(vec![20.0; 3]),
        };
        let mut bytes = Vec::new();
        write_mat_to(&rec, &mut bytes).unwrap();
        assert_eq!(parse(&bytes, None, &[]).unwrap(), rec);
        // --fs overrides the file's rate.
        assert_eq!(
            parse(&bytes, Some(100.0), &[]).unwrap().sample_rate_hz,
            100.0
        );
    }

    #[test]
    fn storage_types_classes_and_compression_convert() {
        // A double array stored as miUINT8 (MATLAB's own saving), an int16 in a compressed
        // element, a single vector of a 1×N shape, and a time vector in ms.
        let mut f = header(false);
        f.extend(array(
            MX_DOUBLE,
            0,
            &[3, 1],
            "Data1",
            MI_UINT8,
            &[1, 2, 250],
        ));
        f.extend(compressed(&array(
            10,
            0,
            &[1, 3],
            "Enc",
            MI_INT16,
            &[0, 0, 0x00, 0x04, 0x00, 0x08],
        )));
        let t: Vec<u8> = [0.0f32, 0.5, 1.0]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        f.extend(array(7, 0, &[1, 3], "t", MI_SINGLE, &t));
        let r = parse(
            &f,
            None,
            &["accel=Data1:g", "angle=Enc:counts:4096", "time=t:ms"],
        )
        .unwrap();
        let g = crate::io::layout::STANDARD_GRAVITY;
        assert_eq!(r.accel[0].values, [g, 2.0 * g, 250.0 * g]);
        let a = r.angle_rad.unwrap();
        assert!((a[1] - std::f64::consts::PI / 2.0).abs() < 1e-15, "{a:?}");
        assert!((r.sample_rate_hz - 2000.0).abs() < 1e-9);
        assert_eq!(r.start_s, 0.0);
        // A big-endian file, the single vector read as the accelerometer, --fs.
        let mut b = header(true);
        let mut m = Vec::new();
        be_element(&mut m, MI_UINT32, &[0, 0, 0, MX_DOUBLE, 0, 0, 0, 0]);
        be_element(&mut m, MI_INT32, &[0, 0, 0, 2, 0, 0, 0, 1]);
        be_element(&mut m, MI_INT8, b"x");
        be_element(
            &mut m,
            MI_DOUBLE,
            &[0.25f64.to_be_bytes(), (-4.0f64).to_be_bytes()].concat(),
        );
        be_element(&mut b, MI_MATRIX, &m);
        let r = parse(&b, Some(10.0), &[]).unwrap();
        assert_eq!(r.accel[0].values, [0.25, -4.0]);
        assert_eq!(r.sample_rate_hz, 10.0);
    }

    #[test]
    fn a_scalar_fs_gives_the_rate_and_scalars_are_no_channel() {
        let mut f = header(false);
        f.extend(array(
            MX_DOUBLE,
            0,
            &[1, 1],
            "Fs",
            MI_DOUBLE,
            &doubles(&[25600.0]),
        ));
        f.extend(array(
            MX_DOUBLE,
            0,
            &[4, 1],
            "vib",
            MI_DOUBLE,
            &doubles(&[1.0, 2.0, 3.0, 4.0]),
        ));
        let r = parse(&f, None, &[]).unwrap();
        assert_eq!(r.sample_rate_hz, 25600.0);
        assert_eq!(r.accel[0].values, [1.0, 2.0, 3.0, 4.0]);
    }

    #[test]
    fn errors_name_the_variable() {
        let mut f = header(false);
        f.extend(array(
            MX_DOUBLE,
            0,
            &[3, 1],
            "Data1",
            MI_DOUBLE,
            &doubles(&[1.0, 2.0, 3.0]),
        ));
        f.extend(array(
            4,
            0,
            &[1, 2],
            "note",
            MI_UTF8 - 12,
            &[b'h', 0, b'i', 0],
        ));
        f.extend(array(
            MX_DOUBLE,
            0,
            &[2, 2],
            "M",
            MI_DOUBLE,
            &doubles(&[1.0; 4]),
        ));
        f.extend(array(
            MX_DOUBLE,
            0x0800,
            &[3, 1],
            "Z",
            MI_DOUBLE,
            &doubles(&[1.0; 3]),
        ));
        f.extend(array(
            MX_DOUBLE,
            0,
            &[2, 1],
            "short",
            MI_DOUBLE,
            &doubles(&[1.0; 2]),
        ));
        let err = |cols: &[&str], fs: Option<f64>| {
            let e = parse(&f, fs, cols).unwrap_err();
            (e.exit_code(), e.to_string())
        };
        let (code, m) = err(&["accel=Data2"], Some(10.0));
        assert_eq!(code, ExitCode::DataErr);
        assert!(
            m.contains("--column accel=Data2: no variable `Data2`; the file has: Data1 (double 3×1), note (char array 1×2)"),
            "{m}"
        );
        let (code, m) = err(&["accel=note"], Some(10.0));
        assert_eq!(code, ExitCode::DataErr);
        assert!(
            m.contains("variable `note` (char array 1×2), given as accel: not a real numeric"),
            "{m}"
        );
        let (_, m) = err(&["accel=M"], Some(10.0));
        assert!(
            m.contains("`M` (double 2×2)") && m.contains("not a vector"),
            "{m}"
        );
        let (_, m) = err(&["accel=Z"], Some(10.0));
        assert!(m.contains("`Z` (complex double 3×1)"), "{m}");
        let (_, m) = err(&["accel=Data1", "torque=short"], Some(10.0));
        assert!(
            m.contains("`short` (double 2×1) holds 2 values, variable `Data1` 3"),
            "{m}"
        );
        let (_, m) = err(&[], Some(10.0));
        assert!(
            m.contains("no accelerometer") && m.contains("--column accel=NAME"),
            "{m}"
        );
        let (code, m) = err(&["accel=Data1"], None);
        assert_eq!(code, ExitCode::DataErr);
        assert!(m.contains("no sample rate") && m.contains("--fs"), "{m}");
        // Usage errors: CSV flags, a bad --fs.
        let l = CsvLayout {
            delimiter: Some(b';'),
            ..layout(&["accel=Data1"])
        };
        let e = parse_mat(&f, Path::new("r.mat"), Some(10.0), &l).unwrap_err();
        assert_eq!(e.exit_code(), ExitCode::Usage);
        assert!(e.to_string().contains("for CSV files"), "{e}");
        assert_eq!(err(&["accel=Data1"], Some(0.0)).0, ExitCode::Usage);
    }

    #[test]
    fn bad_files_are_refused_with_a_reason() {
        let e = |b: &[u8]| parse(b, Some(10.0), &[]).unwrap_err().to_string();
        assert!(e(b"short").contains("128-byte header"));
        let mut h73 = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, HDF5 schema 1.00".to_vec();
        h73.resize(128, b' ');
        assert!(
            e(&h73).contains("version 7.3 whose HDF5 part is missing"),
            "{}",
            e(&h73)
        );
        let mut f = header(false);
        f.extend(array(
            MX_DOUBLE,
            0,
            &[3, 1],
            "x",
            MI_DOUBLE,
            &doubles(&[1.0, 2.0, 3.0]),
        ));
        let cut = &f[..f.len() - 5];
        assert!(e(cut).contains("truncated"), "{}", e(cut));
        // Dimensions that claim more values than the data holds.
        let mut g = header(false);
        g.extend(array(
            MX_DOUBLE,
            0,
            &[1 << 30, 4],
            "x",
            MI_DOUBLE,
            &doubles(&[1.0]),
        ));
        let m = parse(&g, Some(10.0), &["accel=x"]).unwrap_err().to_string();
        assert!(m.contains("not a vector"), "{m}");
        let mut g = header(false);
        g.extend(array(
            MX_DOUBLE,
            0,
            &[1 << 30, 1],
            "x",
            MI_DOUBLE,
            &doubles(&[1.0]),
        ));
        let m = parse(&g, Some(10.0), &["accel=x"]).unwrap_err().to_string();
        assert!(m.contains("dimensions say 1073741824 values"), "{m}");
        // A non-finite value is named by its index.
        let mut g = header(false);
        g.extend(array(
            MX_DOUBLE,
            0,
            &[2, 1],
            "x",
            MI_DOUBLE,
            &doubles(&[1.0, f64::NAN]),
        ));
        let m = parse(&g, Some(10.0), &[]).unwrap_err().to_string();
        assert!(
            m.contains("`x` (double 2×1), value 2") && m.contains("finite"),
            "{m}"
        );
        // A compressed variable that inflates past the bound.
        let mut g = header(false);
        g.extend(compressed(&array(
            MX_DOUBLE,
            0,
            &[4096, 1],
            "x",
            MI_DOUBLE,
            &doubles(&[0.0; 4096]),
        )));
        let m = parse_mat_limited(
            &g,
            Path::new("r.mat"),
            Some(10.0),
            &CsvLayout::default(),
            1000,
        )
        .unwrap_err()
        .to_string();
        assert!(m.contains("more than 1000 bytes"), "{m}");
        assert!(parse(&g, Some(10.0), &[]).is_ok());
    }

    /// A version 7.3 file as MATLAB lays it out (512-byte header, `MATLAB_class`, N×1
    /// columns stored as HDF5 `[1, N]`), written by the HDF5 crate's own MAT writer.
    fn mat73(deflate: bool, fill: impl FnOnce(&mut hdf5_pure::mat::MatBuilder)) -> Vec<u8> {
        use hdf5_pure::mat::{Compression, MatBuilder, Options};
        let mut o = Options::default();
        if deflate {
            o.compression = Compression::Deflate {
                level: 6,
                shuffle: true,
            };
            // The crate's chunked layout needs the HDF5 1.10 format (MATLAB R2021b on).
            o.libver = hdf5_pure::LibVer::V110;
        }
        let mut b = MatBuilder::new(o);
        fill(&mut b);
        b.finish().unwrap()
    }

    #[test]
    fn version_7_3_files_read_as_level_5_ones() {
        let n = 5000;
        let accel: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin() * 3.5e-3).collect();
        let angle: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3 + 0.1).collect();
        let torque: Vec<f32> = (0..n).map(|i| 9.0 + (i % 7) as f32 * 0.25).collect();
        for deflate in [false, true] {
            let bytes = mat73(deflate, |b| {
                b.write_f64("accel_m_s2", &[n, 1], &accel).unwrap();
                b.write_f64("angle_rad", &[1, n], &angle).unwrap();
                b.write_f32("torque_nm", &[n, 1], &torque).unwrap();
                b.write_scalar_f64("sample_rate_hz", 2000.0).unwrap();
                b.write_scalar_f64("start_s", 1.5).unwrap();
                b.write_char("note", "run 7").unwrap();
            });
            assert!(bytes.starts_with(b"MATLAB 7.3 MAT-file"));
            let r = parse(&bytes, None, &[]).unwrap();
            assert_eq!(r.sample_rate_hz, 2000.0);
            assert_eq!(r.start_s, 1.5);
            assert_eq!(r.accel.len(), 1);
            // Doubles bit for bit, singles converted exactly.
            assert_eq!(r.accel[0].values, accel, "deflate {deflate}");
            assert_eq!(r.angle_rad.as_deref(), Some(angle.as_slice()));
            let t: Vec<f64> = torque.iter().map(|&x| f64::from(x)).collect();
            assert_eq!(r.torque_nm.as_deref(), Some(t.as_slice()));
            // Chosen by name, with a unit, as for level 5.
            let g = parse(&bytes, None, &["accel=angle_rad:g"]).unwrap();
            assert_eq!(g.accel[0].values[1], angle[1] * 9.80665);
        }
    }

    #[test]
    fn version_7_3_errors_name_the_variable() {
        let bytes = mat73(false, |b| {
            b.write_f64("Data1", &[4, 1], &[1.0, 2.0, 3.0, 4.0])
                .unwrap();
            b.write_f64("M", &[2, 3], &[0.0; 6]).unwrap();
            b.write_char("label", "pump").unwrap();
            b.write_i16("counts", &[1, 4], &[1, 2, 3, 4]).unwrap();
            b.struct_("meta", |s| {
                s.write_scalar_f64("fs", 10.0)?;
                Ok(())
            })
            .unwrap();
        });
        let e = |cols: &[&str]| parse(&bytes, Some(10.0), cols).unwrap_err().to_string();
        let m = e(&["accel=nope"]);
        assert!(m.contains("no variable `nope`"), "{m}");
        for listed in [
            "Data1 (double 4×1)",
            "M (double 2×3)",
            "label (char array 1×4)",
            "counts (int16 1×4)",
            "meta (struct 1×1)",
        ] {
            assert!(m.contains(listed), "{listed} not in: {m}");
        }
        assert!(e(&["accel=label"]).contains("not a real numeric array"));
        assert!(e(&["accel=meta"]).contains("not a real numeric array"));
        assert!(e(&["accel=M"]).contains("not a vector"));
        // Two numeric vectors: no single one to take as the accelerometer.
        assert!(e(&[]).contains("no accelerometer"), "{}", e(&[]));
        let r = parse(&bytes, Some(10.0), &["accel=counts"]).unwrap();
        assert_eq!(r.accel[0].values, [1.0, 2.0, 3.0, 4.0]);
        // A v7.3 header whose HDF5 part is cut off.
        let m = parse(&bytes[..600], Some(10.0), &[])
            .unwrap_err()
            .to_string();
        assert!(m.contains("r.mat"), "{m}");
    }

    #[test]
    fn a_plain_hdf5_file_reads_its_single_vector() {
        let mut b = hdf5_pure::FileBuilder::new();
        b.create_dataset("Ch1")
            .with_f64_data(&[0.5, -0.25, 0.125])
            .with_shape(&[3]);
        let bytes = b.finish().unwrap();
        let r = parse(&bytes, Some(100.0), &[]).unwrap();
        assert_eq!(r.accel[0].values, [0.5, -0.25, 0.125]);
        assert_eq!(r.sample_rate_hz, 100.0);
    }
}
