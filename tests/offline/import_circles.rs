//! No two files of `src/` import each other in a loop: the layers run one
//! way (docs/ARCHITECTURE.md). Every `crate::`, `super::` and `self::` path
//! outside a file's test module is an edge to the file-module it names (the
//! longest prefix that is one); a folder's `mod.rs` and the files under it
//! are one unit and their paths to each other are not edges. A new circle
//! fails here, with the files that close it.

use std::collections::{BTreeMap, BTreeSet};

use crate::common::src_tree;
use src_tree::{module_path as module_of, rust_files, src_dir};

fn is_ident(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// The code of a file without its comments, string literals and test
/// module (`#[cfg(test)]` up to the end: the files keep it last).
fn code_of(text: &str) -> String {
    let text = text.split("#[cfg(test)]").next().unwrap_or_default();
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '/' if chars.peek() == Some(&'/') => {
                for c in chars.by_ref() {
                    if c == '\n' {
                        out.push('\n');
                        break;
                    }
                }
            }
            '"' => {
                let mut escaped = false;
                for c in chars.by_ref() {
                    if escaped {
                        escaped = false;
                    } else if c == '\\' {
                        escaped = true;
                    } else if c == '"' {
                        break;
                    }
                }
                out.push_str("\"\"");
            }
            _ => out.push(c),
        }
    }
    out
}

/// Every path that starts at `crate`, `super` or `self`, as its segments,
/// with `use` groups (`super::{a::B, c}`) spread into one path each.
fn paths_in(code: &str) -> Vec<Vec<String>> {
    let b = code.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts = ["crate::", "super::", "self::"]
            .iter()
            .find(|k| code[i..].starts_with(*k) && (i == 0 || !is_ident(b[i - 1] as char)));
        let Some(k) = starts else {
            i += 1;
            continue;
        };
        let head = k.trim_end_matches("::").to_string();
        let (paths, end) = parse_path(code, i + k.len(), vec![head]);
        out.extend(paths);
        i = end.max(i + 1);
    }
    out
}

/// The path(s) from `at` on, after `prefix`: segments joined by `::`, and a
/// brace group spread (nested groups too); where parsing stopped.
fn parse_path(code: &str, mut at: usize, mut prefix: Vec<String>) -> (Vec<Vec<String>>, usize) {
    let b = code.as_bytes();
    loop {
        let start = at;
        while at < b.len() && is_ident(b[at] as char) {
            at += 1;
        }
        if at > start {
            prefix.push(code[start..at].to_string());
        }
        if code[at..].starts_with("::{") {
            let mut all = Vec::new();
            at += 3;
            loop {
                while at < b.len() && (b[at] as char).is_whitespace() {
                    at += 1;
                }
                if at >= b.len() || b[at] == b'}' {
                    return (all, at + 1);
                }
                let (paths, end) = parse_path(code, at, prefix.clone());
                all.extend(paths);
                at = end;
                while at < b.len() && b[at] != b',' && b[at] != b'}' {
                    at += 1;
                }
                if at < b.len() && b[at] == b',' {
                    at += 1;
                }
            }
        }
        if code[at..].starts_with("::") && at + 2 < b.len() && is_ident(b[at + 2] as char) {
            at += 2;
            continue;
        }
        return (vec![prefix], at);
    }
}

/// The file-module a path from `from` names: `crate`/`super`/`self`
/// resolved, then the longest prefix that is a file's module.
fn target(from: &[String], path: &[String], modules: &BTreeSet<Vec<String>>) -> Option<Vec<String>> {
    let mut base: Vec<String> = from.to_vec();
    let mut rest = path;
    match rest.first().map(String::as_str) {
        Some("crate") => {
            base.clear();
            rest = &rest[1..];
        }
        Some("self") => rest = &rest[1..],
        Some("super") => {
            while rest.first().is_some_and(|s| s == "super") {
                base.pop()?;
                rest = &rest[1..];
            }
        }
        _ => return None,
    }
    base.extend(rest.iter().filter(|s| *s != "self").cloned());
    longest_module(base, modules)
}

fn longest_module(mut p: Vec<String>, modules: &BTreeSet<Vec<String>>) -> Option<Vec<String>> {
    while !modules.contains(&p) {
        p.pop()?;
    }
    Some(p)
}

/// One is the other, or under it (a folder's mod.rs and its files).
fn related(a: &[String], b: &[String]) -> bool {
    a.starts_with(b) || b.starts_with(a)
}

