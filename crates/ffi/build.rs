//! Generates the C header from the library's source and the core's structs it exports (the
//! output row, the settings), beside the library in the target directory
//! (`target/PROFILE/mpo_ahrs.h`). The committed `include/mpo_ahrs.h` must equal it: the test
//! suite checks that (`tests/test_ffi.py`), so the header cannot fall behind the library.

use std::path::{Path, PathBuf};

/// The core's files that define what the header declares.
const CORE_SOURCES: [&str; 9] = [
    "driver.rs",
    "model/noise.rs",
    "aiding/gps.rs",
    "aiding/heading_sources.rs",
    "aiding/disturbance.rs",
    "filter/euler/mod.rs",
    "filter/euler/mpo.rs",
    "filter/error_state/mod.rs",
    "filter/error_state/esmpo.rs",
];

fn main() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let sources: Vec<PathBuf> = std::iter::once(dir.join("src/lib.rs"))
        .chain(CORE_SOURCES.iter().map(|f| dir.join("../core/src").join(f)))
        .collect();
    for src in &sources {
        println!("cargo:rerun-if-changed={}", src.display());
    }
    println!("cargo:rerun-if-changed={}", dir.join("cbindgen.toml").display());
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("crates/ffi/cbindgen.toml");
    // OUT_DIR is target/PROFILE/build/PACKAGE-HASH/out: the header goes to target/PROFILE.
    let out_dir = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    let profile_dir = out_dir.ancestors().nth(3).expect("OUT_DIR inside the target directory");
    sources
        .iter()
        .fold(cbindgen::Builder::new().with_config(config), |b, src| b.with_src(src))
        .generate()
        .expect("cbindgen could not read the library's source")
        .write_to_file(profile_dir.join("mpo_ahrs.h"));
}
