//! No module imports one that imports it back: every crate's `src/` is scanned for the
//! modules each file names (`use crate::a::..`, `crate::a::x` in code, `super::a` from a
//! sibling, and items re-exported at the crate root by `pub use a::..`), and any cycle
//! among them fails the test with its path.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A crate's modules: each file's module path (`["a", "b"]` for `src/a/b.rs` or
/// `src/a/b/mod.rs`; the root is `[]`) and its code with comments removed.
fn modules(src: &Path) -> BTreeMap<Vec<String>, String> {
    let mut out = BTreeMap::new();
    let mut stack = vec![src.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            if p.extension().is_none_or(|x| x != "rs") {
                continue;
            }
            let rel = p.strip_prefix(src).unwrap().with_extension("");
            let mut path: Vec<String> = rel
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect();
            if path.last().is_some_and(|l| l == "mod")
                || (path.len() == 1 && (path[0] == "lib" || path[0] == "main"))
            {
                path.pop();
            }
            // A binary's extra entry points (`src/bin/x.rs`) are roots of their own crates.
            if path.first().is_some_and(|f| f == "bin") {
                continue;
            }
            let code: String = std::fs::read_to_string(&p)
                .unwrap()
                .lines()
                .map(|l| match l.find("//") {
                    Some(i) => &l[..i],
                    None => l,
                })
                .collect::<Vec<_>>()
                .join("\n");
            out.insert(path, code);
        }
    }
    out
}

/// The identifiers of the path that starts right after `at` in `code` (`a::b::{c, d}` gives
/// `[a, b]`: a braced group ends it).
fn path_after(code: &str, at: usize) -> Vec<String> {
    let rest = &code[at..];
    let mut segs = Vec::new();
    let mut s = rest;
    loop {
        let end = s
            .find(|c: char| !(c.is_alphanumeric() || c == '_'))
            .unwrap_or(s.len());
        if end == 0 {
            break;
        }
        segs.push(s[..end].to_string());
        s = &s[end..];
        match s.strip_prefix("::") {
            Some(t) => s = t,
            None => break,
        }
    }
    segs
}

/// The items the crate root re-exports, by name, with the module they come from
/// (`pub use a::{X, Y};` and `pub use a::X;`).
fn reexports(root: &str, mods: &BTreeSet<Vec<String>>) -> BTreeMap<String, Vec<String>> {
    let mut out = BTreeMap::new();
    for stmt in root.split(';') {
        let Some(i) = stmt.find("pub use ") else {
            continue;
        };
        let body: String = stmt[i + 8..].split_whitespace().collect();
        let (module, items) = match body.find("::{") {
            Some(j) => (&body[..j], body[j + 3..].trim_end_matches('}').to_string()),
            None => match body.rfind("::") {
                Some(j) => (&body[..j], body[j + 2..].to_string()),
                None => continue,
            },
        };
        let module: Vec<String> = module.split("::").map(str::to_string).collect();
        if !mods.contains(&module) {
            continue;
        }
        for item in items.split(',').filter(|s| !s.is_empty()) {
            let name = item.rsplit(" as ").next().unwrap_or(item);
            out.insert(name.to_string(), module.clone());
        }
    }
    out
}

/// The longest module of `mods` that `path` starts with (not the root).
fn module_of(path: &[String], mods: &BTreeSet<Vec<String>>) -> Option<Vec<String>> {
    (1..=path.len())
        .rev()
        .map(|n| path[..n].to_vec())
        .find(|p| mods.contains(p))
}

/// Edges `from -> to` between the different modules of one crate.
fn edges(files: &BTreeMap<Vec<String>, String>) -> BTreeSet<(Vec<String>, Vec<String>)> {
    let mods: BTreeSet<Vec<String>> = files.keys().cloned().collect();
    let roots = files
        .get(&Vec::new())
        .map_or(BTreeMap::new(), |r| reexports(r, &mods));
    let mut out = BTreeSet::new();
    for (from, code) in files {
        if from.is_empty() {
            continue;
        }
        let mut targets = Vec::new();
        for (at, _) in code.match_indices("crate::") {
            // `$crate::` in macros and `hms_crate::` are other paths.
            let before = code[..at].chars().next_back();
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == '$') {
                continue;
            }
            let path = path_after(code, at + 7);
            match module_of(&path, &mods) {
                Some(m) => targets.push(m),
                None => {
                    if let Some(m) = path.first().and_then(|n| roots.get(n)) {
                        targets.push(m.clone());
                    }
                }
            }
        }
        for (at, _) in code.match_indices("super::") {
            let before = code[..at].chars().next_back();
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            let mut path = from[..from.len() - 1].to_vec();
            path.extend(path_after(code, at + 7));
            if let Some(m) = module_of(&path, &mods) {
                targets.push(m);
            }
        }
        for to in targets {
            // A module naming its own submodules or itself is no cycle.
            if !to.starts_with(from) && !from.starts_with(&to) {
                out.insert((from.clone(), to));
            }
        }
    }
    out
}

