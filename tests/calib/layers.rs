//! The layer rule of ARCHITECTURE.md, checked on the library's source.
//!
//! Every `crate::`, `super::` and `self::` path in `src/` (use trees, paths in code,
//! and paths inside macro calls and attributes) is an edge from the file it stands in
//! to the module file that defines what it names; a name a module re-exports with
//! `pub use child::Name` resolves to the child that defines it. Two rules:
//!
//! 1. An edge between top-level modules must point down the layer list [`LAYERS`].
//! 2. Within a top-level module, files form no cycle. Edges between a module file and
//!    its own descendants do not count: a `mod.rs` declares and re-exports its parts,
//!    and a part may use what its parent defines.
//!
//! Unit tests (`#[cfg(test)]` items) may reach up for fixtures (the simulator, the
//! experiments' problem builders) and are not checked. The binary (`src/main.rs`,
//! `src/cli/`) is the top layer by construction and is not read.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use syn::visit::Visit;

/// The layers, lowest first; a module may use modules of lower layers only. Keep in
/// step with ARCHITECTURE.md.
const LAYERS: &[&[&str]] = &[
    &["geometry"],
    &["camera_model", "kinematics"],
    &["target"],
    &["vision"],
    &["calib"],
    &["dataset"],
    &["sim"],
    &["export"],
    &["hardware"],
    &["planner"],
    &["validation"],
    &["config", "experiments", "store"],
    &["jobs"],
    &["service"],
    &["api"],
    &["fuzzing"],
];

/// Violations that existed when the check was written and are being removed; the
/// test fails when one of them disappears, so the list only ever shrinks. Each entry
/// is an edge `from -> to` (top-level modules) or a cycle `cycle: a, b, ...` (files).
const KNOWN: &[&str] = &[];

/// A module path (`["calib", "solve"]`); the crate root is empty.
type ModPath = Vec<String>;

/// One source file of the library.
struct SourceFile {
    module: ModPath,
    text: String,
}

fn module_of(rel: &Path) -> Option<ModPath> {
    let mut parts: Vec<String> = rel
        .iter()
        .map(|p| p.to_string_lossy().into_owned())
        .collect();
    let last = parts.pop()?;
    let stem = last.strip_suffix(".rs")?;
    if stem != "mod" && stem != "lib" {
        parts.push(stem.to_string());
    }
    Some(parts)
}

fn read_sources(src: &Path) -> Vec<SourceFile> {
    fn walk(dir: &Path, root: &Path, out: &mut Vec<SourceFile>) {
        let mut entries: Vec<_> = std::fs::read_dir(dir)
            .expect("read src")
            .map(|e| e.expect("dir entry").path())
            .collect();
        entries.sort();
        for p in entries {
            let rel = p.strip_prefix(root).expect("under src");
            if rel == Path::new("main.rs") || rel.starts_with("cli") {
                continue;
            }
            if p.is_dir() {
                walk(&p, root, out);
            } else if let Some(module) = module_of(rel) {
                let text = std::fs::read_to_string(&p).expect("read source");
                out.push(SourceFile { module, text });
            }
        }
    }
    let mut out = Vec::new();
    walk(src, src, &mut out);
    out
}

/// Whether an item is `#[cfg(test)]` (also used by `no_print`).
pub(crate) fn is_test_only(attrs: &[syn::Attribute]) -> bool {
    attrs.iter().any(|a| {
        a.path().is_ident("cfg")
            && a.meta
                .require_list()
                .map(|l| {
                    l.tokens
                        .clone()
                        .into_iter()
                        .any(|t| matches!(&t, proc_macro2::TokenTree::Ident(i) if i == "test"))
                })
                .unwrap_or(false)
    })
}

/// Paths a file refers to, relative to the module they stand in.
#[derive(Default)]
struct Collector {
    /// Module stack (inline non-test modules nest).
    stack: Vec<ModPath>,
    /// Child modules declared in each module on the stack (`mod x;` or `mod x {}`).
    children: Vec<BTreeSet<String>>,
    /// Absolute module paths referred to (unresolved beyond the prefix rules).
    refs: Vec<ModPath>,
    /// `pub use` re-exports of the file's own module: name -> absolute path.
    reexports: Vec<(String, ModPath)>,
}

