//! The import order of `src/` (docs/architecture.md, "Which way imports
//! run", draws it). It reads the sources and fails,
//! naming the file, the line and the path, when
//! - a module imports one in a higher layer,
//! - two top-level modules import each other, directly or through others,
//! - a pure core (`mesh`, `manipulation`, `scene`, `camera`, `model`,
//!   `planner`, ...) names an ECS, physics or rendering crate,
//! - a top-level module is in no layer (a new one must be placed).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The layers, lowest first. A module may import its own layer and those
/// below, never one above; within a layer imports must not loop.
const LAYERS: &[(&str, &[&str])] = &[
    ("pure cores", &["kind", "mesh", "manipulation", "scene", "camera", "files", "figure", "profile"]),
    ("learning cores (burn only)", &["model", "planner"]),
    ("world vocabulary (ECS)", &["schedule", "fragment", "stage"]),
    ("engines", &["render", "physics"]),
    ("systems", &["capture", "cut", "knife", "export", "script"]),
    ("the world and its runner", &["plugin", "run"]),
    ("data sets", &["dataset"]),
    ("training", &["train"]),
    ("evaluation", &["eval"]),
    ("drivers over the runner", &["driver"]),
    ("command line (the binary)", &["cli"]),
];

/// Layers whose modules may name no ECS, physics or rendering crate.
const PURE_LAYERS: usize = 2;

/// Crates a pure core may not name.
const ENGINE_CRATES: &[&str] =
    &["bevy", "bevy_ecs", "bevy_app", "rapier3d", "rapier", "parry3d", "parry", "wgpu"];

/// One reference from a file to a top-level module.
#[derive(Clone, Debug)]
struct Use {
    file: String,
    line: usize,
    text: String,
}

