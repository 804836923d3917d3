//! The library logs through `tracing` and prints nothing: no `println!`, `print!`,
//! `eprintln!`, `eprint!` or `dbg!` in `src/` outside the places whose point is to
//! write to the user of a command, [`ALLOWED`]. Macro calls are found in code and
//! inside other macros' arguments (`tokio::select!`, `format!`, ...); doc comments and
//! `#[cfg(test)]` items (a unit test may print diagnostics the harness captures) are
//! not checked.

use crate::layers::is_test_only;
use std::path::{Path, PathBuf};
use syn::visit::Visit;

/// Files (or directories, ending in `/`) under `src/` that may print: the binary, and
/// `armcal plan`'s command, which lives in the library so the planner's unit tests can
/// parse its arguments.
const ALLOWED: &[&str] = &["main.rs", "cli/", "planner/cli.rs"];

/// The macros that write to stdout or stderr.
const PRINTING: &[&str] = &["println", "print", "eprintln", "eprint", "dbg"];

/// Printing macros named in a macro's arguments (`name !`), at any depth.
fn printing_in_tokens(tokens: proc_macro2::TokenStream, out: &mut Vec<String>) {
    let mut previous: Option<String> = None;
    for t in tokens {
        match t {
            proc_macro2::TokenTree::Ident(i) => {
                previous = Some(i.to_string());
                continue;
            }
            proc_macro2::TokenTree::Punct(p) if p.as_char() == '!' => {
                if let Some(name) = previous.take().filter(|n| PRINTING.contains(&n.as_str())) {
                    out.push(name);
                }
            }
            proc_macro2::TokenTree::Group(g) => printing_in_tokens(g.stream(), out),
            _ => {}
        }
        previous = None;
    }
}

#[derive(Default)]
struct Finder {
    found: Vec<String>,
}

impl<'ast> Visit<'ast> for Finder {
    fn visit_item_mod(&mut self, m: &'ast syn::ItemMod) {
        if !is_test_only(&m.attrs) {
            syn::visit::visit_item_mod(self, m);
        }
    }
    fn visit_item_fn(&mut self, f: &'ast syn::ItemFn) {
        if !is_test_only(&f.attrs) {
            syn::visit::visit_item_fn(self, f);
        }
    }
    fn visit_item_impl(&mut self, i: &'ast syn::ItemImpl) {
        if !is_test_only(&i.attrs) {
            syn::visit::visit_item_impl(self, i);
        }
    }
    fn visit_impl_item_fn(&mut self, f: &'ast syn::ImplItemFn) {
        if !is_test_only(&f.attrs) {
            syn::visit::visit_impl_item_fn(self, f);
        }
    }
    fn visit_macro(&mut self, m: &'ast syn::Macro) {
        if let Some(name) = m.path.segments.last().map(|s| s.ident.to_string())
            && PRINTING.contains(&name.as_str())
        {
            self.found.push(name);
        }
        printing_in_tokens(m.tokens.clone(), &mut self.found);
    }
}

/// The printing macros of one file's text, outside test-only items.
fn printing_macros(text: &str) -> Result<Vec<String>, String> {
    let file = syn::parse_file(text).map_err(|e| e.to_string())?;
    let mut f = Finder::default();
    f.visit_file(&file);
    Ok(f.found)
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .expect("read src")
        .map(|e| e.expect("dir entry").path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn the_library_prints_nothing() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut offenders = Vec::new();
    let mut checked = 0;
    for p in &files {
        let rel = p
            .strip_prefix(&src)
            .expect("under src")
            .to_string_lossy()
            .replace('\\', "/");
        if ALLOWED
            .iter()
            .any(|a| rel == *a || (a.ends_with('/') && rel.starts_with(a)))
        {
            continue;
        }
        let text = std::fs::read_to_string(p).expect("read source");
        let found = printing_macros(&text).unwrap_or_else(|e| panic!("{rel}: {e}"));
        checked += 1;
        if !found.is_empty() {
            offenders.push(format!("{rel}: {}", found.join(", ")));
        }
    }
    assert!(
        checked > 100,
        "only {checked} files read under {}",
        src.display()
    );
    assert!(
        offenders.is_empty(),
        "log through tracing instead of printing (or add the file to ALLOWED if printing to the user is its point):\n{}",
        offenders.join("\n")
    );
}

#[test]
fn checker_finds_prints_in_code_and_macros_but_not_in_tests_or_docs() {
    let text = r#"
        //! println!("in a doc");
        /// eprintln!("in a doc");
        fn f() { eprintln!("x"); }
        impl S { fn g() { tokio::select! { _ = a => { std::println!("y") } } } }
        #[cfg(test)]
        mod tests { fn h() { eprintln!("fine in a test"); } }
        #[cfg(test)]
        fn helper() { dbg!(1); }
    "#;
    assert_eq!(
        printing_macros(text).expect("parses"),
        vec!["eprintln".to_string(), "println".to_string()]
    );
    assert!(
        printing_macros("fn f() { tracing::warn!(\"x\"); format!(\"{}\", 1); }")
            .expect("parses")
            .is_empty()
    );
}
