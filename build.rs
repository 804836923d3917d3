//! Rebuilds when a migration is added (sqlx::migrate! embeds the folder at compile time).
//! Writes the dashboard's file table (`$OUT_DIR/web_files.rs`, included by
//! `src/api/web.rs`) from what `web/` holds, so adding a file there needs no Rust edit.
//! With feature `ur-rtde`, also compiles the C ABI shim around the ur_rtde C++ library
//! (src/hardware/ur/ffi/shim.cpp) and links `librtde` from `UR_RTDE_DIR`.
fn main() {
    println!("cargo:rerun-if-changed=migrations");
    web_files::write();
    #[cfg(feature = "ur-rtde")]
    ur_rtde::build();
}

/// The table of embedded dashboard files: `(url path, content type, include_bytes!(file))`
/// for every file under `web/` with a served extension, sorted by path. `index.html` is
/// served at `/` and another top-level `NAME.html` at `/NAME`; everything else at its
/// path. Other files (READMEs, licences, `tsconfig.json`, `.d.ts` type declarations for
/// the type check) and hidden files or directories are not served.
mod web_files {
    use std::path::{Path, PathBuf};

    /// Extension and content type of what is served.
    const TYPES: &[(&str, &str)] = &[
        ("html", "text/html; charset=utf-8"),
        ("js", "text/javascript; charset=utf-8"),
        ("css", "text/css; charset=utf-8"),
        ("svg", "image/svg+xml"),
        ("png", "image/png"),
        ("ico", "image/x-icon"),
    ];

    pub fn write() {
        // A directory: cargo reruns when anything below it changes (a new file too);
        // include_bytes! already tracks the contents of the files listed.
        println!("cargo:rerun-if-changed=web");
        let manifest =
            std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR");
        let root = PathBuf::from(manifest).join("web");
        let mut files = Vec::new();
        walk(&root, &mut files);
        files.sort();
        let mut table = String::from("&[\n");
        for file in files {
            let rel = file
                .strip_prefix(&root)
                .expect("walked from the root")
                .to_str()
                .unwrap_or_else(|| panic!("web/: {} is not UTF-8", file.display()))
                .replace('\\', "/");
            let Some(mime) = content_type(&rel) else {
                continue;
            };
            let url = match rel.strip_suffix(".html") {
                Some("index") => "/".to_string(),
                Some(page) if !page.contains('/') => format!("/{page}"),
                _ => format!("/{rel}"),
            };
            let path = file.to_str().expect("checked above");
            table.push_str(&format!(
                "    ({url:?}, {mime:?}, include_bytes!({path:?})),\n"
            ));
        }
        table.push_str("]\n");
        let out = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
        std::fs::write(out.join("web_files.rs"), table).expect("writing web_files.rs");
    }

    fn content_type(rel: &str) -> Option<&'static str> {
        let name = rel.rsplit('/').next().unwrap_or(rel);
        let ext = name.rsplit_once('.')?.1;
        TYPES.iter().find(|(e, _)| *e == ext).map(|(_, t)| *t)
    }

    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        let entries =
            std::fs::read_dir(dir).unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()));
        for entry in entries {
            let entry = entry.unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()));
            let path = entry.path();
            if entry.file_name().to_string_lossy().starts_with('.') {
                continue;
            }
            if path.is_dir() {
                walk(&path, out);
            } else {
                out.push(path);
            }
        }
    }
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
