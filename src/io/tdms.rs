//! NI TDMS files (what LabVIEW, DIAdem, NI FlexLogger and npTDMS write), read into a
//! [`Recording`] and written by `cyclomon simulate --out x.tdms`.
//!
//! No crate is used: the one Rust TDMS crate (`tdms` 0.3) calls itself a work in
//! progress, decodes little more than one data type, has interleaved data untested and
//! cannot write, so this is a reader of NI's published format of its own, bounded by the
//! bytes present like the other readers.
//!
//! **The format.** A file is a sequence of segments. Each opens with a 28-byte lead-in:
//! the tag `TDSm`, the table-of-contents mask (`kTocMetaData` 1<<1, `kTocNewObjList` 1<<2,
//! `kTocRawData` 1<<3, `kTocInterleavedData` 1<<5, `kTocBigEndian` 1<<6,
//! `kTocDAQmxRawData` 1<<7), the version (4712 or 4713), the length of the rest of the
//! segment and the offset of its raw data (both u64, counted from the end of the
//! lead-in). The metadata lists objects by path (`/`, `/'group'`, `/'group'/'channel'`, a
//! `'` inside a name doubled) with a raw data index (data type, dimension 1, values per
//! chunk; `0` for "as in the previous segment", all ones for "no data here") and
//! properties. Without `kTocNewObjList` a segment's objects are the previous segment's,
//! updated by its metadata; without `kTocMetaData` they are the previous segment's as
//! they were. The raw data is a whole number of chunks, each holding every object's
//! values in list order: contiguous (all of one channel, then the next) or, with
//! `kTocInterleavedData`, one value of each channel in turn.
//!
//! **Reading** ([`parse_tdms`]): little-endian files; channels of `i8` … `u64`, `f32`,
//! `f64` (also "with unit") and booleans convert to f64 and become channels of the
//! recording; strings, timestamps, complex and extended floats may be in the file but
//! are not a channel. Channels are chosen by the column map of [`CsvLayout`] as
//! `--column accel=GROUP/CHANNEL[:UNIT]`, or by the channel's name alone when no other
//! group has one of that name; a role without a map takes the channel of its default
//! name (`time_s`, `accel_m_s2`, `accel_<ch>_m_s2`, `angle_rad`, `tacho_v`,
//! `torque_nm`) when it is unique; a file whose accelerometer is not named so but holds
//! a single numeric channel reads it as the accelerometer. A map without a unit takes
//! the channel's `unit_string` property when it is a unit of the role (`g`, `m/s^2`,
//! `mV`, `deg`, …). The sample rate is `--fs`, else the time channel's, else
//! 1 / `wf_increment` of the chosen channels (which must agree); the first sample's
//! time is the time channel's first value, else `wf_start_offset`, else 0.
//!
//! Errors name the file and the channel (exit 65): a group or channel that is not
//! there (the message lists the file's channels with their type and length), a channel
//! that is not numeric, channels of different lengths, a value that is not finite or
//! larger than ±10¹², no sample rate (give `--fs`), a segment that says it holds more
//! than the file does (a truncated file, or one its writer never closed), big-endian
//! and DAQmx raw data (export the scaled channels instead). `--delimiter`, `--decimal`
//! and `--channels` on a TDMS file are usage errors (exit 64).
//!
//! **Writing** ([`write_tdms_to`]): one segment, version 4713, contiguous data, one
//! group `cyclomon` with one `f64` channel per signal under its CSV name (`accel_m_s2`
//! or `accel_<ch>_m_s2`, `angle_rad`, `tacho_v`, `torque_nm`), each with the properties
//! `wf_increment` (1/fs), `wf_start_offset` (the first sample's time), `wf_samples` and
//! `unit_string` (`m/s^2`, `rad`, `V`, `N·m`). Doubles are written as they are, so a
//! recording round-trips exactly.

use std::collections::HashMap;
use std::io::Write;
use std::path::Path;

use super::layout::{ColumnMap, ColumnRole, CsvLayout, Unit};
use super::read::{MAX_ABS_VALUE, ReadError, check_fs_flag, default_role, rate_ok, uniform_rate};
use super::recording::{AccelChannel, Recording};

const LEAD_IN: usize = 28;
const TOC_META_DATA: u32 = 1 << 1;
const TOC_NEW_OBJ_LIST: u32 = 1 << 2;
const TOC_RAW_DATA: u32 = 1 << 3;
const TOC_INTERLEAVED: u32 = 1 << 5;
const TOC_BIG_ENDIAN: u32 = 1 << 6;
const TOC_DAQMX: u32 = 1 << 7;
/// Raw data index values with a meaning of their own.
const NO_RAW_DATA: u32 = 0xFFFF_FFFF;
const SAME_AS_BEFORE: u32 = 0;
const DAQMX_FORMAT_SCALER: u32 = 0x1269;
const DAQMX_DIGITAL_SCALER: u32 = 0x126A;

const TDS_STRING: u32 = 0x20;
const TDS_DOUBLE: u32 = 10;
const TDS_I32: u32 = 3;

/// A TDMS data type: its name, its size in bytes (`None`: variable, strings), and
/// whether it converts to a number.
fn data_type(code: u32) -> Option<(&'static str, Option<usize>, bool)> {
    Some(match code {
        0 => ("void", Some(0), false),
        1 => ("i8", Some(1), true),
        2 => ("i16", Some(2), true),
        3 => ("i32", Some(4), true),
        4 => ("i64", Some(8), true),
        5 => ("u8", Some(1), true),
        6 => ("u16", Some(2), true),
        7 => ("u32", Some(4), true),
        8 => ("u64", Some(8), true),
        9 | 0x19 => ("f32", Some(4), true),
        10 | 0x1A => ("f64", Some(8), true),
        11 | 0x1B => ("extended float", Some(16), false),
        TDS_STRING => ("string", None, false),
        0x21 => ("boolean", Some(1), true),
        0x44 => ("timestamp", Some(16), false),
        0x08_000C => ("complex f32", Some(8), false),
        0x10_000D => ("complex f64", Some(16), false),
        _ => return None,
    })
}

