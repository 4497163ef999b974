//! Puts the MuJoCo library folder on the binary's rpath (mujoco-rs sets none) and links OSMesa,
//! so `cargo run` and `cargo test` need no LD_LIBRARY_PATH. Likewise puts libtorch's `lib/` folder
//! (the PyPI wheel from `tools/setup_torch.sh`, found through `LIBTORCH`) on the rpath.
use std::path::PathBuf;

fn main() {
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let mujoco =
        std::env::var("MUJOCO_DYNAMIC_LINK_DIR").map(PathBuf::from).unwrap_or_else(|_| root.join(".native/mujoco"));
    if !mujoco.join("libmujoco.so").exists() {
        println!("cargo::warning=MuJoCo not found in {}: run `bash tools/setup.sh` first", mujoco.display());
    }
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", mujoco.display());
    println!("cargo::rustc-link-lib=dylib=OSMesa");
    println!("cargo::rerun-if-changed=build.rs");
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");

    let libtorch = std::env::var("LIBTORCH").map(PathBuf::from).unwrap_or_else(|_| root.join(".native/libtorch"));
    // Resolve the symlink: the wheel's libraries find their CUDA siblings through $ORIGIN-relative
    // rpaths, which only work from the real site-packages location.
    let torch_lib = std::fs::canonicalize(libtorch.join("lib")).unwrap_or_else(|_| libtorch.join("lib"));
    if !torch_lib.join("libtorch_cpu.so").exists() {
        println!("cargo::warning=libtorch not found in {}: run `bash tools/setup_torch.sh` first", torch_lib.display());
    }
    println!("cargo::rustc-link-arg=-Wl,-rpath,{}", torch_lib.display());
    println!("cargo::rerun-if-env-changed=LIBTORCH");
}
