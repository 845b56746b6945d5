//! The crate's layers point one way (docs/ARCHITECTURE.md, "Layers"): a module may name only
//! modules of lower layers, or the few same-layer neighbours listed here. The test reads every
//! `crate::module` path in src/ (in `use` lines and inline), outside comments, so that a new
//! cycle fails here with the file and line that made it.
//!
//! Mutation seen to fail: `use crate::export::write_atomic;` in src/render/png.rs (the cycle
//! render → export → engine → render this layering removed) fails with "render (layer 2) names
//! export (layer 7)".

use std::collections::{BTreeMap, BTreeSet};
mod common;

use std::path::Path;

use common::sources::rust_files;

/// Lowest first. Leaves: no `crate::` paths but to each other's lower layers.
const LAYERS: &[&[&str]] = &[
    &["error", "files", "shaders"],
    &["vk"],
    &["grid", "volume", "render", "reference"],
    &["stages"],
    &["scene"],
    &["device_settings"],
    &["engine"],
    &["export"],
    &["demo", "bench", "viewer"],
];

/// Same-layer edges allowed (from, to); together they must stay acyclic.
const SIDEWAYS: &[(&str, &str)] = &[
    ("files", "error"),
    ("volume", "grid"),
    ("reference", "grid"),
    ("reference", "volume"),
    ("reference", "render"),
    ("bench", "demo"),
];

/// The CPU references are plain Rust: no Vulkan, no stages, nothing above them.
const PLAIN: &[(&str, &[&str])] = &[("reference", &["error", "grid", "volume", "render"])];

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

/// The top-level module a file belongs to (src/grid/bricks.rs → grid, src/engine/frame.rs → engine).
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap();
    let first = rel.components().next().unwrap().as_os_str().to_string_lossy().into_owned();
    first.trim_end_matches(".rs").to_string()
}

/// Every `crate::name` on the line, outside a `//` comment.
fn crate_paths(line: &str) -> Vec<String> {
    let code = line.split("//").next().unwrap_or("");
    let mut out = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        let after = &rest[i + "crate::".len()..];
        let name: String = after.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
        let before = rest[..i].chars().last();
        // `vkdeform::crate::` cannot occur; a preceding identifier character means another word.
        if !name.is_empty() && !before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_' || c == '$') {
            out.push(name);
        }
        rest = after;
    }
    out
}

#[test]
fn layers_point_one_way() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut edges: BTreeMap<(String, String), String> = BTreeMap::new();
    let mut problems = Vec::new();
    for f in &files {
        let module = module_of(&src, f);
        if module == "lib" || module == "main" || module == "cli" {
            // The crate root declares the modules; the binary (main.rs and its cli/ modules)
            // uses the library as `vkdeform::`, and its `crate::` is the binary's own.
            continue;
        }
        let Some(from) = layer_of(&module) else {
            problems.push(format!("{}: module `{module}` is in no layer of tests/layers.rs", f.display()));
            continue;
        };
        let text = std::fs::read_to_string(f).unwrap();
        for (n, line) in text.lines().enumerate() {
            for target in crate_paths(line) {
                if target == module {
                    continue;
                }
                let at = format!("{}:{}", f.strip_prefix(&src).unwrap().display(), n + 1);
                let Some(to) = layer_of(&target) else {
                    problems.push(format!("{at}: `crate::{target}` is in no layer"));
                    continue;
                };
                let sideways = SIDEWAYS.contains(&(module.as_str(), target.as_str()));
                if to > from || (to == from && !sideways) {
                    problems.push(format!("{at}: {module} (layer {from}) names {target} (layer {to})"));
                }
                if let Some((_, allowed)) = PLAIN.iter().find(|(m, _)| *m == module) {
                    if !allowed.contains(&target.as_str()) {
                        problems.push(format!("{at}: {module} must stay plain Rust but names {target}"));
                    }
                }
                edges.entry((module.clone(), target)).or_insert(at);
            }
        }
    }
    // The sideways edges in use must not form a cycle (the layers themselves cannot).
    let graph: BTreeMap<&str, BTreeSet<&str>> = edges.keys().fold(BTreeMap::new(), |mut g, (a, b)| {
        g.entry(a.as_str()).or_default().insert(b.as_str());
        g
    });
    fn reaches<'a>(
        g: &BTreeMap<&'a str, BTreeSet<&'a str>>,
        from: &'a str,
        to: &str,
        seen: &mut BTreeSet<&'a str>,
    ) -> bool {
        g.get(from).is_some_and(|next| next.iter().any(|&n| n == to || (seen.insert(n) && reaches(g, n, to, seen))))
    }
    for ((a, b), at) in &edges {
        if reaches(&graph, b, a, &mut BTreeSet::new()) {
            problems.push(format!("{at}: {a} → {b} closes a cycle"));
        }
    }
    assert!(problems.is_empty(), "layering broken:\n  {}", problems.join("\n  "));
    // The test must see the crate: these edges exist today.
    for (a, b) in [("engine", "stages"), ("stages", "vk"), ("export", "engine"), ("render", "files")] {
        assert!(edges.contains_key(&(a.to_string(), b.to_string())), "expected {a} → {b} to be seen");
    }
}

#[test]
fn the_parser_reads_paths_and_skips_comments() {
    assert_eq!(crate_paths("use crate::grid::ModelBox;"), vec!["grid"]);
    assert_eq!(crate_paths("    let x = crate::volume::nifti::load(p)?; // crate::engine"), vec!["volume"]);
    assert_eq!(crate_paths("//! see crate::engine"), Vec::<String>::new());
    assert_eq!(crate_paths("a(crate::files::write_atomic(d), crate::error::Error::x)"), vec!["files", "error"]);
}
