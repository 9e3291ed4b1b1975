//! The core's layering, checked from its source: no cycle between its top-level modules, the
//! leaves at the bottom use nothing of the crate but its errors, no cycle between the files of
//! a folder, and SIMD only in `kernels/`. A new `use crate::...` or `use super::...` that
//! points upward fails here; the fix is to move what it needs down (`ARCHITECTURE.md`).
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
    let text = match text.find("#[cfg(test)]\nmod tests {") {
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

/// `s` split at each `sep` outside braces.
fn split_top(s: &str, sep: char) -> Vec<&str> {
    let (mut parts, mut depth, mut from) = (Vec::new(), 0usize, 0);
    for (at, c) in s.char_indices() {
        match c {
            '{' => depth += 1,
            '}' => depth = depth.saturating_sub(1),
            c if c == sep && depth == 0 => {
                parts.push(&s[from..at]);
                from = at + c.len_utf8();
            }
            _ => {}
        }
    }
    parts.push(&s[from..]);
    parts
}

/// The group that `s` opens with `{`, up to its matching `}`.
fn group(s: &str) -> &str {
    let mut depth = 0usize;
    for (at, c) in s.char_indices() {
        match c {
            '{' => depth += 1,
            '}' => {
                depth -= 1;
                if depth == 0 {
                    return &s[1..at];
                }
            }
            _ => {}
        }
    }
    &s[1..]
}

/// The identifier at the start of `s`.
fn ident(s: &str) -> String {
    s.trim()
        .chars()
        .take_while(|c| c.is_alphanumeric() || *c == '_')
        .collect()
}

/// Whether `code[at..]` starts a word (not the tail of a longer name or path).
fn starts_word(code: &str, at: usize) -> bool {
    !code[..at]
        .chars()
        .next_back()
        .is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':')
}

/// The names a path names next after `prefix` in `code`: `prefix::a` and `prefix::{a, b::c}`
/// give `a`, and `a` and `b`.
fn named_after(code: &str, prefix: &str) -> Vec<String> {
    let mut out = Vec::new();
    for (at, _) in code.match_indices(prefix) {
        // `super::super::x` names no sibling; `crate::a::b` is not `a::b`.
        if !starts_word(code, at) {
            continue;
        }
        let part = &code[at + prefix.len()..];
        let names = if part.starts_with('{') {
            split_top(group(part), ',')
        } else {
            vec![part]
        };
        out.extend(names.into_iter().map(ident).filter(|n| !n.is_empty()));
    }
    out
}

/// The names a `use` tree brings into scope: `a::{b, c::d as e}` gives `b` and `e`.
fn leaves(tree: &str) -> Vec<String> {
    let tree = tree.trim();
    if tree.starts_with('{') {
        return split_top(group(tree), ',')
            .into_iter()
            .flat_map(leaves)
            .collect();
    }
    if let Some((_, tail)) = tree.split_once("::") {
        return leaves(tail);
    }
    let name = match tree.split_once(" as ") {
        Some((_, alias)) => ident(alias),
        None => ident(tree),
    };
    if name.is_empty() || name == "self" {
        Vec::new()
    } else {
        vec![name]
    }
}

/// The names that the `use`s of `code` import from each of `modules`: `use kl::Kl;` and
/// `pub use kl_lanes::{kl_values, KL_LANE_ROW};` map `Kl`, `kl_values` and `KL_LANE_ROW` to
/// their files, so that a sibling's `super::Kl` counts as an edge to `kl`.
fn imported_from(code: &str, modules: &BTreeSet<String>) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    for (at, _) in code.match_indices("use ") {
        if !starts_word(code, at) {
            continue;
        }
        let tree = &code[at + 4..];
        let tree = &tree[..tree.find(';').unwrap_or(tree.len())];
        let module = ident(tree);
        if modules.contains(&module) && tree.trim_start()[module.len()..].starts_with("::") {
            for name in leaves(tree) {
                out.insert(name, module.clone());
            }
        }
    }
    out
}

/// The edges between the files of one folder: `files` maps each file's module name to its
/// code; `parent` is the code of the folder's `mod.rs`, and `path` the folder's path from the
/// crate (`solve::linear`). A file uses a sibling where it names it after `super::` or
/// `crate::path::`, directly or through an item that `mod.rs` imports from it. Names of items
/// of `mod.rs` itself are no edge: the parent is above all its files.
fn sibling_edges(
    path: &str,
    parent: &str,
    files: &BTreeMap<String, String>,
) -> BTreeMap<String, BTreeSet<String>> {
    let modules: BTreeSet<String> = files.keys().cloned().collect();
    let through = imported_from(parent, &modules);
    let from_crate = format!("crate::{path}::");
    let mut edges = BTreeMap::new();
    for (file, code) in files {
        let mut names = named_after(code, "super::");
        names.extend(named_after(code, &from_crate));
        let used: BTreeSet<String> = names
            .into_iter()
            .filter_map(|name| {
                if modules.contains(&name) {
                    Some(name)
                } else {
                    through.get(&name).cloned()
                }
            })
            .filter(|m| m != file)
            .collect();
        edges.insert(file.clone(), used);
    }
    edges
}

