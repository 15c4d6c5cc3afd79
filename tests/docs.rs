//! Documentation that cannot rot: every `cargo run --release -- ...` line of
//! README.md and docs/*.md parses with the binary's own argument parser,
//! every flag of every subcommand is on docs/cli.md, every repository path
//! those files name exists, and the README's results table is the one its
//! committed reports give.

#[allow(dead_code)]
#[path = "../src/cli.rs"]
mod cli;

use std::path::{Path, PathBuf};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// README.md and docs/*.md (not docs/experiments: the history records
/// commands of earlier versions as they were run).
fn user_docs() -> Vec<PathBuf> {
    let mut files = vec![root().join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root().join("docs"))
        .expect("docs/")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    files.extend(docs);
    files
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Splits a shell line into words: single and double quotes, backslash
/// escapes, and a `#` comment after whitespace.
fn words(line: &str) -> Vec<String> {
    let (mut out, mut cur, mut quote, mut any) = (Vec::new(), String::new(), None, false);
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (quote, c) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), c) => cur.push(c),
            (None, '\'' | '"') => {
                quote = Some(c);
                any = true;
            }
            (None, '\\') => {
                if let Some(n) = chars.next() {
                    cur.push(n);
                    any = true;
                }
            }
            (None, '#') if cur.is_empty() && !any => break,
            (None, c) if c.is_whitespace() => {
                if any || !cur.is_empty() {
                    out.push(std::mem::take(&mut cur));
                    any = false;
                }
            }
            (None, c) => cur.push(c),
        }
    }
    if any || !cur.is_empty() {
        out.push(cur);
    }
    out
}

/// The `cargo run --release ... -- ARGS` commands of a file (continuation
/// lines joined), each with its line number: the arguments after `--`,
/// up to a shell operator. Example programs (`--example`) are not the CLI.
fn commands(text: &str) -> Vec<(usize, Vec<String>)> {
    let mut out = Vec::new();
    let mut lines = text.lines().enumerate();
    while let Some((i, line)) = lines.next() {
        let Some(at) = line.find("cargo run --release") else { continue };
        let mut joined = line[at..].trim_end().to_string();
        while joined.ends_with('\\') {
            joined.pop();
            match lines.next() {
                Some((_, next)) => joined.push_str(next),
                None => break,
            }
        }
        // Inline code in prose ends at its backtick.
        let joined = joined.split('`').next().unwrap_or_default();
        let w = words(joined);
        let Some(dash) = w.iter().position(|a| a == "--") else { continue };
        if w[..dash].iter().any(|a| a == "--example" || a == "--bench") {
            continue;
        }
        let args: Vec<String> = w[dash + 1..]
            .iter()
            .take_while(|a| !matches!(a.as_str(), "|" | "&&" | ";" | ">" | "2>&1" | "&"))
            .cloned()
            .collect();
        out.push((i + 1, args));
    }
    out
}