impl Collector {
    fn here(&self) -> &ModPath {
        self.stack.last().expect("module stack")
    }

    /// Absolute form of a path's leading segments, if it names something of this crate.
    fn absolute(&self, segments: &[String]) -> Option<ModPath> {
        let first = segments.first()?;
        let here = self.here().clone();
        let (base, rest) = match first.as_str() {
            "crate" => (Vec::new(), &segments[1..]),
            "self" => (here, &segments[1..]),
            "super" => {
                let mut base = here;
                let mut i = 0;
                while segments.get(i).map(String::as_str) == Some("super") {
                    base.pop();
                    i += 1;
                }
                (base, &segments[i..])
            }
            name if self.children.last().is_some_and(|c| c.contains(name)) => (here, segments),
            _ => return None,
        };
        let mut out = base;
        out.extend(rest.iter().cloned());
        Some(out)
    }

    fn add(&mut self, segments: &[String]) {
        if let Some(p) = self.absolute(segments) {
            self.refs.push(p);
        }
    }

    fn use_tree(&mut self, prefix: &mut Vec<String>, tree: &syn::UseTree, public: bool) {
        match tree {
            syn::UseTree::Path(p) => {
                prefix.push(p.ident.to_string());
                self.use_tree(prefix, &p.tree, public);
                prefix.pop();
            }
            syn::UseTree::Name(n) => {
                let mut full = prefix.clone();
                let name = n.ident.to_string();
                if name != "self" {
                    full.push(name.clone());
                }
                self.add(&full);
                if public && let Some(abs) = self.absolute(&full) {
                    let local = if name == "self" {
                        prefix.last().cloned().unwrap_or_default()
                    } else {
                        name
                    };
                    self.reexports.push((local, abs));
                }
            }
            syn::UseTree::Rename(r) => {
                let mut full = prefix.clone();
                full.push(r.ident.to_string());
                self.add(&full);
                if public && let Some(abs) = self.absolute(&full) {
                    self.reexports.push((r.rename.to_string(), abs));
                }
            }
            syn::UseTree::Glob(_) => self.add(prefix),
            syn::UseTree::Group(g) => {
                for t in &g.items {
                    self.use_tree(prefix, t, public);
                }
            }
        }
    }

    /// `crate :: a :: b` and `super :: ...` sequences in a token stream.
    fn tokens(&mut self, tokens: proc_macro2::TokenStream) {
        use proc_macro2::TokenTree;
        let list: Vec<TokenTree> = tokens.into_iter().collect();
        let mut i = 0;
        while i < list.len() {
            match &list[i] {
                TokenTree::Group(g) => self.tokens(g.stream()),
                TokenTree::Ident(id) if id == "crate" || id == "super" => {
                    let mut segs = vec![id.to_string()];
                    let mut j = i + 1;
                    loop {
                        let colons = matches!(&list.get(j), Some(TokenTree::Punct(p)) if p.as_char() == ':')
                            && matches!(&list.get(j + 1), Some(TokenTree::Punct(p)) if p.as_char() == ':');
                        match (colons, list.get(j + 2)) {
                            (true, Some(TokenTree::Ident(next))) => {
                                segs.push(next.to_string());
                                j += 3;
                            }
                            _ => break,
                        }
                    }
                    self.add(&segs);
                    i = j;
                    continue;
                }
                _ => {}
            }
            i += 1;
        }
    }
}