/// Every folder of `src` (a module with files of its own) and the edges between its files
/// (`mod.rs` and the test files `tests.rs` and `mod tests` aside).
fn folders() -> BTreeMap<String, BTreeMap<String, BTreeSet<String>>> {
    fn dirs(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
        for entry in fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                out.push(path.clone());
                dirs(&path, out);
            }
        }
    }
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut found = Vec::new();
    dirs(&src, &mut found);
    let mut out = BTreeMap::new();
    for dir in found {
        let rel = dir.strip_prefix(&src).unwrap();
        let path: Vec<String> = rel
            .components()
            .map(|c| c.as_os_str().to_string_lossy().into_owned())
            .collect();
        let parent = fs::read_to_string(dir.join("mod.rs"))
            .or_else(|_| fs::read_to_string(dir.with_extension("rs")))
            .expect("a folder's module file");
        let mut files = BTreeMap::new();
        for entry in fs::read_dir(&dir).unwrap() {
            let entry = entry.unwrap().path();
            let name = entry.file_stem().unwrap().to_string_lossy().into_owned();
            if name == "mod" || name == "tests" {
                continue;
            }
            let text = if entry.is_dir() {
                fs::read_to_string(entry.join("mod.rs")).unwrap_or_default()
            } else if entry.extension().is_some_and(|e| e == "rs") {
                fs::read_to_string(&entry).unwrap()
            } else {
                continue;
            };
            // A module `x` with both `x.rs` and `x/` is one node.
            files
                .entry(name)
                .or_insert_with(String::new)
                .push_str(&code(&text));
        }
        let edges = sibling_edges(&path.join("::"), &code(&parent), &files);
        out.insert(path.join("/"), edges);
    }
    out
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

#[test]
fn the_files_of_each_folder_form_no_cycle() {
    let folders = folders();
    for folder in ["ambiguity", "bellman", "kernels", "solve", "solve/linear"] {
        assert!(
            folders.contains_key(folder),
            "{folder} not read: {folders:?}"
        );
    }
    for (folder, edges) in &folders {
        assert_eq!(
            cycle(edges),
            None,
            "a cycle between the files of {folder}; their imports: {edges:#?}"
        );
    }
}

#[test]
fn the_sibling_check_sees_a_cycle_through_a_re_export() {
    // `kl` uses `kl_lanes` by a path, `kl_lanes` uses `kl` by the parent's re-export.
    let parent =
        code("mod kl;\nmod kl_lanes;\npub use kl::Kl;\npub use kl_lanes::{kl_values, ROW};");
    let mut files = BTreeMap::new();
    files.insert("kl".to_string(), code("use super::kl_lanes::kl_values;"));
    files.insert(
        "kl_lanes".to_string(),
        code("// super::Kl\nfn f() { super::Kl::new() }"),
    );
    files.insert("row".to_string(), code("use super::{Kl, InnerProblem};"));
    let edges = sibling_edges("ambiguity", &parent, &files);
    assert_eq!(edges["row"], BTreeSet::from(["kl".to_string()]));
    assert_eq!(
        cycle(&edges),
        Some(vec![
            "kl".to_string(),
            "kl_lanes".to_string(),
            "kl".to_string()
        ])
    );
    // The same cycle by the crate's path, in a group; `super::super::` names no sibling.
    files.insert(
        "kl_lanes".to_string(),
        code("use crate::ambiguity::{kl::series_start, row};\nuse super::super::kl;"),
    );
    files.insert("row".to_string(), String::new());
    let edges = sibling_edges("ambiguity", &parent, &files);
    assert_eq!(
        edges["kl_lanes"],
        BTreeSet::from(["kl".to_string(), "row".to_string()])
    );
    assert!(cycle(&edges).is_some());
}

/// SIMD is the business of `kernels/`: intrinsics and target features nowhere else, and the
/// CPU asked what it has in `kernels/dispatch.rs` alone (one dispatch).
#[test]
fn simd_lives_in_the_kernels_only() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    assert!(files.len() >= 20, "read too few files: {files:?}");
    for file in files {
        let rel = file
            .strip_prefix(&src)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        let text: String = fs::read_to_string(&file)
            .unwrap()
            .lines()
            .map(|line| line.split("//").next().unwrap_or(""))
            .collect::<Vec<_>>()
            .join("\n");
        if !rel.starts_with("kernels/") {
            for simd in ["std::arch", "core::arch", "target_feature", "_mm"] {
                assert!(
                    !text.contains(simd),
                    "{rel} uses `{simd}`: move it to kernels/"
                );
            }
        }
        if rel != "kernels/dispatch.rs" {
            assert!(
                !text.contains("is_x86_feature_detected"),
                "{rel} asks the CPU itself: dispatch through kernels::simd_fn!"
            );
        }
    }
}
