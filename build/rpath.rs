//! Shared build script of every package that links libtorch: embeds the libtorch folder as an
//! rpath in the package's binaries and tests, so nobody needs to export LD_LIBRARY_PATH.
//! `LIBTORCH` comes from `.cargo/config.toml` (the `.libtorch` link made by
//! `scripts/bootstrap-libtorch`); the link is resolved so that clones sharing one cache and one
//! target folder agree on the path.
use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    let Some(libtorch) = std::env::var_os("LIBTORCH") else {
        return;
    };
    let lib = PathBuf::from(libtorch).join("lib");
    let lib = lib.canonicalize().unwrap_or(lib);
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
}
