//! Compiles the dm_env_rpc protocol (proto/) with tonic's prost build and the protoc that the
//! `protoc-bin-vendored` crate ships, so a fresh machine needs no system protoc.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    let include = protoc_bin_vendored::include_path()?;
    // prost-build reads the compiler's path from PROTOC (this build script's own process).
    std::env::set_var("PROTOC", protoc);
    let include = include.to_string_lossy().into_owned();
    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .compile_protos(
            &[
                "proto/dm_env_rpc/v1/dm_env_rpc.proto",
                "proto/google/rpc/status.proto",
            ],
            &["proto", include.as_str()],
        )?;
    println!("cargo:rerun-if-changed=proto");
    Ok(())
}
