//! docs/ARCHITECTURE.md names only what exists: every repository path and every crate-rooted
//! Rust item in its backticked spans is checked against the tree, and so is every relative
//! link target.
//!
//! The rules, applied to each inline code span (fenced code blocks are skipped):
//! - **A path**: a span without whitespace, `{`, `<`, `…` or `*`, not starting with `-`, that
//!   contains `/` or ends in `.rs`, `.md`, `.toml`, `.sh` or `.py`. It is written from the
//!   repository root (`common/src/service/ports.rs`, not `service/ports.rs`) and must exist there
//!   as a file or folder (a trailing `/` names a folder).
//! - **An item**: a span of `::`-separated identifiers (`common::gate::CommandGate`,
//!   `controller::Supervisor::on_state`). Its first segment must be a workspace crate (`common`,
//!   `controller`, `plant_sim`, `monitor`, `servo_loop`): an item named without its crate cannot
//!   be checked and fails. Its last segment must be declared `pub` (`pub fn`, `struct`, `enum`,
//!   `trait`, `type`, `const`, `static`, `mod`, or named in a `pub use`) somewhere under that
//!   crate's `src/` (`pub(crate)` does not count).
//! - Anything else (`lockstep`, `--mode`, `report.json`) is a word, not checked.
//!
//! A markdown link `[text](target)` that is not a URL must resolve relative to docs/.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use std::collections::BTreeSet;
use std::path::Path;

const DOC: &str = "docs/ARCHITECTURE.md";
const PATH_ENDINGS: [&str; 5] = [".rs", ".md", ".toml", ".sh", ".py"];
const CRATES: [(&str, &str); 5] = [
    ("common", "common/src"),
    ("controller", "controller/src"),
    ("plant_sim", "plant-sim/src"),
    ("monitor", "monitor/src"),
    ("servo_loop", "servo-loop/src"),
];

/// The inline code spans of `text`, fenced blocks left out.
fn code_spans(text: &str) -> Vec<String> {
    let mut prose = String::new();
    let mut fenced = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
        } else if !fenced {
            prose.push_str(line);
            prose.push('\n');
        }
    }
    prose.split('`').skip(1).step_by(2).map(str::to_owned).collect()
}

/// The relative link targets of `text` (`](target)`, URLs and anchors left out).
fn link_targets(text: &str) -> Vec<String> {
    text.split("](")
        .skip(1)
        .filter_map(|rest| rest.split(')').next())
        .map(|t| t.split('#').next().unwrap_or_default().to_owned())
        .filter(|t| !t.is_empty() && !t.contains("://"))
        .collect()
}

fn is_path(span: &str) -> bool {
    !span.is_empty()
        && !span.starts_with('-')
        && !span.chars().any(|c| c.is_whitespace() || "{<…*".contains(c))
        && (span.contains('/') || PATH_ENDINGS.iter().any(|e| span.ends_with(e)))
}

fn is_ident(s: &str) -> bool {
    s.chars().next().is_some_and(|c| c.is_alphabetic() || c == '_')
        && s.chars().all(|c| c.is_alphanumeric() || c == '_')
}

fn is_item(span: &str) -> bool {
    span.contains("::") && span.split("::").all(is_ident)
}

/// Every name declared `pub` in the `.rs` files under `dir`.
fn pub_names(dir: &Path, names: &mut BTreeSet<String>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            pub_names(&path, names);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let text = std::fs::read_to_string(&path).unwrap();
            let mut in_use = false;
            for line in text.lines() {
                let line = line.trim_start();
                if let Some(rest) = line.strip_prefix("pub use ") {
                    in_use = true;
                    names.extend(idents(rest));
                } else if in_use {
                    names.extend(idents(line));
                } else if let Some(rest) = line.strip_prefix("pub ") {
                    names.extend(declared(rest));
                }
                if in_use && line.contains(';') {
                    in_use = false;
                }
            }
        }
    }
}

