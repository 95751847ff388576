//! The configuration loader (defaults + file + `CYCLOMON__*` variables) through its
//! public entry point: the input is the file's TOML, then a NUL byte, then variables,
//! one `KEY=VALUE` a line (`CYCLOMON__` is prefixed to keys that lack it).
#![no_main]

#[path = "bound.rs"]
mod bound;

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::OnceLock;

use cyclomon::service::config::load_with_env;
use libfuzzer_sys::fuzz_target;

fn file() -> &'static PathBuf {
    static FILE: OnceLock<PathBuf> = OnceLock::new();
    FILE.get_or_init(|| {
        std::env::temp_dir().join(format!("cyclomon-fuzz-config-{}.toml", std::process::id()))
    })
}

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
    if std::fs::write(file(), toml).is_ok() {
        let _ = load_with_env(Some(file()), &env);
    }
});
