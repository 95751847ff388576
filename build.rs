//! Compiles `proto/cyclomon/v1/*.proto` into Rust types at build time.
//!
//! The `.proto` files are parsed by `protox` (a protobuf compiler written in Rust),
//! so a clean machine needs no system `protoc`; `prost-build` then generates the
//! message structs, included by `src/service/proto.rs`.

use std::path::PathBuf;

const PROTOS: [&str; 3] = [
    "cyclomon/v1/sensor.proto",
    "cyclomon/v1/analysis.proto",
    "cyclomon/v1/alarm.proto",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = PathBuf::from("proto");
    for p in PROTOS {
        println!("cargo:rerun-if-changed={}", root.join(p).display());
    }
    let descriptors = protox::compile(PROTOS, [&root])?;
    prost_build::Config::new().compile_fds(descriptors)?;
    Ok(())
}
