//! Build script: compiles the gRPC contract in `proto/` and links binaries to libtorch.
//!
//! * `proto/lps/v1/lps.proto` is compiled with the vendored `protoc` (no system protoc needed),
//!   and a file descriptor set is written for gRPC server reflection.
//! * tch's binaries get no rpath to libtorch by default; torch-sys exports its library folder as
//!   `DEP_TCH_LIBTORCH_LIB`, so we add an rpath to it, plus `--no-as-needed -ltorch`, which keeps
//!   `libtorch.so` (and with it `libtorch_cuda.so` in a CUDA build) a real dependency so CUDA
//!   initialises in GPU builds; with a CUDA libtorch also `-ltorch_cuda`. `LPS_NO_RPATH=1`
//!   (the GPU build) leaves the rpath out.
//! * `src/steer/brgemm.cpp`, a small C ABI over libtorch's batch-reduce GEMM (see
//!   `src/steer/brgemm.rs`), is compiled against the same libtorch's headers
//!   (`<libtorch>/include`, found next to `DEP_TCH_LIBTORCH_LIB`).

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

    println!("cargo:rerun-if-env-changed=LPS_NO_RPATH");
    if let Ok(lib_dir) = env::var("DEP_TCH_LIBTORCH_LIB") {
        // The GPU build (scripts/build-gpu.sh) links against a link-only libtorch that is not
        // on the GPU machine; its run script sets the library path there instead.
        if env::var_os("LPS_NO_RPATH").is_none() {
            println!("cargo:rustc-link-arg=-Wl,-rpath,{lib_dir}");
        }
        println!("cargo:rustc-link-arg=-Wl,--no-as-needed");
        println!("cargo:rustc-link-arg=-ltorch");
        // A CUDA libtorch: keep libtorch_cuda.so a real dependency too, or CUDA never
        // initialises (nothing references its symbols directly).
        if std::path::Path::new(&lib_dir)
            .join("libtorch_cuda.so")
            .exists()
        {
            println!("cargo:rustc-link-arg=-ltorch_cuda");
        }
        compile_brgemm_shim(&lib_dir)?;
    } else {
        return Err("torch-sys did not export DEP_TCH_LIBTORCH_LIB: cannot find libtorch's headers for src/steer/brgemm.cpp".into());
    }
    Ok(())
}

/// Compiles the C ABI over `at::native::cpublas::brgemm` against libtorch's headers, with the
/// C++ ABI flag libtorch was built with (`LIBTORCH_CXX11_ABI`, default 1 as for PyTorch's
/// wheels, the same default as torch-sys).
fn compile_brgemm_shim(lib_dir: &str) -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=src/steer/brgemm.cpp");
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    let root = std::path::Path::new(lib_dir)
        .parent()
        .ok_or("libtorch's lib folder has no parent")?;
    let include = root.join("include");
    if !include.join("ATen/native/CPUBlas.h").exists() {
        return Err(format!(
            "{} has no ATen/native/CPUBlas.h: src/steer/brgemm.cpp needs libtorch's headers",
            include.display()
        )
        .into());
    }
    let abi = env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".to_owned());
    cc::Build::new()
        .cpp(true)
        .file("src/steer/brgemm.cpp")
        .include(&include)
        .include(include.join("torch/csrc/api/include"))
        .flag("-std=c++17")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .warnings(false)
        .try_compile("lps_brgemm")?;
    Ok(())
}