impl<'ast> Visit<'ast> for Collector {
    fn visit_item(&mut self, item: &'ast syn::Item) {
        let attrs: &[syn::Attribute] = match item {
            syn::Item::Const(i) => &i.attrs,
            syn::Item::Enum(i) => &i.attrs,
            syn::Item::Fn(i) => &i.attrs,
            syn::Item::Impl(i) => &i.attrs,
            syn::Item::Mod(i) => &i.attrs,
            syn::Item::Static(i) => &i.attrs,
            syn::Item::Struct(i) => &i.attrs,
            syn::Item::Trait(i) => &i.attrs,
            syn::Item::Type(i) => &i.attrs,
            syn::Item::Use(i) => &i.attrs,
            syn::Item::Macro(i) => &i.attrs,
            _ => &[],
        };
        if is_test_only(attrs) {
            return;
        }
        match item {
            syn::Item::Use(u) => {
                let public = matches!(u.vis, syn::Visibility::Public(_));
                let at_file_level = self.stack.len() == 1;
                let before = self.reexports.len();
                self.use_tree(&mut Vec::new(), &u.tree, public);
                if !at_file_level {
                    self.reexports.truncate(before);
                }
            }
            syn::Item::Mod(m) => {
                if let Some((_, items)) = &m.content {
                    let mut inner = self.here().clone();
                    inner.push(m.ident.to_string());
                    self.stack.push(inner);
                    self.children.push(BTreeSet::new());
                    for i in items {
                        self.visit_item(i);
                    }
                    self.children.pop();
                    self.stack.pop();
                }
            }
            _ => syn::visit::visit_item(self, item),
        }
    }

    fn visit_impl_item(&mut self, item: &'ast syn::ImplItem) {
        let attrs = match item {
            syn::ImplItem::Fn(f) => &f.attrs,
            syn::ImplItem::Const(c) => &c.attrs,
            _ => return syn::visit::visit_impl_item(self, item),
        };
        if !is_test_only(attrs) {
            syn::visit::visit_impl_item(self, item);
        }
    }

    fn visit_path(&mut self, path: &'ast syn::Path) {
        let segs: Vec<String> = path.segments.iter().map(|s| s.ident.to_string()).collect();
        if matches!(
            segs.first().map(String::as_str),
            Some("crate" | "super" | "self")
        ) {
            self.add(&segs);
        }
        syn::visit::visit_path(self, path);
    }

    fn visit_macro(&mut self, mac: &'ast syn::Macro) {
        self.visit_path(&mac.path);
        self.tokens(mac.tokens.clone());
    }

    fn visit_attribute(&mut self, attr: &'ast syn::Attribute) {
        if let syn::Meta::List(l) = &attr.meta {
            self.tokens(l.tokens.clone());
        }
    }
}

/// Declared child modules of a file (`mod x;` and inline `mod x { }`), test ones too
/// (so that `use tests::...` is not mistaken for a crate).
fn declared_children(file: &syn::File) -> BTreeSet<String> {
    file.items
        .iter()
        .filter_map(|i| match i {
            syn::Item::Mod(m) => Some(m.ident.to_string()),
            _ => None,
        })
        .collect()
}

/// The dependency graph between module files.
struct Graph {
    /// Known file modules.
    files: BTreeSet<ModPath>,
    /// Edges between file modules (resolved), without self-edges.
    edges: BTreeSet<(ModPath, ModPath)>,
}

fn build_graph(sources: &[SourceFile]) -> Result<Graph, String> {
    let files: BTreeSet<ModPath> = sources.iter().map(|s| s.module.clone()).collect();
    let mut refs: BTreeMap<ModPath, Vec<ModPath>> = BTreeMap::new();
    let mut reexports: BTreeMap<ModPath, BTreeMap<String, ModPath>> = BTreeMap::new();
    for s in sources {
        let file = syn::parse_file(&s.text).map_err(|e| format!("{:?}: {e}", s.module))?;
        let mut c = Collector {
            stack: vec![s.module.clone()],
            children: vec![declared_children(&file)],
            ..Default::default()
        };
        c.visit_file(&file);
        refs.insert(s.module.clone(), c.refs);
        reexports.insert(s.module.clone(), c.reexports.into_iter().collect());
    }
    // The file that defines an absolute path: its longest file-module prefix, then
    // through that module's re-exports as long as they lead elsewhere.
    let resolve = |path: &ModPath| -> Option<ModPath> {
        let mut path = path.clone();
        for _ in 0..16 {
            let len = (0..=path.len())
                .rev()
                .find(|&n| files.contains(&path[..n]))?;
            let file = path[..len].to_vec();
            let next = path.get(len).and_then(|name| {
                reexports
                    .get(&file)
                    .and_then(|r| r.get(name))
                    .map(|target| {
                        let mut t = target.clone();
                        t.extend(path[len + 1..].iter().cloned());
                        t
                    })
            });
            match next {
                Some(t) if t != path => path = t,
                _ => return Some(file),
            }
        }
        None
    };
    let mut edges = BTreeSet::new();
    for (from, targets) in &refs {
        for t in targets {
            if let Some(to) = resolve(t)
                && &to != from
                && !to.is_empty()
            {
                edges.insert((from.clone(), to));
            }
        }
    }
    Ok(Graph { files, edges })
}

