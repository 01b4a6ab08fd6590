//! Builds the small C shim over the libjpeg API used by the fused
//! decode-and-undistort path (`src/undistort/rawjpeg.c`), linked
//! against the system libjpeg-turbo (Debian `libjpeg62-turbo-dev`).

fn main() {
    let shim = "src/undistort/rawjpeg.c";
    println!("cargo:rerun-if-changed={shim}");
    cc::Build::new().file(shim).opt_level(2).warnings(true).compile("gaitrig_rawjpeg");
    println!("cargo:rustc-link-lib=jpeg");
}