/// A little-endian value of `code` at the start of `b` (which holds its size).
fn decode(code: u32, b: &[u8]) -> f64 {
    let a2 = || [b[0], b[1]];
    let a4 = || [b[0], b[1], b[2], b[3]];
    let a8 = || [b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]];
    match code {
        1 => f64::from(b[0] as i8),
        2 => f64::from(i16::from_le_bytes(a2())),
        3 => f64::from(i32::from_le_bytes(a4())),
        4 => i64::from_le_bytes(a8()) as f64,
        5 | 0x21 => f64::from(b[0]),
        6 => f64::from(u16::from_le_bytes(a2())),
        7 => f64::from(u32::from_le_bytes(a4())),
        8 => u64::from_le_bytes(a8()) as f64,
        9 | 0x19 => f64::from(f32::from_le_bytes(a4())),
        10 | 0x1A => f64::from_le_bytes(a8()),
        _ => f64::NAN,
    }
}

/// A bounded little-endian cursor over one part of the file.
struct Cursor<'a> {
    b: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.b.len())
            .ok_or_else(|| {
                format!(
                    "the metadata ends after {} bytes where {n} more are needed",
                    self.pos
                )
            })?;
        let s = &self.b[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u32(&mut self) -> Result<u32, String> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Result<u64, String> {
        let b = self.take(8)?;
        Ok(u64::from_le_bytes([
            b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7],
        ]))
    }
    fn string(&mut self) -> Result<String, String> {
        let n = self.u32()? as usize;
        let b = self.take(n)?;
        String::from_utf8(b.to_vec()).map_err(|_| "a name or string is not UTF-8".to_string())
    }
}

/// A property value, as far as cyclomon uses it.
#[derive(Debug, Clone, PartialEq)]
enum Property {
    Number(f64),
    Text(String),
    Other,
}

/// Where the values of one object lie in the file: `count` values from `start`, each
/// `stride` bytes after the one before.
#[derive(Debug, Clone, Copy)]
struct Piece {
    start: usize,
    count: usize,
    stride: usize,
}

/// A raw data index: the data type, values per chunk, and bytes per chunk.
#[derive(Debug, Clone, Copy, PartialEq)]
struct RawIndex {
    code: u32,
    count: usize,
    bytes: usize,
}

/// One object of the file (root, group or channel), across all its segments.
#[derive(Debug, Default)]
struct Object {
    path: String,
    group: Option<String>,
    channel: Option<String>,
    properties: Vec<(String, Property)>,
    /// The type of its raw data (the first index's; a change of type is an error).
    code: Option<u32>,
    index: Option<RawIndex>,
    pieces: Vec<Piece>,
    values: usize,
}

impl Object {
    fn property(&self, name: &str) -> Option<&Property> {
        self.properties
            .iter()
            .rev()
            .find(|(n, _)| n == name)
            .map(|(_, p)| p)
    }

    fn number(&self, name: &str) -> Option<f64> {
        match self.property(name)? {
            Property::Number(x) => Some(*x),
            _ => None,
        }
    }

    fn type_name(&self) -> &'static str {
        self.code
            .and_then(data_type)
            .map_or("no data", |(name, _, _)| name)
    }

    fn numeric(&self) -> bool {
        self.code.and_then(data_type).is_some_and(|(_, _, n)| n)
    }

    /// `group/channel`, as `--column` names it.
    fn full_name(&self) -> String {
        format!(
            "{}/{}",
            self.group.as_deref().unwrap_or(""),
            self.channel.as_deref().unwrap_or("")
        )
    }

    fn describe(&self) -> String {
        format!(
            "{} ({} × {})",
            self.full_name(),
            self.type_name(),
            self.values
        )
    }
}

/// The names of an object path: `/` (root), `/'g'` (group) or `/'g'/'c'` (channel).
fn split_path(path: &str) -> Result<Vec<String>, String> {
    let bad = || format!("object path `{path}` is not of the form /'group'/'channel'");
    let mut names = Vec::new();
    let b = path.as_bytes();
    if path == "/" {
        return Ok(names);
    }
    let mut i = 0;
    while i < b.len() {
        if b[i] != b'/' || b.get(i + 1) != Some(&b'\'') {
            return Err(bad());
        }
        i += 2;
        let mut name = Vec::new();
        loop {
            match b.get(i) {
                None => return Err(bad()),
                Some(b'\'') if b.get(i + 1) == Some(&b'\'') => {
                    name.push(b'\'');
                    i += 2;
                }
                Some(b'\'') => {
                    i += 1;
                    break;
                }
                Some(&c) => {
                    name.push(c);
                    i += 1;
                }
            }
        }
        names.push(String::from_utf8(name).map_err(|_| bad())?);
    }
    if names.len() > 2 {
        return Err(bad());
    }
    Ok(names)
}

/// A property's value; `None` for a type of unknown size.
fn property_value(c: &mut Cursor<'_>, code: u32) -> Result<Property, String> {
    if code == TDS_STRING {
        return Ok(Property::Text(c.string()?));
    }
    let (_, size, numeric) = data_type(code).ok_or_else(|| {
        format!("a property of data type {code:#x}, which is not a TDMS type the reader knows")
    })?;
    let size = size.unwrap_or(0);
    let b = c.take(size)?;
    Ok(if numeric {
        Property::Number(decode(code, b))
    } else {
        Property::Other
    })
}