fn layer_of(top: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&top))
}

fn name(m: &ModPath) -> String {
    if m.is_empty() {
        "crate".into()
    } else {
        m.join("::")
    }
}

/// Every violation of the two rules, as stable strings.
fn violations(sources: &[SourceFile]) -> Result<BTreeSet<String>, String> {
    let g = build_graph(sources)?;
    let mut out = BTreeSet::new();
    for top in g.files.iter().filter_map(|f| f.first()) {
        if layer_of(top).is_none() {
            out.insert(format!("module {top} is in no layer"));
        }
    }
    // Rule 1.
    for (from, to) in &g.edges {
        let (Some(a), Some(b)) = (from.first(), to.first()) else {
            continue;
        };
        if a == b {
            continue;
        }
        if let (Some(la), Some(lb)) = (layer_of(a), layer_of(b))
            && lb >= la
        {
            out.insert(format!("{a} -> {b}"));
        }
    }
    // Rule 2: strongly connected components of the intra-module graph.
    let related = |a: &ModPath, b: &ModPath| a.starts_with(b) || b.starts_with(a);
    let nodes: Vec<&ModPath> = g.files.iter().collect();
    let index: BTreeMap<&ModPath, usize> = nodes.iter().enumerate().map(|(i, n)| (*n, i)).collect();
    let mut adj = vec![Vec::new(); nodes.len()];
    for (from, to) in &g.edges {
        if from.first() == to.first() && !related(from, to) {
            adj[index[from]].push(index[to]);
        }
    }
    for comp in strongly_connected(&adj) {
        if comp.len() > 1 {
            let mut names: Vec<String> = comp.iter().map(|&i| name(nodes[i])).collect();
            names.sort();
            out.insert(format!("cycle: {}", names.join(", ")));
        }
    }
    Ok(out)
}

/// Tarjan's algorithm (iterative enough for a few hundred files: recursion depth is
/// the longest path).
fn strongly_connected(adj: &[Vec<usize>]) -> Vec<Vec<usize>> {
    struct T<'a> {
        adj: &'a [Vec<usize>],
        index: Vec<Option<usize>>,
        low: Vec<usize>,
        on: Vec<bool>,
        stack: Vec<usize>,
        next: usize,
        out: Vec<Vec<usize>>,
    }
    fn visit(t: &mut T, v: usize) {
        t.index[v] = Some(t.next);
        t.low[v] = t.next;
        t.next += 1;
        t.stack.push(v);
        t.on[v] = true;
        for &w in &t.adj[v] {
            match t.index[w] {
                None => {
                    visit(t, w);
                    t.low[v] = t.low[v].min(t.low[w]);
                }
                Some(iw) if t.on[w] => t.low[v] = t.low[v].min(iw),
                _ => {}
            }
        }
        if Some(t.low[v]) == t.index[v] {
            let mut comp = Vec::new();
            while let Some(w) = t.stack.pop() {
                t.on[w] = false;
                comp.push(w);
                if w == v {
                    break;
                }
            }
            t.out.push(comp);
        }
    }
    let n = adj.len();
    let mut t = T {
        adj,
        index: vec![None; n],
        low: vec![0; n],
        on: vec![false; n],
        stack: Vec::new(),
        next: 0,
        out: Vec::new(),
    };
    for v in 0..n {
        if t.index[v].is_none() {
            visit(&mut t, v);
        }
    }
    t.out
}