/// The name a `pub` declaration (`rest`, after `pub `) declares, if it declares an item.
fn declared(rest: &str) -> Option<String> {
    let mut words = rest.split(|c: char| !(c.is_alphanumeric() || c == '_')).filter(|w| !w.is_empty());
    let mut kind = words.next()?;
    // `pub const fn`, `pub unsafe fn`, `pub async fn`: the qualifier before `fn`.
    while ["unsafe", "async", "extern"].contains(&kind) || (kind == "const" && rest.starts_with("const fn")) {
        kind = words.next()?;
    }
    let kinds = ["fn", "struct", "enum", "trait", "type", "const", "static", "mod"];
    kinds.contains(&kind).then(|| words.next().map(str::to_owned)).flatten()
}

fn idents(s: &str) -> impl Iterator<Item = String> + '_ {
    s.split(|c: char| !(c.is_alphanumeric() || c == '_')).filter(|w| is_ident(w)).map(str::to_owned)
}

/// What of `text` (a doc at `doc_dir`, relative to the repository root `root`) is missing:
/// one line per path, item or link.
fn missing(text: &str, root: &Path, doc_dir: &Path) -> (usize, Vec<String>) {
    let pub_of: Vec<(&str, BTreeSet<String>)> = CRATES
        .iter()
        .map(|(name, src)| {
            let mut names = BTreeSet::new();
            pub_names(&root.join(src), &mut names);
            (*name, names)
        })
        .collect();
    let mut checked = 0;
    let mut missing = Vec::new();
    for span in code_spans(text) {
        if is_path(&span) {
            checked += 1;
            if !root.join(&span).exists() {
                missing.push(format!("path `{span}`: no such file or folder from the repository root"));
            }
        } else if is_item(&span) {
            checked += 1;
            let mut segments = span.split("::");
            let krate = segments.next().unwrap_or_default();
            let last = span.rsplit("::").next().unwrap_or_default();
            match pub_of.iter().find(|(name, _)| *name == krate) {
                None => missing.push(format!(
                    "item `{span}`: `{krate}` is not a workspace crate (name items from their crate)"
                )),
                Some((_, names)) if !names.contains(last) => {
                    missing.push(format!("item `{span}`: no `pub` `{last}` under the {krate} crate's src/"));
                }
                Some(_) => {}
            }
        }
    }
    for target in link_targets(text) {
        checked += 1;
        if !doc_dir.join(&target).exists() {
            missing.push(format!("link ({target}): no such file relative to docs/"));
        }
    }
    (checked, missing)
}

#[test]
fn every_path_and_item_the_architecture_doc_names_exists() {
    let doc = servo_tests::repo(DOC);
    let text = std::fs::read_to_string(&doc).unwrap();
    let root = servo_tests::repo("");
    let (checked, missing) = missing(&text, &root, doc.parent().unwrap());
    assert!(checked > 100, "{DOC}: only {checked} paths and items found; is the span rule broken?");
    assert!(
        missing.is_empty(),
        "{DOC} names {} things that do not exist:\n  {}",
        missing.len(),
        missing.join("\n  ")
    );
    eprintln!("{DOC}: {checked} paths, items and links checked");
}

#[test]
fn the_rules_tell_paths_items_and_words_apart() {
    assert!(is_path("common/src/gate.rs") && is_path("README.md") && is_path("servo-loop/src/bench/"));
    assert!(
        !is_path("{prefix}/{axis}/…")
            && !is_path("--mode")
            && !is_path("lockstep")
            && !is_path("report.json")
    );
    assert!(is_item("common::gate::CommandGate") && is_item("controller::Supervisor::on_state"));
    assert!(!is_item("lockstep") && !is_item("#[repr(C)]"));
    let root = servo_tests::repo("");
    let text = "`common/src/nope.rs` `common::gate::NoSuchGate` `gate::CommandGate` `common::gate::CommandGate` [x](nope.md)";
    let (checked, missing) = missing(text, &root, &root.join("docs"));
    assert_eq!(checked, 5);
    assert_eq!(missing.len(), 4, "{missing:?}");
}