/// Every object of a TDMS file, with where its values are (see the module docs).
fn objects(data: &[u8]) -> Result<Vec<Object>, String> {
    let mut objects: Vec<Object> = Vec::new();
    let mut by_path: HashMap<String, usize> = HashMap::new();
    // The objects with raw data in the current segment, in order.
    let mut active: Vec<usize> = Vec::new();
    let mut pos = 0usize;
    let mut segment = 0usize;
    if data.len() < 4 || &data[..4] != b"TDSm" {
        return Err("not a TDMS file (it does not begin with `TDSm`)".into());
    }
    while pos < data.len() {
        segment += 1;
        let at = |m: String| format!("segment {segment} (byte {pos}): {m}");
        if data.len() - pos < LEAD_IN {
            return Err(at(format!(
                "the lead-in needs {LEAD_IN} bytes, the file holds {}: the file is truncated",
                data.len() - pos
            )));
        }
        let mut lead = Cursor {
            b: &data[pos..pos + LEAD_IN],
            pos: 0,
        };
        let tag = lead.take(4)?;
        if tag != b"TDSm" {
            return Err(at(
                "no `TDSm` lead-in where the previous segment ends: the file is damaged".into(),
            ));
        }
        let toc = lead.u32()?;
        let version = lead.u32()?;
        let next = lead.u64()?;
        let raw_offset = lead.u64()?;
        if toc & TOC_BIG_ENDIAN != 0 {
            return Err(at(
                "big-endian data, which cyclomon does not read; save the file little-endian".into(),
            ));
        }
        if toc & TOC_DAQMX != 0 {
            return Err(at(
                "DAQmx raw data, which cyclomon does not read; export the \
                 channels as scaled data (e.g. DAQmx logging mode \"log and read\", or save \
                 a copy from DIAdem or npTDMS)"
                    .into(),
            ));
        }
        if version != 4712 && version != 4713 {
            return Err(at(format!(
                "version {version}; cyclomon reads TDMS versions 4712 and 4713"
            )));
        }
        let body = pos + LEAD_IN;
        let held = data.len() - body;
        if next == u64::MAX {
            return Err(at(
                "the segment's length was never written (its writer did not close the \
                 file): the file is truncated"
                    .into(),
            ));
        }
        let len = usize::try_from(next)
            .ok()
            .filter(|&n| n <= held)
            .ok_or_else(|| {
                at(format!(
                    "says it holds {next} bytes after its lead-in, the file {held}: the file \
                     is truncated"
                ))
            })?;
        let raw_offset = usize::try_from(raw_offset)
            .ok()
            .filter(|&r| r <= len)
            .ok_or_else(|| {
                at(format!(
                    "its raw data offset {raw_offset} lies beyond its end ({len} bytes)"
                ))
            })?;
        if toc & TOC_NEW_OBJ_LIST != 0 {
            active.clear();
        }
        if toc & TOC_META_DATA != 0 {
            let mut c = Cursor {
                b: &data[body..body + raw_offset],
                pos: 0,
            };
            let n = c.u32().map_err(at)?;
            for _ in 0..n {
                let path = c.string().map_err(at)?;
                let k = match by_path.get(&path) {
                    Some(&k) => k,
                    None => {
                        let names = split_path(&path).map_err(at)?;
                        objects.push(Object {
                            path: path.clone(),
                            group: names.first().cloned(),
                            channel: names.get(1).cloned(),
                            ..Object::default()
                        });
                        by_path.insert(path.clone(), objects.len() - 1);
                        objects.len() - 1
                    }
                };
                let index = c.u32().map_err(at)?;
                match index {
                    NO_RAW_DATA => active.retain(|&a| a != k),
                    DAQMX_FORMAT_SCALER | DAQMX_DIGITAL_SCALER => {
                        return Err(at(format!(
                            "channel {}: DAQmx raw data, which cyclomon does not read; export \
                             the channels as scaled data",
                            objects[k].full_name()
                        )));
                    }
                    SAME_AS_BEFORE => {
                        if objects[k].index.is_none() {
                            return Err(at(format!(
                                "object `{path}` reuses a raw data index it never had"
                            )));
                        }
                        if !active.contains(&k) {
                            active.push(k);
                        }
                    }
                    _ => {
                        let code = c.u32().map_err(at)?;
                        let dim = c.u32().map_err(at)?;
                        let count = c.u64().map_err(at)?;
                        let (name, size, _) = data_type(code).ok_or_else(|| {
                            at(format!(
                                "object `{path}` has data of type {code:#x}, which is not a \
                                 TDMS type the reader knows"
                            ))
                        })?;
                        if dim != 1 {
                            return Err(at(format!(
                                "object `{path}`: array dimension {dim}; TDMS has 1 only"
                            )));
                        }
                        let count = usize::try_from(count).ok().filter(|&n| n <= data.len());
                        let count = count.ok_or_else(|| {
                            at(format!(
                                "object `{path}` claims more values than the file has bytes"
                            ))
                        })?;
                        let bytes = match size {
                            Some(s) => count * s,
                            None => {
                                let total = c.u64().map_err(at)?;
                                usize::try_from(total)
                                    .ok()
                                    .filter(|&t| t <= data.len())
                                    .ok_or_else(|| {
                                        at(format!(
                                            "object `{path}` claims more bytes than the file has"
                                        ))
                                    })?
                            }
                        };
                        if let Some(old) = objects[k].code
                            && old != code
                            && objects[k].values != 0
                        {
                            return Err(at(format!(
                                "channel {} changes its data type from {} to {name}",
                                objects[k].full_name(),
                                objects[k].type_name()
                            )));
                        }
                        objects[k].code = Some(code);
                        objects[k].index = Some(RawIndex { code, count, bytes });
                        if !active.contains(&k) {
                            active.push(k);
                        }
                    }
                }
                let props = c.u32().map_err(at)?;
                for _ in 0..props {
                    let name = c.string().map_err(at)?;
                    let code = c.u32().map_err(at)?;
                    let value = property_value(&mut c, code)
                        .map_err(|m| at(format!("object `{path}`, property `{name}`: {m}")))?;
                    objects[k].properties.push((name, value));
                }
            }
        }
        if toc & TOC_RAW_DATA != 0 && !active.is_empty() {
            let raw = &data[body + raw_offset..body + len];
            let chunk: usize = active
                .iter()
                .map(|&k| objects[k].index.map_or(0, |i| i.bytes))
                .sum();
            if chunk > 0 {
                if raw.len() % chunk != 0 {
                    return Err(at(format!(
                        "its raw data is {} bytes, not a whole number of chunks of {chunk} \
                         bytes: the segment is truncated",
                        raw.len()
                    )));
                }
                let chunks = raw.len() / chunk;
                let interleaved = toc & TOC_INTERLEAVED != 0;
                if interleaved {
                    let first = objects[active[0]].index.map_or(0, |i| i.count);
                    for &k in &active {
                        let i = objects[k].index.unwrap_or(RawIndex {
                            code: 0,
                            count: 0,
                            bytes: 0,
                        });
                        if i.code == TDS_STRING || i.count != first {
                            return Err(at(format!(
                                "interleaved channel {} holds {} values of {} a chunk where \
                                 the first holds {first}: interleaved data must be of fixed \
                                 size and equal counts",
                                objects[k].full_name(),
                                i.count,
                                objects[k].type_name()
                            )));
                        }
                    }
                }
                let row: usize = if interleaved {
                    active
                        .iter()
                        .map(|&k| objects[k].index.map_or(0, |i| i.bytes / i.count.max(1)))
                        .sum()
                } else {
                    0
                };
                for ch in 0..chunks {
                    let mut off = body + raw_offset + ch * chunk;
                    for &k in &active {
                        let Some(i) = objects[k].index else { continue };
                        let size = data_type(i.code).and_then(|t| t.1);
                        let piece = match (interleaved, size) {
                            (true, Some(s)) => {
                                let p = Piece {
                                    start: off,
                                    count: i.count,
                                    stride: row,
                                };
                                off += s;
                                p
                            }
                            (false, Some(s)) => {
                                let p = Piece {
                                    start: off,
                                    count: i.count,
                                    stride: s,
                                };
                                off += i.bytes;
                                p
                            }
                            // Strings are never a channel: their values are skipped.
                            (_, None) => {
                                off += i.bytes;
                                objects[k].values += i.count;
                                continue;
                            }
                        };
                        objects[k].values += piece.count;
                        objects[k].pieces.push(piece);
                    }
                }
            }
        }
        pos = body + len;
    }
    Ok(objects)
}

