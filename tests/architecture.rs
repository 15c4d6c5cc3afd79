//! The import order of `src/` (docs/architecture.md, "The five wings",
//! draws it). `src/` is five wings, each a folder of modules; it reads the
//! sources and fails, naming the file, the line and the path, when
//! - a module imports one in a higher wing
//!   (`core` < `engine` < `learn` < `plan` < `lab` < the binary's `cli`),
//! - two modules import each other, directly or through others,
//! - a pure module (every module of `core`, `learn::model`,
//!   `plan::planner`) names an ECS, physics or rendering crate,
//! - a top-level entry of `src/` is not a wing, or a wing has no module doc,
//! - a function is longer than [`MAX_FN_LINES`] lines.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The wings, lowest first, with what each holds. A module may import its
/// own wing and those below, never one above; imports must not loop.
const WINGS: &[(&str, &str)] = &[
    ("core", "geometry, manipulation, scene format, camera, files, figures"),
    (
        "engine",
        "the world in a schedule: physics, render, capture, knife, cut, script, runner, data-set format",
    ),
    ("learn", "networks, state tensors, model loading, training"),
    ("plan", "planning algorithms, the PlanCut driver"),
    ("lab", "generation, evaluation, reports"),
    ("cli", "the binary: parsing and dispatch"),
];

/// Modules that may name no ECS, physics or rendering crate: a whole wing
/// (`core`) or one module (`learn::model`).
const PURE: &[&str] = &["core", "learn::model", "plan::planner"];

/// Crates a pure module may not name.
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

/// The path after `at` in `line` as up to two segments (`wing::module`),
/// or the groups of a brace list starting there (`{a::b, c::d}`).
fn paths_at(text: &str, line: &str, n: usize, at: usize, segments: usize) -> Vec<String> {
    if line[at..].starts_with('{') {
        // `use crate::{a::b, c::{d, e}}`, possibly over several lines.
        let group = group_after(text, &line[..at], n);
        return leading_paths(&group, segments);
    }
    let mut out = Vec::new();
    let mut rest = &line[at..];
    for _ in 0..segments {
        let name = ident_at(rest, 0);
        if name.is_empty() {
            break;
        }
        out.push(name.to_string());
        rest = &rest[name.len()..];
        match rest.strip_prefix("::") {
            Some(r) if !r.starts_with('{') => rest = r,
            Some(r) => {
                // `crate::engine::{physics, knife}`: one path per member.
                let Some(pos) = line.len().checked_sub(r.len()) else { break };
                let head = out.join("::");
                return paths_at(text, line, n, pos, segments - out.len())
                    .into_iter()
                    .map(|m| format!("{head}::{m}"))
                    .collect();
            }
            None => break,
        }
    }
    vec![out.join("::")]
}

