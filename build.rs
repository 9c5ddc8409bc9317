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
//! * `src/model/norm_silu.cpp`, the fused LayerNorm + SiLU autograd function of CPU training
//!   (see `src/model/norm_silu.rs`), the same way, at -O3 with `omp simd` loops.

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
        compile_norm_silu(&lib_dir)?;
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

/// Compiles the fused LayerNorm + SiLU autograd function (its row kernels are included twice,
/// for any x86-64 and for AVX-512, and picked at run time).
fn compile_norm_silu(lib_dir: &str) -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=src/model/norm_silu.cpp");
    println!("cargo:rerun-if-changed=src/model/norm_silu_rows.inc");
    let root = std::path::Path::new(lib_dir)
        .parent()
        .ok_or("libtorch's lib folder has no parent")?;
    let include = root.join("include");
    let abi = env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".to_owned());
    let mut build = cc::Build::new();
    build
        .cpp(true)
        .file("src/model/norm_silu.cpp")
        .include(&include)
        .include(include.join("torch/csrc/api/include"))
        .flag("-std=c++17")
        .flag("-O3")
        // No errno and no FP traps: lets the compiler inline sqrt and if-convert the clamps,
        // so the row loops vectorize; results are the same IEEE arithmetic.
        .flag("-fno-math-errno")
        .flag("-fno-trapping-math")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .warnings(false);
    // at::parallel_for is an inline OpenMP loop in a libtorch built with OpenMP: it runs on
    // libtorch's own threads only when this file is compiled with -fopenmp and linked to the
    // same libgomp that libtorch loads (its lib folder's libgomp.so.1). Without it the
    // function runs on one thread.
    if std::path::Path::new(lib_dir).join("libgomp.so.1").exists() {
        build.flag("-fopenmp");
        println!("cargo:rustc-link-arg=-l:libgomp.so.1");
    } else {
        build.flag("-fopenmp-simd");
    }
    build.try_compile("lps_norm_silu")?;
    Ok(())
}
