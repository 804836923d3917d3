//! Rebuilds when a migration is added (sqlx::migrate! embeds the folder at compile time).
//! With feature `ur-rtde`, also compiles the C ABI shim around the ur_rtde C++ library
//! (src/hardware/ur/ffi/shim.cpp) and links `librtde` from `UR_RTDE_DIR`.
fn main() {
    println!("cargo:rerun-if-changed=migrations");
    #[cfg(feature = "ur-rtde")]
    ur_rtde::build();
}

#[cfg(feature = "ur-rtde")]
mod ur_rtde {
    use std::path::PathBuf;

    const SHIM: &str = "src/hardware/ur/ffi/shim.cpp";
    const HOWTO: &str = "build and install ur_rtde's C++ library as README.md's \"ur_rtde (optional)\" section shows, then set UR_RTDE_DIR to its install prefix (the directory holding include/ur_rtde/ and lib/librtde.so)";

    pub fn build() {
        println!("cargo:rerun-if-env-changed=UR_RTDE_DIR");
        println!("cargo:rerun-if-changed={SHIM}");
        let Some(dir) = std::env::var_os("UR_RTDE_DIR").map(PathBuf::from) else {
            fail(&format!(
                "feature `ur-rtde` needs UR_RTDE_DIR, which is not set; {HOWTO}"
            ));
        };
        let include = dir.join("include");
        let header = include.join("ur_rtde").join("rtde_receive_interface.h");
        if !header.is_file() {
            fail(&format!(
                "UR_RTDE_DIR={} has no {}; {HOWTO}",
                dir.display(),
                header.display()
            ));
        }
        let Some(lib) = ["lib", "lib64"]
            .iter()
            .map(|l| dir.join(l))
            .find(|l| l.join("librtde.so").exists())
        else {
            fail(&format!(
                "UR_RTDE_DIR={} has no lib/librtde.so (nor lib64/); {HOWTO}",
                dir.display()
            ));
        };
        cc::Build::new()
            .cpp(true)
            .std("c++14")
            .file(SHIM)
            // -isystem: ur_rtde's own headers are not ours to warn about.
            .flag("-isystem")
            .flag(include.as_os_str())
            .warnings(true)
            .compile("armcal_urrtde_shim");
        println!("cargo:rustc-link-search=native={}", lib.display());
        println!("cargo:rustc-link-lib=dylib=rtde");
        // Test and program binaries find librtde.so where it was installed.
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    }

    fn fail(msg: &str) -> ! {
        eprintln!("error: {msg}");
        panic!("{msg}");
    }
}
