//! The scenario parser and validator: the input is the scenario's TOML, then a NUL byte,
//! then the text of any file it refers to (a speed-profile CSV).
#![no_main]

#[path = "bound.rs"]
mod bound;

use std::path::Path;

use cyclomon::drive::DriveGeometry;
use cyclomon::model::Scenario;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let (scenario, file) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    let (Ok(scenario), Ok(file)) = (std::str::from_utf8(scenario), std::str::from_utf8(file))
    else {
        return;
    };
    let drive = DriveGeometry::fca25g29();
    let read = |_: &Path| -> std::io::Result<String> { Ok(file.to_owned()) };
    let _ = Scenario::from_toml_str(scenario, Path::new("fuzz/scenario.toml"), &drive, &read);
});