/// The source with comments blanked (strings and chars kept, so that a
/// `//` inside one is not taken for a comment), line breaks kept.
fn strip_comments(src: &str) -> String {
    let c: Vec<char> = src.chars().collect();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    while i < c.len() {
        let next = c.get(i + 1).copied();
        if c[i] == '/' && next == Some('/') {
            while i < c.len() && c[i] != '\n' {
                i += 1;
            }
        } else if c[i] == '/' && next == Some('*') {
            let mut depth = 0;
            while i < c.len() {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    if c[i] == '\n' {
                        out.push('\n');
                    }
                    i += 1;
                }
            }
        } else if c[i] == 'r'
            && (next == Some('"') || next == Some('#'))
            && !ident_char(c.get(i.wrapping_sub(1)))
        {
            // A raw string: r"..." or r#"..."#.
            let mut j = i + 1;
            let mut hashes = 0;
            while c.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if c.get(j) != Some(&'"') {
                out.push(c[i]);
                i += 1;
                continue;
            }
            j += 1;
            while j < c.len() && !(c[j] == '"' && (0..hashes).all(|h| c.get(j + 1 + h) == Some(&'#'))) {
                j += 1;
            }
            let end = (j + 1 + hashes).min(c.len());
            out.extend(&c[i..end]);
            i = end;
        } else if c[i] == '"' {
            let mut j = i + 1;
            while j < c.len() && c[j] != '"' {
                j += if c[j] == '\\' { 2 } else { 1 };
            }
            let end = (j + 1).min(c.len());
            out.extend(&c[i..end]);
            i = end;
        } else if c[i] == '\'' && c.get(i + 2) == Some(&'\'') {
            out.extend(&c[i..i + 3]);
            i += 3;
        } else if c[i] == '\'' && next == Some('\\') {
            let mut j = i + 2;
            while j < c.len() && c[j] != '\'' {
                j += 1;
            }
            let end = (j + 1).min(c.len());
            out.extend(&c[i..end]);
            i = end;
        } else {
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

fn ident_char(c: Option<&char>) -> bool {
    c.is_some_and(|c| c.is_alphanumeric() || *c == '_')
}

/// The identifier starting at byte `at` of `s`.
fn ident_at(s: &str, at: usize) -> &str {
    let rest = &s[at..];
    let end = rest.find(|c: char| !(c.is_alphanumeric() || c == '_')).unwrap_or(rest.len());
    &rest[..end]
}

/// The top-level modules `text` (a file of module `own`) refers to, with
/// where. `roots` are the path roots that mean the crate: `crate::` in the
/// library, `mandoline::` in the binary; `depth` is how many `super::`
/// lead from the file to the crate (so that `super::super::x` resolves).
fn references(text: &str, roots: &[&str], depth: usize) -> Vec<(String, usize, String)> {
    let text = strip_comments(text);
    let mut found = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let mut heads: Vec<usize> = Vec::new();
        for root in roots {
            let pat = format!("{root}::");
            let mut from = 0;
            while let Some(k) = line[from..].find(&pat) {
                let at = from + k;
                if !ident_char(line[..at].chars().last().as_ref()) {
                    heads.push(at + pat.len());
                }
                from = at + pat.len();
            }
        }
        if depth >= 1 {
            let pat = "super::".repeat(depth);
            let mut from = 0;
            while let Some(k) = line[from..].find(&pat) {
                let at = from + k;
                if !ident_char(line[..at].chars().last().as_ref())
                    && !line[at + pat.len()..].starts_with("super")
                {
                    heads.push(at + pat.len());
                }
                from = at + pat.len();
            }
        }
        for at in heads {
            let names: Vec<String> = if line[at..].starts_with('{') {
                // `use crate::{a, b::c, d::{e, f}}`, possibly over several lines.
                let group = group_after(&text, &line[..at], n);
                top_level_names(&group)
            } else {
                vec![ident_at(line, at).to_string()]
            };
            for name in names {
                found.push((name, n + 1, line.trim().to_string()));
            }
        }
    }
    found
}

/// The text of the brace group that starts right after `prefix` on line
/// `n` of `text` (up to its closing brace).
fn group_after(text: &str, prefix: &str, n: usize) -> String {
    let start: usize = text.lines().take(n).map(|l| l.len() + 1).sum::<usize>() + prefix.len();
    let mut depth = 0;
    let mut out = String::new();
    for ch in text[start..].chars() {
        match ch {
            '{' => {
                depth += 1;
                if depth == 1 {
                    continue;
                }
            }
            '}' => {
                depth -= 1;
                if depth == 0 {
                    break;
                }
            }
            _ => {}
        }
        out.push(ch);
    }
    out
}

/// The first path segment of each comma-separated item at brace depth 0.
fn top_level_names(group: &str) -> Vec<String> {
    let mut names = Vec::new();
    let mut depth = 0;
    let mut item = String::new();
    for ch in group.chars().chain(std::iter::once(',')) {
        match ch {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                let head = item.trim().split("::").next().unwrap_or("").trim().to_string();
                if !head.is_empty() {
                    names.push(head);
                }
                item.clear();
                continue;
            }
            _ => {}
        }
        if depth == 0 {
            item.push(ch);
        }
    }
    names
}

/// A source tree: top-level module name to its files (path, text).
type Tree = BTreeMap<String, Vec<(String, String)>>;

/// Reads `src/`: every `.rs` file under it, by top-level module (`lib.rs`
/// and `main.rs` are the roots, not modules).
fn read_tree(src: &Path) -> Tree {
    fn walk(dir: &Path, files: &mut Vec<PathBuf>) {
        let mut entries: Vec<PathBuf> =
            std::fs::read_dir(dir).expect("read src").map(|e| e.expect("entry").path()).collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                walk(&p, files);
            } else if p.extension().is_some_and(|e| e == "rs") {
                files.push(p);
            }
        }
    }
    let mut files = Vec::new();
    walk(src, &mut files);
    let mut tree = Tree::new();
    for path in files {
        let rel = path.strip_prefix(src).expect("under src");
        let first = rel.components().next().expect("a component").as_os_str().to_string_lossy().to_string();
        let module = first.trim_end_matches(".rs").to_string();
        if module == "lib" || module == "main" {
            continue;
        }
        let text = std::fs::read_to_string(&path).expect("read a source file");
        tree.entry(module).or_default().push((format!("src/{}", rel.display()), text));
    }
    tree
}

