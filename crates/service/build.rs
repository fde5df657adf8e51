//! Compiles `proto/grindvis/v1/vision.proto` without protoc: protox parses it into a
//! descriptor set, tonic-prost-build generates messages and the service, and
//! pbjson-build generates the proto3 JSON mapping (lowerCamelCase) for every message.

use std::{env, fs, path::PathBuf};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto = "../../proto/grindvis/v1/vision.proto";
    println!("cargo:rerun-if-changed={proto}");
    let out = PathBuf::from(env::var("OUT_DIR")?);

    let fds = protox::compile([proto], ["../../proto"])?;
    let descriptor_path = out.join("grindvis_descriptor.bin");
    fs::write(&descriptor_path, prost::Message::encode_to_vec(&fds))?;

    tonic_prost_build::configure()
        .extern_path(".google.protobuf.Timestamp", "::pbjson_types::Timestamp")
        // Hand-written for bulk encoding and decoding of the packed floats (src/wire/packed.rs of this crate).
        .extern_path(".grindvis.v1.PackedPoints", "crate::wire::packed::PackedPoints")
        .file_descriptor_set_path(&descriptor_path)
        .skip_protoc_run()
        .compile_fds(fds)?;

    let descriptors = fs::read(&descriptor_path)?;
    pbjson_build::Builder::new()
        .register_descriptors(&descriptors)?
        .extern_path(".google.protobuf", "::pbjson_types")
        .build(&[".grindvis"])?;
    Ok(())
}
