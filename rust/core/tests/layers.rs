//! The core's layering, checked from its source: no cycle between its top-level modules, and
//! the leaves at the bottom use nothing of the crate but its errors. A new `use crate::...`
//! that points upward fails here; the fix is to move what it needs down (`ARCHITECTURE.md`).
use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::Path;

/// Modules at the bottom: they may use `error` and nothing else of the crate.
const LEAVES: [&str; 5] = ["error", "kernels", "validate", "simplex", "memory"];

/// The top-level module a source file belongs to (`solve/pi.rs` -> `solve`).
fn owner(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap();
    let first = rel
        .components()
        .next()
        .unwrap()
        .as_os_str()
        .to_string_lossy();
    first.trim_end_matches(".rs").to_string()
}

/// The code of a file without its comments and its `mod tests` (tests may reach anywhere).
fn code(text: &str) -> String {
    let text = match text.find("#[cfg(test)]\nmod tests") {
        Some(at) => &text[..at],
        None => text,
    };
    text.lines()
        .map(|line| line.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The top-level modules named after `crate::` in `code`, `crate::{a, b::c}` included.
fn uses(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for part in code.split("crate::").skip(1) {
        let names: Vec<&str> = if let Some(group) = part.strip_prefix('{') {
            let group = &group[..group.find('}').unwrap_or(group.len())];
            group.split(',').collect()
        } else {
            vec![part]
        };
        for name in names {
            let name: String = name
                .trim()
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if !name.is_empty() {
                out.insert(name);
            }
        }
    }
    out
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

fn graph() -> BTreeMap<String, BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for file in files {
        let from = owner(&src, &file);
        if from == "lib" || from == "testing" {
            continue; // the crate root declares every module; `testing` is test-only
        }
        let used = uses(&code(&fs::read_to_string(&file).unwrap()));
        let entry = edges.entry(from.clone()).or_default();
        entry.extend(used.into_iter().filter(|m| *m != from));
    }
    edges
}

/// A cycle through `start`, if the graph has one (depth-first search).
fn cycle(edges: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        node: &str,
        edges: &BTreeMap<String, BTreeSet<String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(at) = path.iter().position(|n| n == node) {
            let mut found = path[at..].to_vec();
            found.push(node.to_string());
            return Some(found);
        }
        if done.contains(node) {
            return None;
        }
        path.push(node.to_string());
        for next in edges.get(node).into_iter().flatten() {
            if let Some(found) = visit(next, edges, path, done) {
                return Some(found);
            }
        }
        path.pop();
        done.insert(node.to_string());
        None
    }
    let mut done = BTreeSet::new();
    edges
        .keys()
        .find_map(|node| visit(node, edges, &mut Vec::new(), &mut done))
}

#[test]
fn the_top_level_modules_form_no_cycle() {
    let edges = graph();
    assert!(edges.len() >= 10, "read too few modules: {edges:?}");
    assert_eq!(
        cycle(&edges),
        None,
        "a module cycle; the imports: {edges:#?}"
    );
}

#[test]
fn the_leaves_use_nothing_of_the_crate_but_its_errors() {
    let edges = graph();
    for leaf in LEAVES {
        let used: Vec<_> = edges[leaf].iter().filter(|m| *m != "error").collect();
        assert!(used.is_empty(), "{leaf} uses {used:?}");
    }
}

#[test]
fn the_check_sees_a_cycle_and_a_group_import() {
    let mut edges = BTreeMap::new();
    edges.insert("a".to_string(), uses("use crate::{b::X, c};"));
    edges.insert("b".to_string(), uses("fn f() { crate::a::g() }"));
    assert_eq!(
        edges["a"],
        BTreeSet::from(["b".to_string(), "c".to_string()])
    );
    assert_eq!(
        cycle(&edges),
        Some(vec!["a".to_string(), "b".to_string(), "a".to_string()])
    );
    assert_eq!(
        uses(&code("// crate::z\nuse crate::y;")),
        BTreeSet::from(["y".to_string()])
    );
}