#[test]
fn every_documented_command_parses() {
    let mut failures = Vec::new();
    let mut seen = 0;
    for file in user_docs() {
        for (line, args) in commands(&read(&file)) {
            seen += 1;
            let argv = std::iter::once("mandoline".to_string()).chain(args.iter().cloned());
            if let Err(e) = cli::parse_only(argv) {
                let first = e.to_string().lines().next().unwrap_or_default().to_string();
                failures.push(format!(
                    "{}:{line}: mandoline {}\n    {first}",
                    file.display(),
                    args.join(" ")
                ));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} documented command(s) do not parse:\n{}",
        failures.len(),
        failures.join("\n")
    );
    assert!(seen >= 30, "found only {seen} documented commands");
}

#[test]
fn the_parser_refuses_what_the_docs_must_not_say() {
    for bad in [
        vec!["mandoline", "predict", "--data", "d", "--no-such-flag"],
        vec!["mandoline", "no-such-subcommand", "--data", "d"],
        vec!["mandoline", "plan", "--data", "d", "--id", "0", "--planner", "nope"],
    ] {
        assert!(cli::parse_only(bad.clone()).is_err(), "{bad:?} parsed");
    }
    let w = words("cargo run --release -- eval-predict --data 'a b' --json r.json   # a comment");
    assert_eq!(w[w.len() - 4..], ["--data", "a b", "--json", "r.json"]);
}

#[test]
fn every_flag_is_on_the_cli_page() {
    let page = read(&root().join("docs/cli.md"));
    let mut missing = Vec::new();
    for (sub, flags) in cli::subcommand_flags() {
        let heading = format!("## {sub}");
        let Some(start) =
            page.lines().position(|l| l.trim() == heading || l.starts_with(&format!("{heading} ")))
        else {
            missing.push(format!("no section `{heading}`"));
            continue;
        };
        let section: String =
            page.lines().skip(start + 1).take_while(|l| !l.starts_with("## ")).collect::<Vec<_>>().join("\n");
        for flag in flags {
            let used = section.match_indices(&flag).any(|(i, _)| {
                !section[i + flag.len()..].starts_with(|c: char| c.is_ascii_alphanumeric() || c == '-')
            });
            if !used && flag != "--help" && flag != "--version" {
                missing.push(format!("{sub} {flag}"));
            }
        }
    }
    assert!(missing.is_empty(), "docs/cli.md lacks: {}", missing.join(", "));
}

/// Words that name a repository path: they start with a tracked top-level
/// folder or file. Placeholders (`<name>`) and globs are not paths.
fn repository_paths(text: &str) -> Vec<String> {
    const TOPS: [&str; 11] = [
        "scenes/",
        "configs/",
        "assets/",
        "docs/",
        "src/",
        "tests/",
        "benches/",
        "examples/",
        "scripts/",
        ".ci/",
        "Cargo.toml",
    ];
    let mut out = Vec::new();
    let is_path_char = |c: char| c.is_ascii_alphanumeric() || "_-./".contains(c);
    let bytes: Vec<(usize, char)> = text.char_indices().collect();
    for (k, &(i, c)) in bytes.iter().enumerate() {
        let starts_word = k == 0 || !is_path_char(bytes[k - 1].1) || bytes[k - 1].1 == '/';
        if !starts_word || !(c.is_ascii_alphanumeric() || c == '.') {
            continue;
        }
        // A word that starts right after a `/` is the tail of another path.
        if k > 0 && bytes[k - 1].1 == '/' {
            continue;
        }
        let Some(top) = TOPS.iter().find(|t| text[i..].starts_with(*t)) else { continue };
        let end = text[i..].find(|c: char| !is_path_char(c)).map_or(text.len(), |n| i + n);
        let next = text[end..].chars().next();
        if matches!(next, Some('<' | '*' | '{' | '$')) {
            continue;
        }
        let path = text[i..end].trim_end_matches(['.', ',', ':']);
        if path.len() >= top.len() {
            out.push(path.to_string());
        }
    }
    out
}

/// Markdown link targets that are not web addresses or anchors.
fn relative_links(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = text;
    while let Some(at) = rest.find("](") {
        rest = &rest[at + 2..];
        let Some(end) = rest.find(')') else { break };
        let target = rest[..end].split('#').next().unwrap_or_default();
        if !target.is_empty() && !target.contains("://") && !target.starts_with("mailto:") {
            out.push(target.to_string());
        }
    }
    out
}

#[test]
fn every_named_path_exists() {
    let mut missing = Vec::new();
    for file in user_docs() {
        let text = read(&file);
        for p in repository_paths(&text) {
            if !root().join(&p).exists() {
                missing.push(format!("{}: {p}", file.display()));
            }
        }
        let dir = file.parent().expect("a folder");
        for link in relative_links(&text) {
            if !dir.join(&link).exists() {
                missing.push(format!("{}: link {link}", file.display()));
            }
        }
    }
    assert!(missing.is_empty(), "{} named path(s) do not exist:\n{}", missing.len(), missing.join("\n"));
}

/// `correct/judged` as the README writes it.
fn pct(j: &serde_json::Value) -> (f64, String) {
    let (c, n) = (j["correct"].as_u64().expect("correct"), j["judged"].as_u64().expect("judged"));
    let p = 100.0 * c as f64 / n as f64;
    (p, format!("{p:.1} % ({c}/{n})"))
}

fn pair(single: &serde_json::Value, sequential: &serde_json::Value) -> String {
    format!("{:.1} / {:.1} %", pct(single).0, pct(sequential).0)
}

/// The README's results table, made from the committed reports.
fn results_table() -> Vec<String> {
    let report = |p: &str| -> serde_json::Value {
        serde_json::from_str(&read(&root().join(p))).unwrap_or_else(|e| panic!("{p}: {e}"))
    };
    let mut rows = vec![
        "| predictor | camera | against expected outcomes | one settle | one settle: single / sequential cuts | report |"
            .to_string(),
        "| --- | --- | --- | --- | --- | --- |".to_string(),
    ];
    // (label, camera, report, None for the model or the baseline's name)
    let spec: [(&str, &str, &str, Option<&str>); 8] = [
        ("default model", "close", "assets/models/default/eval_test_400.json", None),
        (
            "`compose_64x128_paper_tch`",
            "paper",
            "assets/models/compose_64x128_paper_tch/eval_test_400.json",
            None,
        ),
        (
            "`compose_64x128_top_tch`",
            "from above",
            "assets/models/compose_64x128_top_tch/eval_test_400.json",
            None,
        ),
        (
            "floor: copy the initial state",
            "close",
            "assets/models/default/eval_test_400.json",
            Some("copy-initial"),
        ),
        (
            "ceiling: the true cut moved 1 mm",
            "close",
            "assets/models/default/eval_test_400.json",
            Some("truth-shift:1"),
        ),
        (
            "ceiling: the mean of 8 settles over ±1 mm",
            "close",
            "assets/models/default/eval_test_400.json",
            Some("truth-mean:1:8"),
        ),
        (
            "ceiling: the true cut moved 1 mm",
            "paper",
            "assets/eval/ceiling_shifts_test_400.json",
            Some("truth-shift:1"),
        ),
        (
            "ceiling: the true cut moved 2 mm",
            "from above",
            "assets/models/compose_64x128_top_tch/eval_test_400.json",
            Some("truth-shift:2"),
        ),
    ];
    for (label, camera, path, baseline) in spec {
        let r = report(path);
        let (expected, whole, single, sequential) = match baseline {
            None => (
                &r["expected"]["all"],
                &r["cut_discrimination_1cm"],
                &r["single_cuts"],
                &r["sequential_cuts"],
            ),
            Some(name) => {
                let b = r["baselines"]
                    .as_array()
                    .and_then(|bs| bs.iter().find(|b| b["name"] == name))
                    .unwrap_or_else(|| panic!("{path} has no baseline {name}"));
                let w = &b["whole_image"];
                (&b["expected"]["all"], &w["all"], &w["single_cuts"], &w["sequential_cuts"])
            }
        };
        let expected = if expected.is_null() { "–".to_string() } else { pct(expected).1 };
        rows.push(format!(
            "| {label} | {camera} | {expected} | {} | {} | `{path}` |",
            pct(whole).1,
            pair(single, sequential)
        ));
    }
    rows
}

#[test]
fn the_readme_results_are_the_reports() {
    let readme = read(&root().join("README.md"));
    let marker = "<!-- results: generated from the reports by tests/docs.rs -->";
    let at = readme.lines().position(|l| l.trim() == marker).expect("the README's results marker");
    let table: Vec<String> =
        readme.lines().skip(at + 1).take_while(|l| l.starts_with('|')).map(str::to_string).collect();
    let want = results_table();
    assert_eq!(
        table,
        want,
        "the README's results table differs from its reports; it should read:\n{}",
        want.join("\n")
    );
}

#[test]
fn each_folder_holds_one_kind_of_config() {
    let ron = |dir: &str| -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(root().join(dir))
            .unwrap_or_else(|e| panic!("{dir}: {e}"))
            .map(|e| e.expect("entry").path())
            .filter(|p| p.extension().is_some_and(|e| e == "ron"))
            .collect();
        v.sort();
        v
    };
    for scene in ron("scenes") {
        mandoline::core::scene::Scene::load(&scene)
            .unwrap_or_else(|e| panic!("scenes/ holds scenes only: {e}"));
    }
    for config in ron("configs/generate") {
        mandoline::engine::dataset::GenerateConfig::load(&config).unwrap_or_else(|e| panic!("{e}"));
    }
    for config in ron("configs/train") {
        mandoline::learn::train::TrainConfig::load(&config).unwrap_or_else(|e| panic!("{e}"));
    }
}
