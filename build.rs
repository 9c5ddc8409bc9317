//! Build script: compiles the gRPC contract in `proto/` and links binaries to libtorch.
//!
//! * `proto/lps/v1/lps.proto` is compiled with the vendored `protoc` (no system protoc needed),
//!   and a file descriptor set is written for gRPC server reflection.
//! * tch's binaries get no rpath to libtorch by default; torch-sys exports its library folder as
//!   `DEP_TCH_LIBTORCH_LIB`, so we add an rpath to it, plus `--no-as-needed -ltorch`, which keeps
//!   `libtorch.so` (and with it `libtorch_cuda.so` in a CUDA build) a real dependency so CUDA
//!   initialises in GPU builds.

use std::env;
use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    println!("cargo:rerun-if-changed=build.rs");

    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    // SAFETY: build scripts are single-threaded; PROTOC is read by prost-build below.
    unsafe { env::set_var("PROTOC", protoc) };
    let out_dir = PathBuf::from(env::var("OUT_DIR")?);
    tonic_prost_build::configure()
        .file_descriptor_set_path(out_dir.join("lps_descriptor.bin"))
        .compile_protos(&["proto/lps/v1/lps.proto"], &["proto"])?;

    if let Ok(lib_dir) = env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo:rustc-link-arg=-ltorch");
    }
    Ok(())
}