/// Top-level module to the modules it refers to, with one reference each.
fn graph(tree: &Tree) -> BTreeMap<String, BTreeMap<String, Use>> {
    let mut g: BTreeMap<String, BTreeMap<String, Use>> = BTreeMap::new();
    for (module, files) in tree {
        let edges = g.entry(module.clone()).or_default();
        for (file, text) in files {
            // How many `super::` lead to the crate: one per directory below
            // src/, plus one unless the file is its directory's mod.rs.
            let dirs = file.matches('/').count() - 1;
            let depth = if file.ends_with("/mod.rs") { dirs } else { dirs + 1 };
            let roots: &[&str] = if module == "cli" { &["mandoline", "crate"] } else { &["crate"] };
            for (name, line, text) in references(text, roots, depth) {
                if &name != module && tree.contains_key(&name) {
                    edges.entry(name).or_insert(Use { file: file.clone(), line, text });
                }
            }
        }
    }
    g
}

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|(_, mods)| mods.contains(&module))
}

/// Every problem with `tree`, one line each.
fn problems(tree: &Tree) -> Vec<String> {
    let g = graph(tree);
    let mut out = Vec::new();
    for module in g.keys() {
        if layer_of(module).is_none() {
            out.push(format!(
                "src/{module}: the top-level module `{module}` is in no layer: add it to LAYERS in tests/architecture.rs (and to the picture in docs/architecture.md)"
            ));
        }
    }
    for (module, edges) in &g {
        let Some(from) = layer_of(module) else { continue };
        for (to, u) in edges {
            let Some(into) = layer_of(to) else { continue };
            if into > from {
                out.push(format!(
                    "{}:{}: `{}`: {module} ({}) imports {to} ({}), a higher layer",
                    u.file, u.line, u.text, LAYERS[from].0, LAYERS[into].0
                ));
            }
        }
    }
    for cycle in cycles(&g) {
        let mut steps = Vec::new();
        for pair in cycle.windows(2) {
            let u = &g[&pair[0]][&pair[1]];
            steps.push(format!("{} -> {} ({}:{}: `{}`)", pair[0], pair[1], u.file, u.line, u.text));
        }
        out.push(format!("import loop: {}", steps.join(", ")));
    }
    for (module, files) in tree {
        if layer_of(module).is_none_or(|l| l >= PURE_LAYERS) {
            continue;
        }
        for (file, text) in files {
            for (n, line) in strip_comments(text).lines().enumerate() {
                for name in ENGINE_CRATES {
                    let mut from = 0;
                    while let Some(k) = line[from..].find(name) {
                        let at = from + k;
                        let before = line[..at].chars().last();
                        let after = line[at + name.len()..].chars().next();
                        let in_string = line[..at].matches('"').count() % 2 == 1;
                        if !ident_char(before.as_ref()) && !ident_char(after.as_ref()) && !in_string {
                            out.push(format!(
                                "{file}:{}: `{}`: {module} is a pure core and may not name `{name}` (ECS, physics or rendering)",
                                n + 1,
                                line.trim()
                            ));
                        }
                        from = at + name.len();
                    }
                }
            }
        }
    }
    out
}

/// One loop (as a closed path) in each strongly connected part of `g` that
/// has more than one module.
fn cycles(g: &BTreeMap<String, BTreeMap<String, Use>>) -> Vec<Vec<String>> {
    let nodes: Vec<&String> = g.keys().collect();
    let reach = |from: &String| -> BTreeSet<String> {
        let mut seen = BTreeSet::new();
        let mut stack = vec![from.clone()];
        while let Some(v) = stack.pop() {
            for w in g.get(&v).map(|e| e.keys().cloned().collect::<Vec<_>>()).unwrap_or_default() {
                if seen.insert(w.clone()) {
                    stack.push(w);
                }
            }
        }
        seen
    };
    let reaches: BTreeMap<&String, BTreeSet<String>> = nodes.iter().map(|n| (*n, reach(n))).collect();
    let mut done = BTreeSet::new();
    let mut loops = Vec::new();
    for n in &nodes {
        if done.contains(*n) || !reaches[n].contains(*n) {
            continue;
        }
        let part: BTreeSet<String> =
            reaches[n].iter().filter(|m| reaches.get(m).is_some_and(|r| r.contains(*n))).cloned().collect();
        done.extend(part.iter().cloned());
        // The shortest way back from n to n, within its part (breadth first).
        let mut prev: BTreeMap<String, String> = BTreeMap::new();
        let mut queue = std::collections::VecDeque::from([(*n).clone()]);
        'search: while let Some(v) = queue.pop_front() {
            for w in g[&v].keys() {
                if !part.contains(w) {
                    continue;
                }
                if w == *n {
                    prev.insert(w.clone(), v.clone());
                    break 'search;
                }
                if !prev.contains_key(w) {
                    prev.insert(w.clone(), v.clone());
                    queue.push_back(w.clone());
                }
            }
        }
        let mut path = vec![(*n).clone()];
        let mut at = prev.get(*n).cloned();
        while let Some(v) = at {
            path.push(v.clone());
            if &v == *n {
                break;
            }
            at = prev.get(&v).cloned();
        }
        if path.last() != Some(*n) {
            path.push((*n).clone());
        }
        path.reverse();
        loops.push(path);
    }
    loops
}

