//! The configuration loader (defaults + file + `CYCLOMON__*` variables) through its
//! in-memory entry point `load_from_str`, the path `load` takes once it has read the
//! file. The input is the file's TOML, then a NUL byte, then variables, one `KEY=VALUE`
//! a line (`CYCLOMON__` is prefixed to keys that lack it).
#![no_main]

#[path = "bound.rs"]
mod bound;

use std::collections::HashMap;
use std::path::Path;

use cyclomon::service::config::load_from_str;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (toml, vars) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    let mut env = HashMap::new();
    for line in String::from_utf8_lossy(vars).lines() {
        if let Some((k, v)) = line.split_once('=') {
            let k = if k.starts_with("CYCLOMON__") {
                k.to_owned()
            } else {
                format!("CYCLOMON__{k}")
            };
            env.insert(k, v.to_owned());
        }
    }
    // The loader reads a file as UTF-8 text; bytes that are not are refused before it
    // parses (a read error), so only text reaches it here too.
    if let Ok(text) = std::str::from_utf8(toml) {
        let _ = load_from_str(text, Path::new("fuzz.toml"), &env);
    }
});
