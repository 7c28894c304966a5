//! Writes the C header include/mpo_ahrs.h from the library's source and the core's output row,
//! so that the header always declares what the library exports.

use std::path::Path;

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    // The output row is the core's own struct.
    let sources = [dir.join("src/lib.rs"), dir.join("../core/src/driver.rs")];
    for src in &sources {
        println!("cargo:rerun-if-changed={}", src.display());
    }
    println!("cargo:rerun-if-changed={}", dir.join("cbindgen.toml").display());
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("crates/ffi/cbindgen.toml");
    sources
        .iter()
        .fold(cbindgen::Builder::new().with_config(config), |b, src| b.with_src(src))
        .generate()
        .expect("cbindgen could not read the library's source")
        .write_to_file(dir.join("include/mpo_ahrs.h"));
}
