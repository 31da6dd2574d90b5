//! The library's layers, checked on its source (issue 18): the core names
//! nothing outside `src/core/` (nor tokio, mavlink, toml or the Linux I2C
//! crate), and no file imports another that imports it back, through
//! `crate::` and `super::` paths outside test code. A folder's `mod.rs`
//! declaring and re-exporting its own children is not an import.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// Module path (`core::estimator::fit`) -> its non-test source.
fn modules() -> BTreeMap<String, String> {
    fn walk(dir: &Path, out: &mut BTreeMap<String, String>, root: &Path) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out, root);
            } else if p.extension().is_some_and(|x| x == "rs") {
                let rel = p.strip_prefix(root).unwrap().with_extension("");
                let mut parts: Vec<String> = rel.iter().map(|s| s.to_string_lossy().into_owned()).collect();
                if parts.last().is_some_and(|l| l == "mod") {
                    parts.pop();
                }
                if parts == ["lib"] || parts == ["main"] || parts.last().is_some_and(|l| l == "tests") {
                    continue;
                }
                let text = std::fs::read_to_string(&p).unwrap();
                let code = match text.find("#[cfg(test)]\nmod tests") {
                    Some(i) => &text[..i],
                    None => &text[..],
                };
                let code: String = code
                    .lines()
                    .map(|l| match l.find("//") {
                        Some(i) => &l[..i],
                        None => l,
                    })
                    .collect::<Vec<_>>()
                    .join("\n");
                out.insert(parts.join("::"), code);
            }
        }
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut out = BTreeMap::new();
    walk(&root, &mut out, &root);
    out
}

/// The paths after each `prefix` in `code` (`crate::core::geometry::X`
/// gives `core::geometry::X`); `super::{a, b}` gives each name.
fn paths(code: &str, prefix: &str) -> Vec<String> {
    let mut out = vec![];
    let mut rest = code;
    while let Some(i) = rest.find(prefix) {
        let before = rest[..i].chars().last();
        rest = &rest[i + prefix.len()..];
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
            continue;
        }
        if let Some(group) = rest.strip_prefix('{') {
            let end = group.find('}').unwrap_or(group.len());
            for name in group[..end].split(',') {
                let n: String = name
                    .trim()
                    .chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect();
                if !n.is_empty() {
                    out.push(n);
                }
            }
            continue;
        }
        let p: String = rest
            .chars()
            .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == ':')
            .collect();
        out.push(p.trim_end_matches(':').to_string());
    }
    out
}

/// The longest module that `path` names.
fn resolve(path: &str, modules: &BTreeMap<String, String>) -> Option<String> {
    let segs: Vec<&str> = path.split("::").collect();
    (1..=segs.len())
        .rev()
        .map(|n| segs[..n].join("::"))
        .find(|m| modules.contains_key(m))
}

fn graph(modules: &BTreeMap<String, String>) -> BTreeMap<String, BTreeSet<String>> {
    let mut edges = BTreeMap::new();
    for (m, code) in modules {
        let mut to = BTreeSet::new();
        for p in paths(code, "crate::") {
            to.extend(resolve(&p, modules));
        }
        if let Some((parent, _)) = m.rsplit_once("::") {
            for p in paths(code, "super::") {
                to.insert(resolve(&format!("{parent}::{p}"), modules).unwrap_or_else(|| parent.to_string()));
            }
        }
        to.remove(m);
        edges.insert(m.clone(), to);
    }
    edges
}

#[test]
fn the_core_names_nothing_above_it() {
    let modules = modules();
    assert!(modules.contains_key("core::pipeline"), "{:?}", modules.keys());
    let mut bad = vec![];
    for (m, code) in modules.iter().filter(|(m, _)| m.starts_with("core")) {
        for p in paths(code, "crate::") {
            if !p.starts_with("core") {
                bad.push(format!("{m} names crate::{p}"));
            }
        }
        for dep in [
            "tokio::",
            "mavlink::",
            "toml::",
            "linux_embedded_hal::",
            "tokio_serial::",
        ] {
            if code.contains(dep) {
                bad.push(format!("{m} uses {dep}"));
            }
        }
    }
    assert!(bad.is_empty(), "{bad:#?}");
}

/// Each cycle once, as its sorted modules.
fn cycles(edges: &BTreeMap<String, BTreeSet<String>>) -> BTreeSet<String> {
    // Every path from each module: a cycle is a module that reaches itself.
    let mut cycles = BTreeSet::new();
    for start in edges.keys() {
        let mut seen = BTreeSet::new();
        let mut stack: Vec<(String, Vec<String>)> = vec![(start.clone(), vec![start.clone()])];
        while let Some((m, path)) = stack.pop() {
            for n in &edges[&m] {
                if n == start {
                    let mut c = path.clone();
                    c.sort();
                    cycles.insert(c.join(" "));
                } else if seen.insert(n.clone()) {
                    let mut p = path.clone();
                    p.push(n.clone());
                    stack.push((n.clone(), p));
                }
            }
        }
    }
    cycles
}

#[test]
fn no_file_imports_one_that_imports_it_back() {
    let modules = modules();
    let edges = graph(&modules);
    let cycles = cycles(&edges);
    assert!(cycles.is_empty(), "import cycles: {cycles:#?}");
    // The check sees imports: a few known ones.
    assert!(
        edges["service::engine"].contains("core::pipeline"),
        "{:?}",
        edges["service::engine"]
    );
    assert!(edges["core::estimator::fit::lm"].contains("core::estimator::fit"));
}

#[test]
fn the_path_reader_reads_what_the_code_writes() {
    let code = "use crate::core::{angle, geometry::Geometry};\nlet x = crate::io::config::Config::default();\nuse super::{array, stuck::StuckWatch};";
    assert_eq!(
        paths(code, "crate::"),
        vec!["core", "io::config::Config::default"]
    );
    assert_eq!(paths(code, "super::"), vec!["array", "stuck"]);
    // A cycle is found when there is one.
    let mut modules = BTreeMap::new();
    modules.insert("a".to_string(), "use crate::b::X;".to_string());
    modules.insert("b".to_string(), "use crate::a::Y;".to_string());
    modules.insert("c".to_string(), "use crate::a::Z;".to_string());
    let e = graph(&modules);
    assert!(e["a"].contains("b") && e["b"].contains("a"));
    assert_eq!(cycles(&e), BTreeSet::from(["a b".to_string()]));
}