/// The module graph of `src/`: module -> the modules it names.
fn graph() -> BTreeMap<Vec<String>, BTreeSet<Vec<String>>> {
    let src = src_dir();
    let mut files = Vec::new();
    rust_files(&src, 0, &mut files);
    let modules: BTreeSet<Vec<String>> = files.iter().map(|f| module_of(&src, f)).collect();
    let mut g: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    for f in &files {
        let m = module_of(&src, f);
        let code = code_of(&std::fs::read_to_string(f).unwrap());
        let e = g.entry(m.clone()).or_default();
        for p in paths_in(&code) {
            if let Some(t) = target(&m, &p, &modules).filter(|t| !related(&m, t)) {
                e.insert(t);
            }
        }
    }
    g
}

/// A loop of modules, if any (depth-first, bounded by the graph's size).
fn find_circle(g: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>) -> Option<Vec<Vec<String>>> {
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        Open,
        Done,
    }
    fn visit(
        m: &Vec<String>,
        g: &BTreeMap<Vec<String>, BTreeSet<Vec<String>>>,
        marks: &mut BTreeMap<Vec<String>, Mark>,
        stack: &mut Vec<Vec<String>>,
    ) -> Option<Vec<Vec<String>>> {
        match marks.get(m) {
            Some(Mark::Done) => return None,
            Some(Mark::Open) => {
                let at = stack.iter().position(|s| s == m).unwrap_or(0);
                let mut c = stack[at..].to_vec();
                c.push(m.clone());
                return Some(c);
            }
            None => {}
        }
        marks.insert(m.clone(), Mark::Open);
        stack.push(m.clone());
        for n in g.get(m).into_iter().flatten() {
            if let Some(c) = visit(n, g, marks, stack) {
                return Some(c);
            }
        }
        stack.pop();
        marks.insert(m.clone(), Mark::Done);
        None
    }
    let mut marks = BTreeMap::new();
    for m in g.keys() {
        let mut stack = Vec::new();
        if let Some(c) = visit(m, g, &mut marks, &mut stack) {
            return Some(c);
        }
    }
    None
}

fn name(m: &[String]) -> String {
    if m.is_empty() {
        "crate".into()
    } else {
        m.join("::")
    }
}

#[test]
fn no_two_files_of_src_import_each_other_in_a_loop() {
    let g = graph();
    // The reading sees the imports we know of, both ways across layers.
    let m = |s: &str| s.split("::").map(String::from).collect::<Vec<_>>();
    assert!(g[&m("link::udp")].contains(&m("link::forward")), "{:?}", g[&m("link::udp")]);
    assert!(g[&m("commander::mission::checks")].contains(&m("autopilot")), "a use inside a function");
    assert!(g[&m("swarm::group")].contains(&m("swarm::table")));
    if let Some(c) = find_circle(&g) {
        let names: Vec<String> = c.iter().map(|m| name(m)).collect();
        panic!("an import circle: {}", names.join(" -> "));
    }
}

#[test]
fn a_circle_is_found_and_a_folder_and_its_files_are_not_one() {
    let m = |s: &str| s.split("::").map(String::from).collect::<Vec<_>>();
    let modules: BTreeSet<Vec<String>> =
        ["a", "a::x", "b", "c"].iter().map(|s| m(s)).chain([Vec::new()]).collect();
    let code = "use super::{x::Thing, y};\nuse crate::b::{self as bee, Other};\nfn f() { crate::c::g(); }\n";
    let paths = paths_in(&code_of(code));
    let targets: BTreeSet<Vec<String>> = paths
        .iter()
        .filter_map(|p| target(&m("a::x"), p, &modules))
        .filter(|t| !related(&m("a::x"), t))
        .collect();
    assert_eq!(targets, [m("b"), m("c")].into_iter().collect(), "super:: is a, the folder of a::x: no edge");
    let mut g: BTreeMap<Vec<String>, BTreeSet<Vec<String>>> = BTreeMap::new();
    g.entry(m("b")).or_default().insert(m("c"));
    g.entry(m("c")).or_default().insert(m("a"));
    assert!(find_circle(&g).is_none());
    g.entry(m("a")).or_default().insert(m("b"));
    let c = find_circle(&g).expect("a -> b -> c -> a");
    assert_eq!(c.len(), 4, "{c:?}");
}