/// A cycle of `edges`, as the modules along it (the first repeated at the end), if any.
fn find_cycle(edges: &BTreeSet<(Vec<String>, Vec<String>)>) -> Option<Vec<String>> {
    let mut next: BTreeMap<&Vec<String>, Vec<&Vec<String>>> = BTreeMap::new();
    for (a, b) in edges {
        next.entry(a).or_default().push(b);
    }
    // 0: unseen, 1: on the current path, 2: done.
    let mut state: BTreeMap<&Vec<String>, u8> = BTreeMap::new();
    fn visit<'a>(
        n: &'a Vec<String>,
        next: &BTreeMap<&'a Vec<String>, Vec<&'a Vec<String>>>,
        state: &mut BTreeMap<&'a Vec<String>, u8>,
        path: &mut Vec<&'a Vec<String>>,
    ) -> Option<Vec<String>> {
        state.insert(n, 1);
        path.push(n);
        for &m in next.get(n).map_or(&[][..], |v| v.as_slice()) {
            match state.get(m).copied().unwrap_or(0) {
                1 => {
                    let start = path.iter().position(|p| *p == m).unwrap();
                    let mut c: Vec<String> = path[start..].iter().map(|p| p.join("::")).collect();
                    c.push(m.join("::"));
                    return Some(c);
                }
                0 => {
                    if let Some(c) = visit(m, next, state, path) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        path.pop();
        state.insert(n, 2);
        None
    }
    let starts: Vec<&Vec<String>> = next.keys().copied().collect();
    for n in starts {
        if state.get(n).copied().unwrap_or(0) == 0 {
            if let Some(c) = visit(n, &next, &mut state, &mut Vec::new()) {
                return Some(c);
            }
        }
    }
    None
}

/// Every crate's `src/` folder in the workspace.
fn crate_sources() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut out = vec![root.join("xtask/src")];
    for e in std::fs::read_dir(root.join("crates")).unwrap() {
        let src = e.unwrap().path().join("src");
        if src.is_dir() {
            out.push(src);
        }
    }
    out.sort();
    out
}

/// Cycles that exist and are to be removed, as `crate folder: cycle`: listed so that this
/// test fails on any other, and fails too once one of them is gone (then delete its line).
const KNOWN: &[&str] = &[];

#[test]
fn no_module_imports_one_that_imports_it_back() {
    let mut cycles = Vec::new();
    let sources = crate_sources();
    assert!(sources.len() > 5, "{sources:?}");
    for src in sources {
        if let Some(c) = find_cycle(&edges(&modules(&src))) {
            let name = src.parent().unwrap().file_name().unwrap().to_string_lossy();
            cycles.push(format!("{name}: {}", c.join(" -> ")));
        }
    }
    let new: Vec<&String> = cycles
        .iter()
        .filter(|c| !KNOWN.contains(&c.as_str()))
        .collect();
    let gone: Vec<&&str> = KNOWN
        .iter()
        .filter(|k| !cycles.iter().any(|c| c == *k))
        .collect();
    assert!(
        new.is_empty(),
        "import cycles (a module that imports one that imports it back):\n{new:?}"
    );
    assert!(
        gone.is_empty(),
        "no longer a cycle: delete it from KNOWN: {gone:?}"
    );
}

/// The scanner finds what it looks for: a pair through `crate::` and `super::`, a cycle of
/// three through a root re-export, and nothing where the imports go one way.
#[test]
fn the_scanner_finds_cycles_through_crate_super_and_reexports() {
    let dir = std::env::temp_dir().join(format!("hms-cycles-{}", std::process::id()));
    let write = |files: &[(&str, &str)]| {
        let _ = std::fs::remove_dir_all(&dir);
        for (name, text) in files {
            let p = dir.join(name);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, text).unwrap();
        }
        find_cycle(&edges(&modules(&dir)))
    };
    let pair = write(&[
        ("lib.rs", "mod a;\nmod b;\n"),
        ("a.rs", "use crate::b::Thing;\n"),
        ("b.rs", "use super::a::{Other, More};\n"),
    ]);
    assert_eq!(pair.unwrap(), ["a", "b", "a"]);
    let three = write(&[
        (
            "lib.rs",
            "mod a;\nmod b;\nmod c;\npub use c::{Z,\n    W};\n",
        ),
        ("a.rs", "fn f() { crate::b::g() }\n"),
        ("b.rs", "use crate::W;\n"),
        (
            "c.rs",
            "//! Docs naming crate::b are no import.\nuse crate::a::f;\n",
        ),
    ]);
    assert_eq!(three.unwrap(), ["a", "b", "c", "a"]);
    let one_way = write(&[
        ("lib.rs", "mod a;\nmod b;\nmod n;\n"),
        ("a.rs", "use crate::b::Thing;\n// use crate::a::x;\n"),
        (
            "b.rs",
            "pub struct Thing;\n#[cfg(test)]\nmod tests { use super::*; }\n",
        ),
        ("n/mod.rs", "mod inner;\nuse self::inner::X;\n"),
        ("n/inner.rs", "use super::super::a::Y;\nuse crate::n::Z;\n"),
    ]);
    assert_eq!(one_way, None);
    std::fs::remove_dir_all(&dir).unwrap();
}
