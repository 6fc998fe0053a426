//! The service's layers, checked: each module of `src/service` names only modules of lower
//! layers (in its code, outside tests and comments), so that no import circle can come back.
//! The order is that of the list in the service's module documentation.

/// Each module and the modules below it that it may name.
const LAYERS: &[(&str, &[&str])] = &[
    // foundations
    ("clock", &[]),
    ("config", &[]),
    ("panics", &[]),
    ("dto", &[]),
    ("error", &["panics"]),
    ("extract", &["error"]),
    ("class_keys", &[]),
    // the domain: no HTTP, no state
    ("store", &["clock"]),
    ("cases", &["clock", "store"]),
    ("classifiers", &["cases", "class_keys", "store"]),
    ("replicas", &["cases", "classifiers", "store"]),
    (
        "jobs",
        &[
            "cases",
            "classifiers",
            "clock",
            "dto",
            "panics",
            "replicas",
            "store",
        ],
    ),
    ("metrics", &["jobs"]),
    ("auth", &["config", "error"]),
    // what the handlers share
    (
        "state",
        &[
            "auth",
            "cases",
            "classifiers",
            "config",
            "error",
            "jobs",
            "metrics",
            "replicas",
            "store",
        ],
    ),
    // the resources, then the document on top of them, then the router
    (
        "routes",
        &[
            "cases",
            "class_keys",
            "classifiers",
            "clock",
            "config",
            "dto",
            "error",
            "extract",
            "jobs",
            "metrics",
            "state",
        ],
    ),
    ("openapi", &["auth", "config", "error", "routes", "state"]),
    (
        "app",
        &[
            "auth", "error", "extract", "metrics", "openapi", "routes", "state",
        ],
    ),
];

/// The modules of the service `code` names: `crate::service::<m>` and
/// `crate::service::{<m>, …}` anywhere, and in a file at the top of the service also
/// `super::<m>` and `super::{<m>, …}`.
fn named(code: &str, top_level: bool) -> Vec<String> {
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_')
            .collect()
    };
    let mut out = Vec::new();
    let mut after = |prefix: &str| {
        for (i, _) in code.match_indices(prefix) {
            let rest = &code[i + prefix.len()..];
            let Some(group) = rest.strip_prefix('{') else {
                out.push(ident(rest));
                continue;
            };
            // the first segment of each member of the group, at its own nesting depth
            let (mut depth, mut start) = (0usize, true);
            for (j, c) in group.char_indices() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => start = true,
                    c if start && !c.is_whitespace() => {
                        out.push(ident(&group[j..]));
                        start = false;
                    }
                    _ => {}
                }
            }
        }
    };
    after("crate::service::");
    if top_level {
        after("super::");
    }
    out.retain(|m| !m.is_empty());
    out
}

#[test]
fn every_module_names_only_lower_layers() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src/service");
    let mut files = vec![root.clone()];
    let mut checked = 0;
    while let Some(path) = files.pop() {
        if path.is_dir() {
            files.extend(
                std::fs::read_dir(&path)
                    .expect("read dir")
                    .flatten()
                    .map(|e| e.path()),
            );
            continue;
        }
        let rel = path.strip_prefix(&root).expect("under src/service");
        let parts: Vec<String> = rel
            .iter()
            .map(|p| p.to_string_lossy().trim_end_matches(".rs").to_string())
            .collect();
        let module = parts[0].as_str();
        if module == "mod" || module == "layers" {
            continue; // the service itself, which starts the server, and this check
        }
        let Some((_, allowed)) = LAYERS.iter().find(|(m, _)| *m == module) else {
            panic!("{} is in no layer: add it to LAYERS", rel.display());
        };
        let text = std::fs::read_to_string(&path).expect("read");
        let code: String = text[..text.find("#[cfg(test)]").unwrap_or(text.len())]
            .lines()
            .filter(|l| !l.trim_start().starts_with("//"))
            .collect::<Vec<_>>()
            .join("\n");
        for m in named(&code, parts.len() == 1) {
            let is_module = LAYERS.iter().any(|(l, _)| *l == m);
            assert!(
                m == module || !is_module || allowed.contains(&m.as_str()),
                "{} names {m}, which is not below it",
                rel.display()
            );
        }
        checked += 1;
    }
    assert!(checked > 20, "{checked} files checked");
}

#[test]
fn the_layers_are_ordered() {
    for (i, (module, allowed)) in LAYERS.iter().enumerate() {
        for a in *allowed {
            let below = LAYERS[..i].iter().any(|(m, _)| m == a);
            assert!(
                below,
                "{module} may name {a}, which is not listed before it"
            );
        }
    }
}