/// The values of a numeric channel.
fn values(o: &Object, data: &[u8]) -> Vec<f64> {
    let code = o.code.unwrap_or(TDS_DOUBLE);
    let size = data_type(code).and_then(|t| t.1).unwrap_or(8);
    let mut out = Vec::with_capacity(o.values);
    for p in &o.pieces {
        // Bounded when the pieces were laid out: every piece lies within its segment.
        for i in 0..p.count {
            let at = p.start + i * p.stride;
            out.push(decode(code, &data[at..at + size]));
        }
    }
    out
}

/// The file's channels, as the error messages list them.
fn listing(channels: &[&Object]) -> String {
    if channels.is_empty() {
        return "no channels".into();
    }
    channels
        .iter()
        .map(|o| o.describe())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Reads a TDMS recording (see the module docs); `fs` overrides the sample rate.
pub fn read_tdms(path: &Path, fs: Option<f64>, layout: &CsvLayout) -> Result<Recording, ReadError> {
    let data = std::fs::read(path).map_err(|source| ReadError::Io {
        path: path.to_owned(),
        source,
    })?;
    parse_tdms(&data, path, fs, layout)
}

/// Parses TDMS bytes (see [`read_tdms`]); `path` only names the source in errors.
pub fn parse_tdms(
    data: &[u8],
    path: &Path,
    fs: Option<f64>,
    layout: &CsvLayout,
) -> Result<Recording, ReadError> {
    check_fs_flag(fs)?;
    let flag = |flag: &'static str, message: String| ReadError::Flag {
        flag,
        value: String::new(),
        message,
    };
    layout.check().map_err(|m| flag("--column", m))?;
    if layout.delimiter.is_some() || layout.decimal.is_some() {
        return Err(flag(
            if layout.delimiter.is_some() {
                "--delimiter"
            } else {
                "--decimal"
            },
            format!(
                "{}: --delimiter and --decimal are for CSV files; a TDMS file's channels are \
                 named with --column ROLE=GROUP/CHANNEL",
                path.display()
            ),
        ));
    }
    let fmt = |message: String| ReadError::Format {
        path: path.to_owned(),
        message,
    };
    let objects = objects(data).map_err(fmt)?;
    let channels: Vec<&Object> = objects.iter().filter(|o| o.channel.is_some()).collect();
    // A channel by `group/channel`, else by its name alone when that is unique.
    let find = |name: &str| -> Result<Option<&Object>, String> {
        if let Some(o) = channels.iter().find(|o| o.full_name() == name) {
            return Ok(Some(o));
        }
        let same: Vec<&&Object> = channels
            .iter()
            .filter(|o| o.channel.as_deref() == Some(name))
            .collect();
        match same.as_slice() {
            [] => Ok(None),
            [one] => Ok(Some(one)),
            many => Err(format!(
                "channel `{name}` is in more than one group ({}); name it as GROUP/CHANNEL",
                many.iter()
                    .map(|o| o.full_name())
                    .collect::<Vec<_>>()
                    .join(", ")
            )),
        }
    };
    let mut chosen: Vec<(ColumnRole, &Object, Option<&ColumnMap>)> = Vec::new();
    for m in &layout.columns {
        let o = find(&m.name)
            .map_err(|e| fmt(format!("--column {}={}: {e}", m.role, m.name)))?
            .ok_or_else(|| {
                let what = match m.name.split_once('/') {
                    Some((g, _)) if !channels.iter().any(|o| o.group.as_deref() == Some(g)) => {
                        format!("no group `{g}`")
                    }
                    Some(_) => format!("no channel `{}`", m.name),
                    None => format!("no channel `{}` in any group", m.name),
                };
                fmt(format!(
                    "--column {}={}: {what}; the file has: {}",
                    m.role,
                    m.name,
                    listing(&channels)
                ))
            })?;
        chosen.push((m.role.clone(), o, Some(m)));
    }
    for o in &channels {
        let name = o.channel.as_deref().unwrap_or("");
        let Some(role) = default_role(name) else {
            continue;
        };
        let unique = channels
            .iter()
            .filter(|c| c.channel.as_deref() == Some(name))
            .count()
            == 1;
        let taken = chosen
            .iter()
            .any(|(r, c, _)| *r == role || c.path == o.path);
        if unique && !taken && layout.map_of(&role).is_none() {
            chosen.push((role, o, None));
        }
    }
    if !chosen
        .iter()
        .any(|(r, _, _)| matches!(r, ColumnRole::Accel(_)))
    {
        // A single numeric channel (besides those chosen) is the accelerometer.
        let candidates: Vec<&&Object> = channels
            .iter()
            .filter(|o| o.numeric() && o.values > 0)
            .filter(|o| !chosen.iter().any(|(_, c, _)| c.path == o.path))
            .collect();
        match candidates.as_slice() {
            [only] => chosen.push((ColumnRole::Accel(String::new()), only, None)),
            _ => {
                return Err(fmt(format!(
                    "no accelerometer: name its channel with --column accel=GROUP/CHANNEL[:UNIT] \
                     (the file has: {})",
                    listing(&channels)
                )));
            }
        }
    }
    let mut accel = Vec::new();
    let mut time = None;
    let (mut angle_rad, mut tacho_v, mut torque_nm) = (None, None, None);
    let mut len: Option<(usize, String)> = None;
    let mut increment: Option<(f64, String)> = None;
    let mut start: Option<f64> = None;
    for (role, o, map) in &chosen {
        let what = format!(
            "channel {} ({} × {})",
            o.full_name(),
            o.type_name(),
            o.values
        );
        if !o.numeric() {
            return Err(fmt(format!(
                "{what}, given as {role}: not numeric; cyclomon reads integer, f32, f64 or \
                 boolean channels"
            )));
        }
        let n = o.values;
        match &len {
            Some((m, other)) if *m != n => {
                return Err(fmt(format!(
                    "{what} holds {n} values, channel {other} {m}: the channels of a \
                     recording are equally long"
                )));
            }
            None => len = Some((n, o.full_name())),
            _ => {}
        }
        if *role != ColumnRole::Time
            && let Some(dt) = o.number("wf_increment")
        {
            match &increment {
                Some((d, other)) if (dt / d - 1.0).abs() > 1e-9 => {
                    return Err(fmt(format!(
                        "{what} has wf_increment {dt} s, channel {other} {d} s: the channels \
                         of a recording share one sample rate"
                    )));
                }
                None => {
                    increment = Some((dt, o.full_name()));
                    start = start.or(o.number("wf_start_offset"));
                }
                _ => {}
            }
        }
        let mut x = values(o, data);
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
        // The map's unit, else the channel's own `unit_string` when it is one of the role's.
        let unit_map = match map {
            Some(m) if m.unit_given => Some((*m).clone()),
            _ => match o.property("unit_string") {
                Some(Property::Text(u)) if !u.trim().is_empty() => {
                    match Unit::parse(u.trim(), role) {
                        Some(unit) => Some(ColumnMap {
                            role: role.clone(),
                            name: o.full_name(),
                            unit,
                            unit_given: true,
                        }),
                        None => map.map(|m| (*m).clone()),
                    }
                }
                _ => map.map(|m| (*m).clone()),
            },
        };
        if let Some(m) = unit_map {
            if matches!(m.unit, Unit::Millivolts | Unit::Volts)
                && matches!(role, ColumnRole::Accel(_))
                && layout.sensitivity_mv_per_g.is_none()
            {
                return Err(flag(
                    "--sensitivity",
                    format!(
                        "{}: {what} is in {} (its unit_string): give the accelerometer's \
                         --sensitivity in mV/g",
                        path.display(),
                        if m.unit == Unit::Volts { "V" } else { "mV" }
                    ),
                ));
            }
            let f = layout.factor_for(&m);
            if f != 1.0 {
                x.iter_mut().for_each(|v| *v *= f);
            }
        }
        match role {
            ColumnRole::Time => time = Some((x, o.full_name())),
            ColumnRole::Accel(ch) => accel.push(AccelChannel {
                name: ch.clone(),
                values: x,
            }),
            ColumnRole::Angle => angle_rad = Some(x),
            ColumnRole::Tacho => tacho_v = Some(x),
            ColumnRole::Torque => torque_nm = Some(x),
        }
    }
    let n = len.as_ref().map_or(0, |(n, _)| *n);
    if n == 0 {
        return Err(fmt(format!(
            "the channels hold no samples (the file has: {})",
            listing(&channels)
        )));
    }
    let (sample_rate_hz, start_s) = match (&time, fs) {
        (Some((t, _)), Some(f)) => (f, t[0]),
        (Some((t, name)), None) => {
            let rate = uniform_rate(t)
                .map_err(|fault| fmt(format!("time channel {name}: {}", fault.of_values())))?;
            (rate, t[0])
        }
        (None, Some(f)) => (f, start.unwrap_or(0.0)),
        (None, None) => match increment {
            Some((dt, name)) => {
                let rate = 1.0 / dt;
                if !(dt.is_finite() && dt > 0.0 && rate_ok(rate)) {
                    return Err(fmt(format!(
                        "channel {name}: wf_increment {dt} s is a sample rate of {rate} Hz; \
                         allowed {} Hz to {} Hz (or give the true rate with --fs)",
                        super::read::MIN_SAMPLE_RATE_HZ,
                        super::read::MAX_SAMPLE_RATE_HZ
                    )));
                }
                (rate, start.filter(|s| s.is_finite()).unwrap_or(0.0))
            }
            None => {
                return Err(fmt(format!(
                    "no sample rate: the channels have no `wf_increment` property and there \
                     is no time channel (`time_s`, or --column time=GROUP/CHANNEL); give it \
                     with --fs HZ (the file has: {})",
                    listing(&channels)
                )));
            }
        },
    };
    Ok(Recording {
        sample_rate_hz,
        start_s,
        accel,
        angle_rad,
        tacho_v,
        torque_nm,
    })
}