/// The modules (`wing::module`) that `text` refers to, with the line and its
/// text. `roots` are the path roots that mean the crate: `crate::` in the
/// library, `mandoline::` in the binary. `wing` is the file's own wing and
/// `depth` how many `super::` lead from the file to the crate, so that
/// `super::super::x` resolves to the crate's `x` or the wing's `x`.
fn references(text: &str, roots: &[&str], wing: &str, depth: usize) -> Vec<(String, usize, String)> {
    let text = strip_comments(text);
    let mut found = Vec::new();
    for (n, line) in text.lines().enumerate() {
        // (where the path starts, the prefix it resolves under)
        let mut heads: Vec<(usize, String)> = Vec::new();
        for root in roots {
            let pat = format!("{root}::");
            let mut from = 0;
            while let Some(k) = line[from..].find(&pat) {
                let at = from + k;
                if !ident_char(line[..at].chars().last().as_ref()) {
                    heads.push((at + pat.len(), String::new()));
                }
                from = at + pat.len();
            }
        }
        for (ups, prefix) in [(depth, String::new()), (depth.wrapping_sub(1), format!("{wing}::"))] {
            if ups == 0 || ups == usize::MAX {
                continue;
            }
            let pat = "super::".repeat(ups);
            let mut from = 0;
            while let Some(k) = line[from..].find(&pat) {
                let at = from + k;
                if !ident_char(line[..at].chars().last().as_ref())
                    && !line[at + pat.len()..].starts_with("super")
                {
                    heads.push((at + pat.len(), prefix.clone()));
                }
                from = at + pat.len();
            }
        }
        for (at, prefix) in heads {
            let segments = if prefix.is_empty() { 2 } else { 1 };
            for path in paths_at(&text, line, n, at, segments) {
                found.push((format!("{prefix}{path}"), n + 1, line.trim().to_string()));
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

/// The first `segments` path segments of each comma-separated item at
/// brace depth 0 (an item `a::{b, c}` gives `a::b` and `a::c`).
fn leading_paths(group: &str, segments: usize) -> Vec<String> {
    let mut paths = Vec::new();
    let mut depth = 0;
    let mut item = String::new();
    for ch in group.chars().chain(std::iter::once(',')) {
        match ch {
            '{' => depth += 1,
            '}' => depth -= 1,
            ',' if depth == 0 => {
                let item_text = std::mem::take(&mut item);
                let item_text = item_text.trim();
                if item_text.is_empty() {
                    continue;
                }
                let parts: Vec<&str> = item_text.split("::").map(str::trim).collect();
                let head: Vec<&str> = parts.iter().take(segments).copied().collect();
                match head.last() {
                    Some(last) if last.starts_with('{') && head.len() > 1 => {
                        let inner = item_text[item_text.find('{').unwrap_or(0) + 1..].trim_end_matches('}');
                        let base = head[..head.len() - 1].join("::");
                        for m in leading_paths(inner, segments - (head.len() - 1)) {
                            paths.push(format!("{base}::{m}"));
                        }
                    }
                    _ => {
                        let name: Vec<&str> = head
                            .iter()
                            .map(|p| {
                                p.split(|c: char| !(c.is_alphanumeric() || c == '_')).next().unwrap_or("")
                            })
                            .collect();
                        paths.push(name.join("::"));
                    }
                }
                continue;
            }
            _ => {}
        }
        item.push(ch);
    }
    paths
}

/// A source tree: module (`wing::module`, or `cli`) to its files (path,
/// text), and the top-level entries of `src/` with their wing doc.
#[derive(Default)]
struct Tree {
    modules: BTreeMap<String, Vec<(String, String)>>,
    /// Top-level entry (`core`, `cli`, a stray `foo`) to its `mod.rs` text.
    entries: BTreeMap<String, String>,
}

impl Tree {
    fn add(&mut self, rel: &str, text: &str) {
        let parts: Vec<&str> = rel.split('/').collect();
        let top = parts[0].trim_end_matches(".rs").to_string();
        if top == "lib" || top == "main" {
            return;
        }
        if parts.len() == 2 && parts[1] == "mod.rs" {
            self.entries.insert(top, text.to_string());
            return;
        }
        self.entries.entry(top.clone()).or_default();
        let module = match parts.get(1) {
            Some(m) if parts.len() >= 2 => format!("{top}::{}", m.trim_end_matches(".rs")),
            _ => top,
        };
        self.modules.entry(module).or_default().push((format!("src/{rel}"), text.to_string()));
    }
}

/// Reads `src/`: every `.rs` file under it, by module (`lib.rs` and
/// `main.rs` are the roots, not modules).
fn read_tree(src: &Path) -> Tree {
    let mut tree = Tree::default();
    for (rel, text) in read_sources(src) {
        tree.add(&rel, &text);
    }
    tree
}

/// Every `.rs` file under `src`: its path relative to `src`, and its text.
fn read_sources(src: &Path) -> Vec<(String, String)> {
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
    files
        .iter()
        .map(|path| {
            let rel = path.strip_prefix(src).expect("under src").display().to_string();
            (rel, std::fs::read_to_string(path).expect("read a source file"))
        })
        .collect()
}

/// The wing of a module (`engine::physics` is in `engine`).
fn wing_of(module: &str) -> &str {
    module.split("::").next().unwrap_or(module)
}

/// Module to the modules it refers to, with one reference each.
fn graph(tree: &Tree) -> BTreeMap<String, BTreeMap<String, Use>> {
    let mut g: BTreeMap<String, BTreeMap<String, Use>> = BTreeMap::new();
    for (module, files) in &tree.modules {
        let edges = g.entry(module.clone()).or_default();
        let wing = wing_of(module);
        for (file, text) in files {
            // How many `super::` lead to the crate: one per directory below
            // src/, plus one unless the file is its directory's mod.rs.
            let dirs = file.matches('/').count() - 1;
            let depth = if file.ends_with("/mod.rs") { dirs } else { dirs + 1 };
            let roots: &[&str] = if wing == "cli" { &["mandoline", "crate"] } else { &["crate"] };
            for (name, line, text) in references(text, roots, wing, depth) {
                // A module, or a whole wing named bare.
                if !tree.modules.contains_key(&name) && !tree.entries.contains_key(&name) {
                    continue;
                }
                let target = name;
                if &target != module {
                    edges.entry(target).or_insert(Use { file: file.clone(), line, text });
                }
            }
        }
    }
    g
}

fn rank_of(wing: &str) -> Option<usize> {
    WINGS.iter().position(|(w, _)| *w == wing)
}

fn is_pure(module: &str) -> bool {
    PURE.iter().any(|p| module == *p || wing_of(module) == *p)
}

/// Every problem with `tree`, one line each.
fn problems(tree: &Tree) -> Vec<String> {
    let g = graph(tree);
    let mut out = Vec::new();
    for (entry, doc) in &tree.entries {
        if rank_of(entry).is_none() {
            out.push(format!(
                "src/{entry}: `{entry}` is in no wing: move it into one of {} (see docs/architecture.md)",
                WINGS.iter().map(|(w, _)| *w).filter(|w| *w != "cli").collect::<Vec<_>>().join(", ")
            ));
        } else if entry != "cli" && !doc.trim_start().starts_with("//!") {
            out.push(format!(
                "src/{entry}/mod.rs: the wing `{entry}` has no module doc: say what it holds and which wings it may import"
            ));
        }
    }
    for (module, edges) in &g {
        let Some(from) = rank_of(wing_of(module)) else { continue };
        for (to, u) in edges {
            let Some(into) = rank_of(wing_of(to)) else { continue };
            if into > from {
                out.push(format!(
                    "{}:{}: `{}`: {module} ({}) imports {to} ({}), a higher wing",
                    u.file, u.line, u.text, WINGS[from].0, WINGS[into].0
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
    for (module, files) in &tree.modules {
        if !is_pure(module) {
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
                                "{file}:{}: `{}`: {module} is pure and may not name `{name}` (ECS, physics or rendering)",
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
    assert!(
        tree.modules.contains_key("engine::run") && tree.modules.contains_key("core::mesh"),
        "src/ was not read: {:?}",
        tree.modules.keys()
    );
    let found = problems(&tree);
    assert!(found.is_empty(), "the import order is broken:\n{}", found.join("\n"));
}

fn tree(files: &[(&str, &str)]) -> Tree {
    let mut t = Tree::default();
    for w in ["core", "engine", "learn", "plan", "lab"] {
        t.add(&format!("{w}/mod.rs"), "//! A wing.\n");
    }
    for (path, text) in files {
        t.add(path.trim_start_matches("src/"), text);
    }
    t
}

#[test]
fn an_upward_import_is_named_with_its_file_and_line() {
    let t = tree(&[
        ("src/core/mesh/mod.rs", "pub struct Mesh;\n"),
        (
            "src/engine/physics.rs",
            "use crate::core::mesh::Mesh;\n\nuse crate::{lab::generate::Sampler, core::mesh};\n",
        ),
        ("src/engine/dataset/mod.rs", "use super::super::physics;\n"),
        ("src/lab/generate.rs", "use crate::core::mesh::Mesh;\n"),
    ]);
    let found = problems(&t);
    assert_eq!(found.len(), 1, "{found:#?}");
    assert!(
        found[0].starts_with(
            "src/engine/physics.rs:3: `use crate::{lab::generate::Sampler, core::mesh};`: engine::physics (engine) imports lab::generate (lab), a higher wing"
        ),
        "{}",
        found[0]
    );
}

#[test]
fn super_paths_resolve_to_the_crate_or_the_wing() {
    let t = tree(&[
        (
            "src/learn/train/data.rs",
            "use super::super::super::lab::eval::x;\nuse super::super::model::Net;\n",
        ),
        ("src/learn/model/mod.rs", "\n"),
        ("src/lab/eval.rs", "\n"),
    ]);
    let g = graph(&t);
    let edges: Vec<&String> = g["learn::train"].keys().collect();
    assert_eq!(edges, ["lab::eval", "learn::model"]);
    assert_eq!(problems(&t).len(), 1, "{:#?}", problems(&t));
}

#[test]
fn a_loop_within_a_wing_is_named_edge_by_edge() {
    let t = tree(&[
        ("src/engine/cut.rs", "fn f() { crate::engine::knife::go(); }\n"),
        ("src/engine/knife.rs", "use crate::{\n    engine::export::Log,\n    engine::physics,\n};\n"),
        ("src/engine/export.rs", "use crate::engine::cut::CutStats;\n"),
        ("src/engine/physics.rs", "\n"),
    ]);
    let found = problems(&t);
    assert_eq!(found.len(), 1, "{found:#?}");
    assert_eq!(
        found[0],
        "import loop: engine::cut -> engine::knife (src/engine/cut.rs:1: `fn f() { crate::engine::knife::go(); }`), engine::knife -> engine::export (src/engine/knife.rs:1: `use crate::{`), engine::export -> engine::cut (src/engine/export.rs:1: `use crate::engine::cut::CutStats;`)"
    );
}

#[test]
fn a_pure_module_naming_an_engine_crate_fails_but_comments_and_strings_do_not() {
    let t = tree(&[
        (
            "src/core/mesh/mod.rs",
            "// bevy_ecs is not used here\n/* nor wgpu */\nconst S: &str = \"rapier // parry\";\n",
        ),
        ("src/core/mesh/split.rs", "use bevy_ecs::prelude::Component;\n"),
        ("src/learn/model/mod.rs", "fn f<'a>(c: char) -> bool { c == '\"' }\nconst R: &str = r#\"wgpu\"#;\n"),
        ("src/learn/train.rs", "use bevy_ecs::prelude::Resource;\n"),
    ]);
    let found = problems(&t);
    assert_eq!(found.len(), 1, "{found:#?}");
    assert!(
        found[0]
            .starts_with("src/core/mesh/split.rs:1: `use bevy_ecs::prelude::Component;`: core::mesh is pure"),
        "{}",
        found[0]
    );
}

#[test]
fn an_entry_in_no_wing_and_a_wing_without_a_doc_are_named() {
    let mut t = tree(&[("src/active.rs", "use crate::lab::eval::x;\n"), ("src/lab/eval/mod.rs", "\n")]);
    t.add("plan/mod.rs", "pub mod planner;\n");
    let found = problems(&t);
    assert_eq!(found.len(), 2, "{found:#?}");
    assert!(found[0].contains("`active` is in no wing"), "{}", found[0]);
    assert!(found[1].contains("the wing `plan` has no module doc"), "{}", found[1]);
}

/// The longest a function may be: lines from its `fn` to its closing
/// brace. A longer one is split into well-named pieces.
const MAX_FN_LINES: usize = 80;

/// Functions still longer than [`MAX_FN_LINES`], by file and name, each
/// with why it is left for now. An entry that is no longer too long fails
/// [`no_function_in_src_is_too_long`] until it is removed.
const LONG_FNS_LEFT: &[(&str, &str, &str)] = &[];

/// `code` (comments already blanked) with the insides of its string and
/// char literals blanked, line breaks kept: braces in them are not code.
fn blank_literals(code: &str) -> String {
    let c: Vec<char> = code.chars().collect();
    let mut out = String::with_capacity(code.len());
    let blank = |out: &mut String, inside: &[char]| {
        out.extend(inside.iter().map(|ch| if *ch == '\n' { '\n' } else { ' ' }));
    };
    let mut i = 0;
    while i < c.len() {
        let raw =
            c[i] == 'r' && matches!(c.get(i + 1), Some('"' | '#')) && !ident_char(c.get(i.wrapping_sub(1)));
        let hashes = if raw { c[i + 1..].iter().take_while(|ch| **ch == '#').count() } else { 0 };
        if raw && c.get(i + 1 + hashes) == Some(&'"') {
            let start = i + 2 + hashes;
            let mut j = start;
            while j < c.len() && !(c[j] == '"' && (0..hashes).all(|h| c.get(j + 1 + h) == Some(&'#'))) {
                j += 1;
            }
            let end = (j + 1 + hashes).min(c.len());
            out.extend(&c[i..start]);
            blank(&mut out, &c[start..j.min(c.len())]);
            out.extend(&c[j.min(c.len())..end]);
            i = end;
        } else if c[i] == '"' {
            let mut j = i + 1;
            while j < c.len() && c[j] != '"' {
                j += if c[j] == '\\' { 2 } else { 1 };
            }
            out.push('"');
            blank(&mut out, &c[i + 1..j.min(c.len())]);
            i = j.min(c.len());
            if i < c.len() {
                out.push('"');
                i += 1;
            }
        } else if c[i] == '\'' && (c.get(i + 2) == Some(&'\'') || c.get(i + 1) == Some(&'\\')) {
            let mut j = i + 2;
            while j < c.len() && c[j] != '\'' {
                j += 1;
            }
            out.push_str("' '");
            i = (j + 1).min(c.len());
        } else {
            out.push(c[i]);
            i += 1;
        }
    }
    out
}

/// Each function of `text` that has a body: its name, the line of its
/// `fn` and its length in lines (from that line to its closing brace's).
/// Bodies are found by matching braces on the text with comments and
/// literals blanked; `fn(..)` types and bodiless declarations are skipped.
fn functions(text: &str) -> Vec<(String, usize, usize)> {
    let c: Vec<char> = blank_literals(&strip_comments(text)).chars().collect();
    let mut line_at = Vec::with_capacity(c.len());
    let mut line = 1;
    for ch in &c {
        line_at.push(line);
        line += usize::from(*ch == '\n');
    }
    let mut out = Vec::new();
    let mut i = 0;
    while i + 2 < c.len() {
        if !(c[i] == 'f'
            && c[i + 1] == 'n'
            && c[i + 2].is_whitespace()
            && !ident_char(c.get(i.wrapping_sub(1))))
        {
            i += 1;
            continue;
        }
        let mut j = i + 2;
        while j < c.len() && c[j].is_whitespace() {
            j += 1;
        }
        let name: String = c[j..].iter().take_while(|ch| ch.is_alphanumeric() || **ch == '_').collect();
        if let Some(open) = body_start(&c, j).filter(|_| !name.is_empty()) {
            let mut depth = 0;
            let close = (open..c.len()).find(|&k| {
                depth += i32::from(c[k] == '{') - i32::from(c[k] == '}');
                depth == 0
            });
            let last = line_at[close.unwrap_or(c.len() - 1)];
            out.push((name.clone(), line_at[i], last - line_at[i] + 1));
        }
        i = j + name.len();
    }
    out
}

/// Where the body of the function whose signature starts at `from`
/// opens: the first `{` outside parentheses and brackets, unless a `;`
/// (a declaration without a body) comes first.
fn body_start(c: &[char], from: usize) -> Option<usize> {
    let mut depth = 0;
    for (k, ch) in c.iter().enumerate().skip(from) {
        match ch {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ';' if depth == 0 => return None,
            '{' if depth == 0 => return Some(k),
            _ => {}
        }
    }
    None
}

/// Each function of `files` (path, text) over [`MAX_FN_LINES`] and not in
/// [`LONG_FNS_LEFT`], one line each naming its file, line and length.
fn long_functions(files: &[(String, String)]) -> Vec<String> {
    let mut out = Vec::new();
    for (file, text) in files {
        for (name, line, len) in functions(text) {
            let left = LONG_FNS_LEFT.iter().any(|(f, n, _)| f == file && *n == name);
            if len > MAX_FN_LINES && !left {
                out.push(format!(
                    "{file}:{line}: `{name}` is {len} lines, more than {MAX_FN_LINES}: split it into well-named pieces"
                ));
            }
        }
    }
    out
}

#[test]
fn no_function_in_src_is_too_long() {
    let files: Vec<(String, String)> = read_sources(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"))
        .into_iter()
        .map(|(rel, text)| (format!("src/{rel}"), text))
        .collect();
    assert!(files.len() > 50, "src/ was not read: {} files", files.len());
    let found = long_functions(&files);
    assert!(found.is_empty(), "functions too long:\n{}", found.join("\n"));
    let stale: Vec<String> = LONG_FNS_LEFT
        .iter()
        .filter(|(file, name, _)| {
            !files.iter().any(|(f, text)| {
                f == file && functions(text).iter().any(|(n, _, len)| n == name && *len > MAX_FN_LINES)
            })
        })
        .map(|(file, name, _)| format!("{file}: `{name}`"))
        .collect();
    assert!(stale.is_empty(), "no longer too long, remove from LONG_FNS_LEFT: {}", stale.join(", "));
}

#[test]
fn the_function_counter_matches_bodies_not_braces_in_literals_or_comments() {
    let mut text = String::from(
        "fn short() {\n    let s = \"}\";\n}\n\n/// fn not_me() {\ntrait T {\n    fn declared(&self);\n    \
         fn with_body(&self) -> [u8; 2] {\n        // }\n        [b'{', b'}']\n    }\n}\n\
         type F = fn(u8) -> u8;\nconst R: &str = r#\"fn fake() {\"#;\nfn long<'a>(x: &'a str) {\n",
    );
    for _ in 0..80 {
        text.push_str("    g(x);\n");
    }
    text.push_str("}\n");
    let found: Vec<(String, usize, usize)> = functions(&text);
    let expected = [("short", 1, 3), ("with_body", 8, 4), ("long", 15, 82)];
    assert_eq!(found, expected.map(|(n, l, len)| (n.to_string(), l, len)));
    let files = [("src/core/x.rs".to_string(), text)];
    assert_eq!(
        long_functions(&files),
        ["src/core/x.rs:15: `long` is 82 lines, more than 80: split it into well-named pieces"]
    );
}