#[test]
fn layers_point_down_and_modules_have_no_cycles() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let found = violations(&read_sources(&src)).expect("parse src");
    let known: BTreeSet<String> = KNOWN.iter().map(|s| s.to_string()).collect();
    let new: Vec<&String> = found.difference(&known).collect();
    let gone: Vec<&String> = known.difference(&found).collect();
    assert!(
        new.is_empty(),
        "dependencies against the layer rule of ARCHITECTURE.md:\n  {}",
        new.iter()
            .map(|s| s.as_str())
            .collect::<Vec<_>>()
            .join("\n  ")
    );
    assert!(gone.is_empty(), "fixed, remove from KNOWN: {gone:?}");
}

fn file(module: &str, text: &str) -> SourceFile {
    SourceFile {
        module: if module.is_empty() {
            Vec::new()
        } else {
            module.split("::").map(String::from).collect()
        },
        text: text.into(),
    }
}

#[test]
fn checker_finds_an_upward_edge_in_code_and_in_macros() {
    let base = || {
        vec![
            file("", "pub mod geometry; pub mod calib;"),
            file("geometry", "pub fn f() {}"),
            file("calib", "use crate::geometry::f;"),
        ]
    };
    assert!(violations(&base()).unwrap().is_empty());
    let mut up = base();
    up[1] = file("geometry", "pub fn f() { crate::calib::g(); }");
    assert_eq!(
        violations(&up).unwrap().into_iter().collect::<Vec<_>>(),
        ["geometry -> calib"]
    );
    let mut in_macro = base();
    in_macro[1] = file(
        "geometry",
        "pub fn f() { println!(\"{}\", crate::calib::X); }",
    );
    assert!(violations(&in_macro).unwrap().contains("geometry -> calib"));
    // Test code may reach up.
    let mut in_test = base();
    in_test[1] = file(
        "geometry",
        "pub fn f() {} #[cfg(test)] mod tests { use crate::calib::X; }",
    );
    assert!(violations(&in_test).unwrap().is_empty());
}

#[test]
fn checker_finds_a_cycle_through_a_reexport_and_super() {
    // solve uses paper through super::, paper uses solve's type through calib's re-export.
    let srcs = vec![
        file("", "pub mod calib;"),
        file("calib", "mod paper; mod solve; pub use solve::Method;"),
        file(
            "calib::solve",
            "pub enum Method {} fn s() { super::paper::p(); }",
        ),
        file("calib::paper", "use crate::calib::Method; pub fn p() {}"),
    ];
    assert_eq!(
        violations(&srcs).unwrap().into_iter().collect::<Vec<_>>(),
        ["cycle: calib::paper, calib::solve"]
    );
    // Parent and child may use each other.
    let parent_child = vec![
        file("", "pub mod calib;"),
        file("calib", "mod solve; pub struct S; fn f() { solve::g(); }"),
        file("calib::solve", "use super::S; pub fn g() {}"),
    ];
    assert!(violations(&parent_child).unwrap().is_empty());
}

/// Lines above which a source file must say at its top why it is that long.
const LONG_FILE_LINES: usize = 850;

/// A long source file says why in its module documentation (the size rule of
/// ARCHITECTURE.md): either the reason it stays one file, or that its length is its
/// unit tests, which must then be true (its code part under the limit).
#[test]
fn long_files_say_why() {
    fn walk(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).expect("read src") {
            let p = e.expect("dir entry").path();
            if p.is_dir() {
                walk(&p, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    let mut files = Vec::new();
    walk(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("src"),
        &mut files,
    );
    let mut unexplained = Vec::new();
    for p in files {
        let text = std::fs::read_to_string(&p).expect("read source");
        let lines = text.lines().count();
        if lines <= LONG_FILE_LINES {
            continue;
        }
        let doc: String = text
            .lines()
            .take_while(|l| l.starts_with("//!"))
            .collect::<Vec<_>>()
            .join(" ");
        let code = text
            .lines()
            .position(|l| l == "#[cfg(test)]")
            .unwrap_or(lines);
        let ok = doc.contains("Why one long file")
            || (doc.contains("the rest of the file is its unit tests") && code <= LONG_FILE_LINES);
        if !ok {
            unexplained.push(format!(
                "{} ({lines} lines, {code} before its tests)",
                p.display()
            ));
        }
    }
    assert!(
        unexplained.is_empty(),
        "long files without a reason at their top (split them, or say 'Why one long file: ...'):\n  {}",
        unexplained.join("\n  ")
    );
}