/// A TDMS string: u32 length, UTF-8 bytes.
fn put_string(out: &mut Vec<u8>, s: &str) {
    out.extend_from_slice(&(s.len() as u32).to_le_bytes());
    out.extend_from_slice(s.as_bytes());
}

/// An object path of names (`'` doubled).
fn object_path(names: &[&str]) -> String {
    if names.is_empty() {
        return "/".into();
    }
    names
        .iter()
        .map(|n| format!("/'{}'", n.replace('\'', "''")))
        .collect()
}

/// The channels a recording is written as: name, unit, values.
fn written_channels(rec: &Recording) -> Vec<(String, &'static str, &[f64])> {
    let mut cols: Vec<(String, &'static str, &[f64])> = rec
        .accel
        .iter()
        .map(|c| (c.column_name(), "m/s^2", c.values.as_slice()))
        .collect();
    for (name, unit, col) in [
        ("angle_rad", "rad", &rec.angle_rad),
        ("tacho_v", "V", &rec.tacho_v),
        ("torque_nm", "N·m", &rec.torque_nm),
    ] {
        if let Some(v) = col {
            cols.push((name.to_owned(), unit, v));
        }
    }
    cols
}

/// Writes the TDMS form of a recording (see the module docs) to any writer.
pub fn write_tdms_to<W: Write>(rec: &Recording, mut out: W) -> std::io::Result<()> {
    let cols = written_channels(rec);
    let mut meta = Vec::new();
    meta.extend_from_slice(&(2 + cols.len() as u32).to_le_bytes());
    put_string(&mut meta, "/");
    meta.extend_from_slice(&NO_RAW_DATA.to_le_bytes());
    meta.extend_from_slice(&0u32.to_le_bytes());
    put_string(&mut meta, &object_path(&["cyclomon"]));
    meta.extend_from_slice(&NO_RAW_DATA.to_le_bytes());
    meta.extend_from_slice(&1u32.to_le_bytes());
    put_string(&mut meta, "description");
    meta.extend_from_slice(&TDS_STRING.to_le_bytes());
    put_string(
        &mut meta,
        &format!(
            "written by cyclomon {}: {} samples at {} Hz",
            env!("CARGO_PKG_VERSION"),
            rec.len(),
            rec.sample_rate_hz
        ),
    );
    let mut raw_bytes = 0u64;
    for (name, unit, v) in &cols {
        put_string(&mut meta, &object_path(&["cyclomon", name]));
        meta.extend_from_slice(&20u32.to_le_bytes());
        meta.extend_from_slice(&TDS_DOUBLE.to_le_bytes());
        meta.extend_from_slice(&1u32.to_le_bytes());
        meta.extend_from_slice(&(v.len() as u64).to_le_bytes());
        raw_bytes += 8 * v.len() as u64;
        meta.extend_from_slice(&4u32.to_le_bytes());
        put_string(&mut meta, "wf_increment");
        meta.extend_from_slice(&TDS_DOUBLE.to_le_bytes());
        meta.extend_from_slice(&(1.0 / rec.sample_rate_hz).to_le_bytes());
        put_string(&mut meta, "wf_start_offset");
        meta.extend_from_slice(&TDS_DOUBLE.to_le_bytes());
        meta.extend_from_slice(&rec.start_s.to_le_bytes());
        put_string(&mut meta, "wf_samples");
        meta.extend_from_slice(&TDS_I32.to_le_bytes());
        let samples = i32::try_from(v.len()).unwrap_or(i32::MAX);
        meta.extend_from_slice(&samples.to_le_bytes());
        put_string(&mut meta, "unit_string");
        meta.extend_from_slice(&TDS_STRING.to_le_bytes());
        put_string(&mut meta, unit);
    }
    let mut lead = Vec::with_capacity(LEAD_IN);
    lead.extend_from_slice(b"TDSm");
    lead.extend_from_slice(&(TOC_META_DATA | TOC_NEW_OBJ_LIST | TOC_RAW_DATA).to_le_bytes());
    lead.extend_from_slice(&4713u32.to_le_bytes());
    lead.extend_from_slice(&(meta.len() as u64 + raw_bytes).to_le_bytes());
    lead.extend_from_slice(&(meta.len() as u64).to_le_bytes());
    out.write_all(&lead)?;
    out.write_all(&meta)?;
    let mut buf = Vec::with_capacity(1 << 16);
    for (_, _, v) in &cols {
        for chunk in v.chunks(8192) {
            buf.clear();
            for x in chunk {
                buf.extend_from_slice(&x.to_le_bytes());
            }
            out.write_all(&buf)?;
        }
    }
    out.flush()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::{Classify, ExitCode};

    /// A raw data index of a segment's object.
    enum Index {
        None,
        Same,
        New(u32, u64),
    }

    /// One object of a segment's metadata: path, index, f64 and string properties.
    struct Obj<'a> {
        path: &'a str,
        index: Index,
        numbers: &'a [(&'a str, f64)],
        texts: &'a [(&'a str, &'a str)],
    }

    fn obj<'a>(path: &'a str, index: Index) -> Obj<'a> {
        Obj {
            path,
            index,
            numbers: &[],
            texts: &[],
        }
    }

    /// A segment: lead-in, metadata (when `objs` is `Some`), raw data.
    fn segment(toc: u32, objs: Option<&[Obj<'_>]>, raw: &[u8]) -> Vec<u8> {
        let mut meta = Vec::new();
        if let Some(objs) = objs {
            meta.extend_from_slice(&(objs.len() as u32).to_le_bytes());
            for o in objs {
                put_string(&mut meta, o.path);
                match o.index {
                    Index::None => meta.extend_from_slice(&NO_RAW_DATA.to_le_bytes()),
                    Index::Same => meta.extend_from_slice(&0u32.to_le_bytes()),
                    Index::New(code, n) => {
                        meta.extend_from_slice(&20u32.to_le_bytes());
                        meta.extend_from_slice(&code.to_le_bytes());
                        meta.extend_from_slice(&1u32.to_le_bytes());
                        meta.extend_from_slice(&n.to_le_bytes());
                    }
                }
                meta.extend_from_slice(&((o.numbers.len() + o.texts.len()) as u32).to_le_bytes());
                for (name, v) in o.numbers {
                    put_string(&mut meta, name);
                    meta.extend_from_slice(&TDS_DOUBLE.to_le_bytes());
                    meta.extend_from_slice(&v.to_le_bytes());
                }
                for (name, v) in o.texts {
                    put_string(&mut meta, name);
                    meta.extend_from_slice(&TDS_STRING.to_le_bytes());
                    put_string(&mut meta, v);
                }
            }
        }
        let mut s = b"TDSm".to_vec();
        let toc = toc | if objs.is_some() { TOC_META_DATA } else { 0 } | TOC_RAW_DATA;
        s.extend_from_slice(&toc.to_le_bytes());
        s.extend_from_slice(&4713u32.to_le_bytes());
        s.extend_from_slice(&((meta.len() + raw.len()) as u64).to_le_bytes());
        s.extend_from_slice(&(meta.len() as u64).to_le_bytes());
        s.extend_from_slice(&meta);
        s.extend_from_slice(raw);
        s
    }

    fn f64s(v: &[f64]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn layout(cols: &[&str]) -> CsvLayout {
        CsvLayout {
            columns: cols.iter().map(|c| c.parse().unwrap()).collect(),
            ..CsvLayout::default()
        }
    }

    fn parse(bytes: &[u8], fs: Option<f64>, cols: &[&str]) -> Result<Recording, ReadError> {
        parse_tdms(bytes, Path::new("x.tdms"), fs, &layout(cols))
    }

    fn err(bytes: &[u8], fs: Option<f64>, cols: &[&str]) -> (ExitCode, String) {
        let e = parse(bytes, fs, cols).unwrap_err();
        (e.exit_code(), e.to_string())
    }

    #[test]
    fn written_recordings_read_back_exactly() {
        let n = 1000;
        let rec = Recording {
            sample_rate_hz: 25_600.0,
            start_s: 1.5,
            accel: vec![
                AccelChannel {
                    name: "a1".into(),
                    values: (0..n).map(|i| (i as f64 * 0.37).sin() * 1e-3).collect(),
                },
                AccelChannel {
                    name: "a2".into(),
                    values: (0..n).map(|i| -(i as f64)).collect(),
                },
            ],
            angle_rad: Some((0..n).map(|i| i as f64 * 0.01).collect()),
            tacho_v: Some((0..n).map(|i| (i % 7) as f64).collect()),
            torque_nm: Some(vec![20.0; n]),
        };
        let mut bytes = Vec::new();
        write_tdms_to(&rec, &mut bytes).unwrap();
        let back = parse(&bytes, None, &[]).unwrap();
        // 1 / (1 / fs) is fs to the last bit or one ulp off.
        assert!((back.sample_rate_hz / rec.sample_rate_hz - 1.0).abs() < 1e-15);
        let back = Recording {
            sample_rate_hz: rec.sample_rate_hz,
            ..back
        };
        assert_eq!(back, rec);
    }

    #[test]
    fn segments_interleaving_and_types_convert() {
        // Segment 1: a new list, i16 `/'g'/'a'` and f32 `/'g'/'b'`, contiguous, two values each.
        let mut raw = Vec::new();
        for v in [1i16, -2] {
            raw.extend_from_slice(&v.to_le_bytes());
        }
        for v in [0.5f32, 1.5] {
            raw.extend_from_slice(&v.to_le_bytes());
        }
        let objs = [
            obj("/", Index::None),
            obj("/'g'", Index::None),
            Obj {
                numbers: &[("wf_increment", 0.001), ("wf_start_offset", 2.0)],
                ..obj("/'g'/'a'", Index::New(2, 2))
            },
            Obj {
                numbers: &[("wf_increment", 0.001)],
                ..obj("/'g'/'b'", Index::New(9, 2))
            },
        ];
        let mut file = segment(TOC_NEW_OBJ_LIST, Some(&objs), &raw);
        // Segment 2: no metadata, the same objects: two chunks.
        let mut raw2 = Vec::new();
        for _ in 0..2 {
            raw2.extend_from_slice(&3i16.to_le_bytes());
            raw2.extend_from_slice(&4i16.to_le_bytes());
            raw2.extend_from_slice(&2.5f32.to_le_bytes());
            raw2.extend_from_slice(&3.5f32.to_le_bytes());
        }
        file.extend(segment(0, None, &raw2));
        // Segment 3: interleaved, `a` reusing its index, `b` too, one row after another.
        let mut raw3 = Vec::new();
        for (a, b) in [(5i16, 4.5f32), (6, 5.5)] {
            raw3.extend_from_slice(&a.to_le_bytes());
            raw3.extend_from_slice(&b.to_le_bytes());
        }
        let objs3 = [obj("/'g'/'a'", Index::Same), obj("/'g'/'b'", Index::Same)];
        file.extend(segment(
            TOC_NEW_OBJ_LIST | TOC_INTERLEAVED,
            Some(&objs3),
            &raw3,
        ));
        let r = parse(&file, None, &["accel=g/a", "torque=b"]).unwrap();
        assert_eq!(r.sample_rate_hz, 1000.0);
        assert_eq!(r.start_s, 2.0);
        assert_eq!(r.accel[0].values, [1.0, -2.0, 3.0, 4.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(
            r.torque_nm.unwrap(),
            [0.5, 1.5, 2.5, 3.5, 2.5, 3.5, 4.5, 5.5]
        );
    }

    #[test]
    fn one_channel_is_the_accelerometer_and_its_unit_string_applies() {
        let objs = [Obj {
            numbers: &[("wf_increment", 1.0 / 51_200.0)],
            texts: &[("unit_string", "g")],
            ..obj("/'Untitled'/'Dev1/ai0'", Index::New(10, 3))
        }];
        let file = segment(TOC_NEW_OBJ_LIST, Some(&objs), &f64s(&[1.0, 0.0, -1.0]));
        let r = parse(&file, None, &[]).unwrap();
        assert!((r.sample_rate_hz - 51_200.0).abs() < 1e-9);
        assert_eq!(r.accel[0].values, [9.806_65, 0.0, -9.806_65]);
        // A unit on the flag wins; a name with a `/` of its own is found whole.
        let r = parse(&file, Some(100.0), &["accel=Untitled/Dev1/ai0:m/s2"]).unwrap();
        assert_eq!(r.accel[0].values, [1.0, 0.0, -1.0]);
        assert_eq!(r.sample_rate_hz, 100.0);
        // Volts need the sensitivity.
        let objs = [Obj {
            numbers: &[("wf_increment", 0.001)],
            texts: &[("unit_string", "V")],
            ..obj("/'g'/'c'", Index::New(10, 3))
        }];
        let file = segment(TOC_NEW_OBJ_LIST, Some(&objs), &f64s(&[1.0, 0.0, -1.0]));
        let (code, m) = err(&file, None, &[]);
        assert_eq!(code, ExitCode::Usage, "{m}");
        assert!(m.contains("--sensitivity") && m.contains("g/c"), "{m}");
    }

    #[test]
    fn errors_name_the_group_and_the_channel() {
        let objs = [
            obj("/'g'", Index::None),
            Obj {
                numbers: &[("wf_increment", 0.001)],
                ..obj("/'g'/'a'", Index::New(10, 3))
            },
            obj("/'g'/'b'", Index::New(10, 2)),
            obj("/'h'/'a'", Index::New(10, 3)),
        ];
        let raw = f64s(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]);
        let file = segment(TOC_NEW_OBJ_LIST, Some(&objs), &raw);
        let listing = "g/a (f64 × 3), g/b (f64 × 2), h/a (f64 × 3)";
        for (cols, says) in [
            (
                &["accel=x/a"][..],
                "--column accel=x/a: no group `x`; the file has: ",
            ),
            (
                &["accel=g/z"][..],
                "--column accel=g/z: no channel `g/z`; the file has: ",
            ),
            (
                &["accel=z"][..],
                "--column accel=z: no channel `z` in any group",
            ),
            (
                &["accel=a"][..],
                "channel `a` is in more than one group (g/a, h/a)",
            ),
            (
                &["accel=g/a", "torque=g/b"][..],
                "channel g/b (f64 × 2) holds 2 values, channel g/a 3",
            ),
            (
                &[][..],
                "no accelerometer: name its channel with --column accel=",
            ),
        ] {
            let (code, m) = err(&file, None, cols);
            assert_eq!(code, ExitCode::DataErr, "{m}");
            assert!(m.starts_with("x.tdms: "), "{m}");
            assert!(m.contains(says), "{cols:?}: {m}");
            if says.ends_with("has: ") {
                assert!(m.contains(listing), "{m}");
            }
        }
        // No rate: h/a has no wf_increment.
        let (_, m) = err(&file, None, &["accel=h/a"]);
        assert!(m.contains("no sample rate") && m.contains("--fs"), "{m}");
        assert!(parse(&file, Some(1000.0), &["accel=h/a"]).is_ok());
        // A string channel is not numeric.
        let objs = [Obj {
            numbers: &[],
            texts: &[],
            ..obj("/'g'/'s'", Index::None)
        }];
        let mut meta_only = segment(TOC_NEW_OBJ_LIST, Some(&objs), &[]);
        // Patch in a string index by hand: type 0x20, 1 value of 1 byte.
        let mut s = Vec::new();
        s.extend_from_slice(&1u32.to_le_bytes());
        put_string(&mut s, "/'g'/'s'");
        s.extend_from_slice(&28u32.to_le_bytes());
        s.extend_from_slice(&TDS_STRING.to_le_bytes());
        s.extend_from_slice(&1u32.to_le_bytes());
        s.extend_from_slice(&1u64.to_le_bytes());
        s.extend_from_slice(&5u64.to_le_bytes());
        s.extend_from_slice(&0u32.to_le_bytes());
        let raw = [1u8, 0, 0, 0, b'x'];
        meta_only.clear();
        meta_only.extend_from_slice(b"TDSm");
        meta_only
            .extend_from_slice(&(TOC_META_DATA | TOC_NEW_OBJ_LIST | TOC_RAW_DATA).to_le_bytes());
        meta_only.extend_from_slice(&4713u32.to_le_bytes());
        meta_only.extend_from_slice(&((s.len() + raw.len()) as u64).to_le_bytes());
        meta_only.extend_from_slice(&(s.len() as u64).to_le_bytes());
        meta_only.extend_from_slice(&s);
        meta_only.extend_from_slice(&raw);
        let (code, m) = err(&meta_only, Some(10.0), &["accel=g/s"]);
        assert_eq!(code, ExitCode::DataErr);
        assert!(
            m.contains("channel g/s (string × 1), given as accel: not numeric"),
            "{m}"
        );
    }

    #[test]
    fn bad_files_are_refused_with_a_reason() {
        let objs = [Obj {
            numbers: &[("wf_increment", 0.001)],
            ..obj("/'g'/'a'", Index::New(10, 4))
        }];
        let good = segment(TOC_NEW_OBJ_LIST, Some(&objs), &f64s(&[1.0, 2.0, 3.0, 4.0]));
        assert!(parse(&good, None, &[]).is_ok());
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (good[..good.len() - 3].to_vec(), "the file is truncated"),
            (good[..20].to_vec(), "the lead-in needs 28 bytes"),
            (b"RIFF....".to_vec(), "not a TDMS file"),
            (
                {
                    let mut g = good.clone();
                    g.extend_from_slice(b"junk");
                    g
                },
                "segment 2 (byte",
            ),
            (
                {
                    let mut g = good.clone();
                    g[12..20].copy_from_slice(&u64::MAX.to_le_bytes());
                    g
                },
                "never written",
            ),
            (
                {
                    let mut g = good.clone();
                    g[4] |= TOC_BIG_ENDIAN as u8;
                    g
                },
                "big-endian",
            ),
            (
                {
                    let mut g = good.clone();
                    g[4] |= TOC_DAQMX as u8;
                    g
                },
                "DAQmx raw data",
            ),
            (
                {
                    // The segment's length shortened by 3: its raw data is no whole chunk.
                    let mut g = good.clone();
                    let n = u64::from_le_bytes(g[12..20].try_into().unwrap()) - 3;
                    g[12..20].copy_from_slice(&n.to_le_bytes());
                    g.truncate(g.len() - 3);
                    g
                },
                "not a whole number of chunks",
            ),
        ];
        for (bytes, says) in cases {
            let (code, m) = err(&bytes, None, &[]);
            assert_eq!(code, ExitCode::DataErr, "{m}");
            assert!(m.contains(says), "{says}: {m}");
        }
        // A NaN is named with its channel and place.
        let nan = segment(
            TOC_NEW_OBJ_LIST,
            Some(&objs),
            &f64s(&[1.0, f64::NAN, 3.0, 4.0]),
        );
        let (_, m) = err(&nan, None, &[]);
        assert!(
            m.contains("channel g/a (f64 × 4), value 2: NaN is not a finite number"),
            "{m}"
        );
        // CSV flags are usage errors naming the flag.
        let l = CsvLayout {
            delimiter: Some(b';'),
            ..CsvLayout::default()
        };
        let e = parse_tdms(&good, Path::new("x.tdms"), None, &l).unwrap_err();
        assert_eq!(e.exit_code(), ExitCode::Usage);
        assert!(e.to_string().starts_with("--delimiter: x.tdms: "), "{e}");
    }

    #[test]
    fn object_paths_split_and_quote() {
        assert_eq!(split_path("/").unwrap(), Vec::<String>::new());
        assert_eq!(split_path("/'a''b'/'c d'").unwrap(), ["a'b", "c d"]);
        assert_eq!(object_path(&["a'b", "c"]), "/'a''b'/'c'");
        for bad in ["g", "/'g", "/'a'/'b'/'c'", "/'a'x"] {
            assert!(split_path(bad).is_err(), "{bad}");
        }
    }
}
