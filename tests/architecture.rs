//! The import graph the README's layout table states, checked on the source:
//! - `afdi-core` names no HTTP, async runtime, file system or network outside its tests;
//! - the README's arrows between the top-level modules of `core/src` (the service's layers are
//!   checked by `src/service/layers.rs`);
//! - no import cycle between sibling modules (files of one directory), a module's own
//!   submodules counting as part of it and references to the parent left out.
//!
//! The scan reads each file up to its `#[cfg(test)]` module (test code may import anything) and
//! skips files declared under `#[cfg(test)]`; comments are dropped before looking.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

/// One source file: its module path (e.g. `["diagnosis", "training"]`) and its non-test code.
struct Source {
    module: Vec<String>,
    code: String,
}

fn strip_comments(text: &str) -> String {
    text.lines()
        .map(|line| match line.find("//") {
            // a `//` inside a string literal is rare in this code base; the strings that
            // hold URLs are in the service, whose scan only reads `crate::`/`super::` paths
            Some(i) => &line[..i],
            None => line,
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The code before the test module (the convention here: tests come last).
fn non_test(text: &str) -> &str {
    let mut offset = 0;
    for line in text.split_inclusive('\n') {
        if line.trim() == "#[cfg(test)]" {
            return &text[..offset];
        }
        offset += line.len();
    }
    text
}

/// Module names a `mod.rs`/`lib.rs` declares under `#[cfg(test)]`.
fn test_only_children(text: &str) -> BTreeSet<String> {
    let lines: Vec<&str> = text.lines().map(str::trim).collect();
    lines
        .windows(2)
        .filter(|w| w[0] == "#[cfg(test)]")
        .filter_map(|w| {
            let rest = w[1].strip_prefix("pub ").unwrap_or(w[1]);
            rest.strip_prefix("mod ")
                .and_then(|r| r.strip_suffix(';'))
                .map(str::to_string)
        })
        .collect()
}

fn collect(dir: &Path, module: &[String], out: &mut Vec<Source>) {
    let mut entries: Vec<PathBuf> = fs::read_dir(dir)
        .expect("source directory readable")
        .map(|e| e.expect("directory entry").path())
        .collect();
    entries.sort();
    let parent = ["mod.rs", "lib.rs"]
        .iter()
        .map(|f| dir.join(f))
        .find(|p| p.exists());
    let skip = parent
        .map(|p| test_only_children(&fs::read_to_string(p).expect("readable")))
        .unwrap_or_default();
    for path in entries {
        let stem = path
            .file_stem()
            .and_then(|s| s.to_str())
            .expect("utf-8 file name")
            .to_string();
        if skip.contains(&stem) {
            continue;
        }
        if path.is_dir() {
            let mut m = module.to_vec();
            m.push(stem);
            collect(&path, &m, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let text = fs::read_to_string(&path).expect("readable");
            let mut m = module.to_vec();
            if !matches!(stem.as_str(), "mod" | "lib" | "main") {
                m.push(stem);
            }
            out.push(Source {
                module: m,
                code: strip_comments(non_test(&text)),
            });
        }
    }
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// The first path segments after `prefix` at every occurrence: `crate::model::X` gives
/// `model`; `super::{a::X, b}` gives `a` and `b`.
fn segments_after(code: &str, prefix: &str) -> Vec<String> {
    let mut found = Vec::new();
    let mut rest = code;
    while let Some(i) = rest.find(prefix) {
        let before = rest[..i].chars().next_back();
        rest = &rest[i + prefix.len()..];
        if before.is_some_and(|c| is_ident(c) || c == ':') {
            continue;
        }
        if let Some(group) = rest.strip_prefix('{') {
            let mut depth = 1;
            let end = group
                .char_indices()
                .find(|&(_, c)| {
                    depth += match c {
                        '{' => 1,
                        '}' => -1,
                        _ => 0,
                    };
                    depth == 0
                })
                .map_or(group.len(), |(i, _)| i);
            // split the group at its top-level commas
            let mut level = 0;
            let mut item = String::new();
            for c in group[..end].chars().chain(std::iter::once(',')) {
                match c {
                    '{' => {
                        level += 1;
                        item.push(c);
                    }
                    '}' => {
                        level -= 1;
                        item.push(c);
                    }
                    ',' if level == 0 => {
                        let name: String =
                            item.trim().chars().take_while(|&c| is_ident(c)).collect();
                        if !name.is_empty() {
                            found.push(name);
                        }
                        item.clear();
                    }
                    c => item.push(c),
                }
            }
        } else {
            let name: String = rest.chars().take_while(|&c| is_ident(c)).collect();
            if !name.is_empty() {
                found.push(name);
            }
        }
    }
    found
}

/// The modules each source refers to, as absolute module paths (as deep as written).
fn references(source: &Source, roots: &[&str]) -> Vec<Vec<String>> {
    let mut refs = Vec::new();
    for root in roots {
        for first in segments_after(&source.code, root) {
            refs.push(vec![first]);
        }
    }
    // `super::x` from a file module resolves against its parent
    let mut prefix = String::from("super::");
    let mut base: Vec<String> = source.module.clone();
    while base.pop().is_some() {
        for first in segments_after(&source.code, &prefix) {
            if first == "super" {
                continue;
            }
            let mut m = base.clone();
            m.push(first);
            refs.push(m);
        }
        prefix.insert_str(0, "super::");
    }
    refs
}

/// Edges between the modules at `depth` below `within` (a module's deeper submodules count as
/// part of it); references to `within` itself (the parent) are left out.
fn graph(
    sources: &[Source],
    roots: &[&str],
    within: &[String],
    depth: usize,
) -> BTreeMap<String, BTreeSet<String>> {
    let node = |m: &[String]| -> Option<String> {
        (m.len() >= within.len() + depth && m.starts_with(within))
            .then(|| m[within.len()..within.len() + depth].join("::"))
    };
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for s in sources {
        let Some(from) = node(&s.module) else {
            continue;
        };
        for r in references(s, roots) {
            // an absolute `crate::a` names a top-level module: deeper targets are resolved by
            // `super::` paths only, which is how siblings refer to each other here
            let target: Vec<String> = if within.is_empty() || r.len() > 1 {
                r
            } else {
                continue;
            };
            if let Some(to) = node(&target)
                && to != from
            {
                edges.entry(from.clone()).or_default().insert(to);
            }
        }
    }
    edges
}

fn find_cycle(edges: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        n: &str,
        edges: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(n.to_string(), 1);
        stack.push(n.to_string());
        for m in edges.get(n).into_iter().flatten() {
            match state.get(m.as_str()) {
                Some(1) => {
                    let start = stack.iter().position(|s| s == m).unwrap_or(0);
                    let mut cycle = stack[start..].to_vec();
                    cycle.push(m.clone());
                    return Some(cycle);
                }
                Some(_) => {}
                None => {
                    if let Some(c) = visit(m, edges, state, stack) {
                        return Some(c);
                    }
                }
            }
        }
        stack.pop();
        state.insert(n.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for n in edges.keys() {
        if !state.contains_key(n.as_str()) {
            let mut stack = Vec::new();
            if let Some(c) = visit(n, edges, &mut state, &mut stack) {
                return Some(c);
            }
        }
    }
    None
}

fn sources(dir: &str) -> Vec<Source> {
    let mut out = Vec::new();
    collect(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join(dir),
        &[],
        &mut out,
    );
    assert!(!out.is_empty(), "no sources under {dir}");
    out
}

/// Every directory of modules (as module paths) that holds at least two sources.
fn directories(sources: &[Source]) -> BTreeSet<Vec<String>> {
    sources
        .iter()
        .flat_map(|s| (0..s.module.len()).map(|n| s.module[..n].to_vec()))
        .collect()
}

fn assert_acyclic(sources: &[Source], roots: &[&str], what: &str) {
    for within in directories(sources) {
        let edges = graph(sources, roots, &within, 1);
        if let Some(cycle) = find_cycle(&edges) {
            panic!(
                "{what}: import cycle among the modules of {:?}: {}",
                within.join("::"),
                cycle.join(" → ")
            );
        }
    }
}

#[test]
fn the_core_crate_knows_no_server_runtime_or_file_system() {
    let forbidden = [
        "axum", "tokio", "tower", "reqwest", "hyper", "clap", "std::fs", "std::net", "File::",
    ];
    for s in sources("core/src") {
        for word in forbidden {
            let hit = s.code.match_indices(word).any(|(i, _)| {
                !s.code[..i].chars().next_back().is_some_and(is_ident)
                    && !s.code[i + word.len()..]
                        .starts_with(|c: char| is_ident(c) && word != "File::")
            });
            assert!(
                !hit,
                "core/src/{}: names {word} outside its tests",
                s.module.join("/")
            );
        }
    }
}

#[test]
fn the_core_modules_import_one_way() {
    let core = sources("core/src");
    assert_acyclic(&core, &["crate::"], "afdi-core");
    // the README's arrows: reproduce → design, diagnosis → model → numerics and report → design,
    // with design and diagnosis independent; `crate::Scalar` is the numerics' scalar type and the macros belong
    // to the module that defines them
    let allowed: &[(&str, &[&str])] = &[
        (
            "reproduce",
            &["design", "diagnosis", "model", "numerics", "progress"],
        ),
        ("report", &["design", "model", "numerics"]),
        ("design", &["model", "numerics", "progress"]),
        ("diagnosis", &["model", "numerics", "progress"]),
        ("model", &["numerics"]),
        ("numerics", &[]),
        ("progress", &[]),
    ];
    let alias = |m: &str| match m {
        "Scalar" | "scalar" | "forward_rhs" => "numerics".to_string(),
        "forward_outputs" => "model".to_string(),
        other => other.to_string(),
    };
    let top = graph(&core, &["crate::"], &[], 1);
    let mut wrong = Vec::new();
    for (from, targets) in &top {
        let from = alias(from);
        for to in targets.iter().map(|t| alias(t)).filter(|t| *t != from) {
            let ok = allowed
                .iter()
                .find(|(m, _)| *m == from)
                .is_some_and(|(_, ok)| ok.contains(&to.as_str()));
            if !ok {
                wrong.push(format!("{from} → {to}"));
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "imports against the README's arrows: {wrong:?}"
    );
}

/// The service's top-level layering is an allow-list of its own (`src/service/layers.rs`);
/// here, no cycle between sibling modules at any depth (e.g. the files of `service/jobs`).
#[test]
fn the_service_modules_import_one_way() {
    let service: Vec<Source> = sources("src")
        .into_iter()
        .filter(|s| s.module.first().is_some_and(|m| m == "service"))
        .collect();
    assert_acyclic(&service, &["crate::"], "afdi service");
}

#[test]
fn the_scanner_finds_what_it_is_meant_to() {
    let code = "use super::{jacobian::{A, B}, lu::DenseLu};\nuse crate::model::Plant;\n";
    assert_eq!(segments_after(code, "super::"), ["jacobian", "lu"]);
    assert_eq!(segments_after(code, "crate::"), ["model"]);
    let cyclic: BTreeMap<String, BTreeSet<String>> = [
        ("a".to_string(), ["b".to_string()].into()),
        ("b".to_string(), ["a".to_string()].into()),
    ]
    .into();
    assert_eq!(
        find_cycle(&cyclic),
        Some(vec!["a".into(), "b".into(), "a".into()])
    );
    assert_eq!(non_test("x\n#[cfg(test)]\nmod tests {}\n"), "x\n");
}