#[test]
fn src_follows_the_import_order() {
    let tree = read_tree(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"));
    assert!(tree.contains_key("run") && tree.contains_key("mesh"), "src/ was not read: {:?}", tree.keys());
    let found = problems(&tree);
    assert!(found.is_empty(), "the import order is broken:\n{}", found.join("\n"));
}

fn tree(files: &[(&str, &str)]) -> Tree {
    let mut t = Tree::new();
    for (path, text) in files {
        let module = path.trim_start_matches("src/").split('/').next().unwrap_or("").trim_end_matches(".rs");
        t.entry(module.to_string()).or_default().push((path.to_string(), text.to_string()));
    }
    t
}

#[test]
fn an_upward_import_is_named_with_its_file_and_line() {
    let t = tree(&[
        ("src/mesh/mod.rs", "pub struct Mesh;\n"),
        ("src/physics.rs", "use crate::mesh::Mesh;\n\nuse crate::{dataset::Dataset, mesh};\n"),
        ("src/dataset/mod.rs", "use super::mesh;\n"),
    ]);
    let found = problems(&t);
    assert_eq!(found.len(), 1, "{found:#?}");
    assert!(
        found[0].starts_with("src/physics.rs:3: `use crate::{dataset::Dataset, mesh};`: physics (engines) imports dataset (data sets), a higher layer"),
        "{}",
        found[0]
    );
}

#[test]
fn a_loop_within_a_layer_is_named_edge_by_edge() {
    let t = tree(&[
        ("src/cut.rs", "fn f() { crate::knife::go(); }\n"),
        ("src/knife.rs", "use crate::{\n    export::Log,\n    physics,\n};\n"),
        ("src/export.rs", "use crate::cut::CutStats;\n"),
        ("src/physics.rs", "\n"),
    ]);
    let found = problems(&t);
    assert_eq!(found.len(), 1, "{found:#?}");
    assert_eq!(
        found[0],
        "import loop: cut -> knife (src/cut.rs:1: `fn f() { crate::knife::go(); }`), knife -> export (src/knife.rs:1: `use crate::{`), export -> cut (src/export.rs:1: `use crate::cut::CutStats;`)"
    );
}

#[test]
fn a_pure_core_naming_an_engine_crate_fails_but_comments_and_strings_do_not() {
    let t = tree(&[
        (
            "src/mesh/mod.rs",
            "// bevy_ecs is not used here\n/* nor wgpu */\nconst S: &str = \"rapier // parry\";\n",
        ),
        ("src/mesh/split.rs", "use bevy_ecs::prelude::Component;\n"),
        ("src/model/mod.rs", "fn f<'a>(c: char) -> bool { c == '\"' }\nconst R: &str = r#\"wgpu\"#;\n"),
    ]);
    let found = problems(&t);
    assert_eq!(found.len(), 1, "{found:#?}");
    assert!(
        found[0].starts_with("src/mesh/split.rs:1: `use bevy_ecs::prelude::Component;`: mesh is a pure core")
    );
}

#[test]
fn a_module_in_no_layer_is_named() {
    let t = tree(&[("src/active.rs", "use crate::eval::x;\n"), ("src/eval/mod.rs", "\n")]);
    let found = problems(&t);
    assert_eq!(found.len(), 1, "{found:#?}");
    assert!(found[0].contains("`active` is in no layer"), "{}", found[0]);
}
