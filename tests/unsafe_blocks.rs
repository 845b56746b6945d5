//! `unsafe` stays in src/vk/ and says why it is sound (docs/ARCHITECTURE.md, "Layers"):
//! - the crate root denies `unsafe_code`, allowed only on `mod vk`, which denies
//!   `unsafe_op_in_unsafe_fn` (so every unsafe operation sits in a block) and warns on
//!   clippy's `undocumented_unsafe_blocks`;
//! - every `unsafe` block or impl in src/vk has a `// SAFETY:` comment on its line or in the
//!   comment lines right above it, and every `unsafe fn` a `# Safety` section in its docs;
//! - no `unsafe` appears outside src/vk (the compiler enforces it too; this names the line).
//!
//! Mutation seen to fail: deleting the `// SAFETY:` line above `destroy_buffer` in
//! src/vk/buffer.rs fails `every_unsafe_block_says_why` naming buffer.rs:51.

mod common;

use std::path::{Path, PathBuf};

use common::sources::rust_files;

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

/// The line without its `//` comment and without string literals' contents.
fn code_of(line: &str) -> String {
    let mut out = String::new();
    let mut in_str = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        if in_str {
            if c == '\\' {
                chars.next();
            } else if c == '"' {
                in_str = false;
                out.push('"');
            }
            continue;
        }
        if c == '"' {
            in_str = true;
            out.push('"');
        } else if c == '/' && chars.peek() == Some(&'/') {
            break;
        } else {
            out.push(c);
        }
    }
    out
}

/// (line index, what follows `unsafe`) for each `unsafe` keyword in the code of the file.
fn unsafe_uses(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let code = code_of(line);
        let mut rest = code.as_str();
        while let Some(at) = rest.find("unsafe") {
            let before = rest[..at].chars().last();
            let after = &rest[at + "unsafe".len()..];
            let word = before.is_some_and(|c| c.is_alphanumeric() || c == '_')
                || after.chars().next().is_some_and(|c| c.is_alphanumeric() || c == '_');
            if !word {
                out.push((i, after.trim_start().to_string()));
            }
            rest = after;
        }
    }
    out
}

fn documented(lines: &[&str], i: usize, marker: &str, prefix: &str) -> bool {
    if lines[i].contains(marker) {
        return true;
    }
    let mut j = i;
    while j > 0 {
        j -= 1;
        let t = lines[j].trim_start();
        if t.contains(marker) {
            return true;
        }
        if !(t.starts_with(prefix) || t.starts_with("#[")) {
            return false;
        }
    }
    false
}

#[test]
fn every_unsafe_block_says_why() {
    let mut files = Vec::new();
    rust_files(&src().join("vk"), &mut files);
    files.sort();
    let mut problems = Vec::new();
    let mut blocks = 0;
    for f in &files {
        let text = std::fs::read_to_string(f).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        for (i, after) in unsafe_uses(&text) {
            let at = format!("{}:{}", f.strip_prefix(src()).unwrap().display(), i + 1);
            if after.starts_with("extern") {
                continue; // an FFI callback's signature; its body's operations are blocks
            }
            if after.starts_with("fn") {
                if !documented(&lines, i, "# Safety", "///") {
                    problems.push(format!("{at}: `unsafe fn` without a `# Safety` section in its docs"));
                }
                continue;
            }
            blocks += 1;
            if !documented(&lines, i, "SAFETY:", "//") {
                problems.push(format!("{at}: `unsafe` without a `// SAFETY:` comment: {}", lines[i].trim()));
            }
        }
    }
    assert!(
        problems.is_empty(),
        "{} of {blocks} unsafe uses undocumented:\n  {}",
        problems.len(),
        problems.join("\n  ")
    );
    assert!(blocks > 50, "only {blocks} unsafe blocks seen in src/vk: is the scan reading the files?");
}

#[test]
fn unsafe_stays_in_vk() {
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    let vk = src().join("vk");
    let mut problems = Vec::new();
    for f in files.iter().filter(|f| !f.starts_with(&vk)) {
        let text = std::fs::read_to_string(f).unwrap();
        for (i, _) in unsafe_uses(&text) {
            problems.push(format!("{}:{}", f.strip_prefix(src()).unwrap().display(), i + 1));
        }
    }
    assert!(problems.is_empty(), "`unsafe` outside src/vk: {problems:?}");
    let lib = std::fs::read_to_string(src().join("lib.rs")).unwrap();
    assert!(lib.contains("#![deny(unsafe_code)]"), "lib.rs must deny unsafe_code");
    let allows: Vec<&str> = lib.lines().filter(|l| l.contains("allow(unsafe_code)")).collect();
    assert_eq!(allows, ["#[allow(unsafe_code)]"], "one allow, on mod vk");
    assert!(lib.contains("#[allow(unsafe_code)]\npub mod vk;"), "the allow must sit on `pub mod vk;`");
    let main = std::fs::read_to_string(src().join("main.rs")).unwrap();
    assert!(main.contains("#![forbid(unsafe_code)]"), "the binary forbids unsafe_code");
    let vk_mod = std::fs::read_to_string(vk.join("mod.rs")).unwrap();
    for lint in ["#![deny(unsafe_op_in_unsafe_fn)]", "#![warn(clippy::undocumented_unsafe_blocks)]"] {
        assert!(vk_mod.contains(lint), "src/vk/mod.rs lacks {lint}");
    }
}

#[test]
fn the_scan_finds_keywords_not_words() {
    let uses = unsafe_uses("let a = unsafe { f() }; // unsafe here\nfn unsafe_thing() {}\nlet s = \"unsafe\";");
    assert_eq!(uses, vec![(0, "{ f() }; ".to_string())]);
}
