//! Writes the C header include/mpo_ahrs.h from the library's source, so that the header always
//! declares what the library exports.

use std::path::Path;

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let src = dir.join("src/lib.rs");
    println!("cargo:rerun-if-changed={}", src.display());
    println!("cargo:rerun-if-changed={}", dir.join("cbindgen.toml").display());
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("crates/ffi/cbindgen.toml");
    cbindgen::Builder::new()
        .with_config(config)
        .with_src(&src)
        .generate()
        .expect("cbindgen could not read crates/ffi/src/lib.rs")
        .write_to_file(dir.join("include/mpo_ahrs.h"));
}
