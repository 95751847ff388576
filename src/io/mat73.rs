//! MATLAB MAT-files of version 7.3 (`save(file, '-v7.3')`, MATLAB's default for variables
//! over 2 GB, and what `hdf5storage` and `h5py`-based tools write for MATLAB): an HDF5 file
//! behind a 512-byte text header, read with the pure-Rust `hdf5-pure` crate (no C library).
//!
//! Each top-level variable is a dataset of the root group whose `MATLAB_class` attribute
//! names its class (`double`, `single`, `int8` … `uint64`, `logical`, `char`, `cell`);
//! structs are groups. The HDF5 shape lists MATLAB's dimensions in reverse order (MATLAB is
//! column-major): an N×1 column is stored as `[1, N]`. A complex variable is a compound of
//! `real` and `imag`; an empty one carries `MATLAB_empty` and stores its dimensions as its
//! data. A plain HDF5 file without MATLAB's attributes is read too, each dataset's class
//! from its stored type. Chunked and deflate-compressed datasets are read as the crate
//! reads them; hidden groups (`#refs#`, `#subsystem#`) are not variables.
//!
//! The variables then go through the same choice of roles, units and checks as a level-5
//! file ([`super::mat`]).

use hdf5_pure::mat::class::MatClass;
use hdf5_pure::{AttrValue, DType, File};

/// What [`super::mat`] needs of one variable: its class code (as a level-5 file's, so that
/// both share their messages), whether it is logical or complex, and MATLAB's dimensions.
#[derive(Debug)]
pub(super) struct Head {
    pub name: String,
    pub class: u8,
    pub logical: bool,
    pub complex: bool,
    pub dims: Vec<usize>,
}

/// The level-5 class code of a `MATLAB_class` value (unknown: 0).
fn class_code(c: MatClass) -> (u8, bool) {
    match c {
        MatClass::Double => (6, false),
        MatClass::Single => (7, false),
        MatClass::Int8 => (8, false),
        MatClass::UInt8 => (9, false),
        MatClass::Int16 => (10, false),
        MatClass::UInt16 => (11, false),
        MatClass::Int32 => (12, false),
        MatClass::UInt32 => (13, false),
        MatClass::Int64 => (14, false),
        MatClass::UInt64 => (15, false),
        MatClass::Logical => (9, true),
        MatClass::Char => (4, false),
        MatClass::Struct => (2, false),
        MatClass::Cell => (1, false),
        _ => (0, false),
    }
}

/// The class code of a dataset without `MATLAB_class`, from its stored type.
fn class_of_type(t: &DType) -> u8 {
    match t {
        DType::F64 => 6,
        DType::F32 => 7,
        DType::I8 => 8,
        DType::U8 => 9,
        DType::I16 => 10,
        DType::U16 => 11,
        DType::I32 => 12,
        DType::U32 => 13,
        DType::I64 => 14,
        DType::U64 => 15,
        DType::String | DType::VariableLengthString => 4,
        DType::ObjectReference => 1,
        DType::Compound(fields) if is_complex(fields) => class_of_type(&fields[0].1),
        _ => 0,
    }
}

fn is_complex(fields: &[(String, DType)]) -> bool {
    fields.len() == 2 && fields[0].0 == "real" && fields[1].0 == "imag"
}

fn class_attr(attrs: &std::collections::HashMap<String, AttrValue>) -> Option<&str> {
    attrs.get("MATLAB_class").and_then(AttrValue::as_str)
}

/// Runs `f`, turning a panic of the HDF5 crate on a malformed file into an error: a bad
/// file must give one message, never an abort (the crate bounds its reads, this is the
/// guard of last resort).
fn guarded<T>(f: impl FnOnce() -> Result<T, String>) -> Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|_| {
        Err(
            "the HDF5 reader failed on this file's structure (a malformed or unusual \
             file): save it again with `save(file, '-v7')`"
                .into(),
        )
    })
}

/// Opens the HDF5 file and lists its variables (see the module docs). Errors are messages
/// for [`super::mat`] to put after the file's name.
pub(super) fn variables(data: &[u8]) -> Result<(File, Vec<Head>), String> {
    guarded(|| list(data))
}

fn list(data: &[u8]) -> Result<(File, Vec<Head>), String> {
    let file = File::from_bytes(data.to_vec())
        .map_err(|e| format!("a MAT-file of version 7.3 (HDF5) that cannot be read: {e}"))?;
    let root = file.root();
    let fail = |e: hdf5_pure::Error| format!("its root group cannot be listed: {e}");
    let mut heads = Vec::new();
    for name in root.datasets().map_err(fail)? {
        if name.starts_with('#') {
            continue;
        }
        let ds = root
            .dataset(&name)
            .map_err(|e| format!("variable `{name}`: {e}"))?;
        let attrs = ds
            .attrs()
            .map_err(|e| format!("variable `{name}`: its attributes: {e}"))?;
        let dtype = ds
            .dtype()
            .map_err(|e| format!("variable `{name}`: its type: {e}"))?;
        let complex = matches!(&dtype, DType::Compound(f) if is_complex(f));
        let (class, logical) = match class_attr(&attrs) {
            Some(s) => MatClass::parse(s).map_or((0, false), class_code),
            None => (class_of_type(&dtype), false),
        };
        let empty = attrs
            .get("MATLAB_empty")
            .and_then(AttrValue::as_u64)
            .is_some_and(|e| e != 0);
        let dims = if empty {
            vec![0, 0]
        } else {
            let shape = ds
                .shape()
                .map_err(|e| format!("variable `{name}`: its shape: {e}"))?;
            // MATLAB's dimensions are the HDF5 shape reversed; a scalar dataspace is 1×1.
            let mut d: Vec<usize> = shape
                .iter()
                .rev()
                .map(|&n| usize::try_from(n).unwrap_or(usize::MAX))
                .collect();
            while d.len() < 2 {
                d.push(1);
            }
            d
        };
        heads.push(Head {
            name,
            class,
            logical,
            complex,
            dims,
        });
    }
    for name in root.groups().map_err(fail)? {
        if name.starts_with('#') {
            continue;
        }
        let attrs = root
            .group(&name)
            .and_then(|g| g.attrs())
            .map_err(|e| format!("variable `{name}`: {e}"))?;
        let class = if attrs.contains_key("MATLAB_sparse") {
            5
        } else {
            match class_attr(&attrs) {
                Some(s) => MatClass::parse(s).map_or(0, |c| class_code(c).0),
                None => 2,
            }
        };
        heads.push(Head {
            name,
            class,
            logical: false,
            complex: false,
            dims: vec![1, 1],
        });
    }
    Ok((file, heads))
}

/// The values of the numeric dataset `name` as f64 (converted from its stored type), at
/// most `limit` bytes of them.
pub(super) fn values(
    file: &File,
    name: &str,
    elements: usize,
    limit: usize,
) -> Result<Vec<f64>, String> {
    if elements.saturating_mul(8) > limit {
        return Err(format!(
            "it holds {elements} values, more than the {} one variable may hold",
            limit / 8
        ));
    }
    let x = guarded(|| {
        file.dataset(name)
            .and_then(|ds| ds.read_f64())
            .map_err(|e| format!("its data cannot be read: {e}"))
    })?;
    if x.len() != elements {
        return Err(format!(
            "its dimensions say {elements} values, its data holds {}",
            x.len()
        ));
    }
    Ok(x)
}
