//! The map stays true (issue 33): every `tests/integration/*.rs` file is a module of the one test
//! binary, `tests/integration/main.rs` (fil-cli's only `[[test]]`: an undeclared file never runs, and nothing
//! else says so), and named in ARCHITECTURE.md, and every module a crate declares (`mod x;`, `pub mod x;`, ... in its
//! `src/lib.rs` or `src/main.rs` and in each folder module's `mod.rs`) is named, in backticks, in
//! that crate's section of ARCHITECTURE.md. Reads files only; runs nothing.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The workspace root (this file is `tests/integration/tidy.rs`, compiled into fil-cli's test binary).
fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("fil-cli has a parent folder")
        .to_path_buf()
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()))
}

fn toml_of(path: &Path) -> toml::Table {
    read(path)
        .parse()
        .unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()))
}

/// Every backticked span of `text`, as written between the backticks.
fn backticked(text: &str) -> BTreeSet<&str> {
    text.split('`').skip(1).step_by(2).collect()
}

/// Whether a backticked span names module (or file) `name`: the name itself, `name.rs`, the
/// folder `name/` or `name/*`, or a path ending in it (`cmd/bench/memory`, `pipeline/spec.rs`,
/// `fil_steps::sensors`).
fn names(span: &str, name: &str) -> bool {
    let span = span
        .strip_suffix("/*")
        .unwrap_or(span)
        .trim_end_matches('/');
    let span = span.strip_suffix(".rs").unwrap_or(span);
    span == name || span.ends_with(&format!("/{name}")) || span.ends_with(&format!("::{name}"))
}

/// The section of ARCHITECTURE.md headed `### \`heading\``, up to the next heading of level 2 or 3.
fn section<'a>(doc: &'a str, heading: &str) -> &'a str {
    let head = format!("\n### `{heading}`\n");
    let start = doc
        .find(&head)
        .unwrap_or_else(|| panic!("ARCHITECTURE.md has no section {}", head.trim()))
        + head.len();
    let rest = &doc[start..];
    let end = rest
        .match_indices("\n## ")
        .chain(rest.match_indices("\n### "))
        .map(|(i, _)| i)
        .min()
        .unwrap_or(rest.len());
    &rest[..end]
}

/// The modules a file declares by `mod x;` (any visibility, any attributes before it on the
/// line); inline modules (`mod x { ... }`) are not files and are left out.
fn declared_mods(src: &str) -> Vec<String> {
    let mut out = Vec::new();
    for line in src.lines() {
        let mut l = line.trim();
        while l.starts_with("#[") {
            match l.find(']') {
                Some(i) => l = l[i + 1..].trim_start(),
                None => break,
            }
        }
        if let Some(rest) = l.strip_prefix("pub") {
            l = rest.trim_start();
            if l.starts_with('(') {
                match l.find(')') {
                    Some(i) => l = l[i + 1..].trim_start(),
                    None => continue,
                }
            }
        }
        let Some(rest) = l.strip_prefix("mod ") else {
            continue;
        };
        let Some(name) = rest.trim().strip_suffix(';') else {
            continue;
        };
        let name = name.trim();
        if !name.is_empty() && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            out.push(name.to_string());
        }
    }
    out
}

/// The files of a crate that declare its modules: `src/lib.rs`, `src/main.rs` and every `mod.rs`
/// under `src/`.
fn module_roots(krate: &Path) -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap_or_else(|e| panic!("listing {}: {e}", dir.display()))
            .map(|e| e.expect("a folder entry").path())
            .collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                walk(&p, out);
            } else if p.file_name().is_some_and(|n| n == "mod.rs") {
                out.push(p);
            }
        }
    }
    let src = krate.join("src");
    let mut out: Vec<PathBuf> = ["lib.rs", "main.rs"]
        .iter()
        .map(|f| src.join(f))
        .filter(|p| p.is_file())
        .collect();
    walk(&src, &mut out);
    out
}

#[test]
fn declares_mods_of_every_visibility_and_skips_inline_ones() {
    let src =
        "pub mod a;\nmod b;\npub(crate) mod c;\n#[cfg(test)] mod d;\n    pub(in crate::x) mod e;\n\
               mod inline {\n}\n// mod commented;\nuse x::mod_y;\n";
    assert_eq!(declared_mods(src), ["a", "b", "c", "d", "e"]);
    assert!(names("cmd/bench/memory", "memory"));
    assert!(names("world/", "world"));
    assert!(names("pipeline/*", "pipeline"));
    assert!(names("tests/integration/tidy.rs", "tidy"));
    assert!(names("fil_steps::sensors", "sensors"));
    assert!(!names("bench_memory", "memory"));
    assert!(!names("memory_use", "memory"));
}

#[test]
fn every_test_file_is_declared_and_named_in_the_architecture() {
    let root = root();
    // The one end-to-end test binary: fil-cli's only `[[test]]`, `tests/integration/main.rs`, whose
    // `mod` lines are the test files that run.
    let manifest = toml_of(&root.join("fil-cli/Cargo.toml"));
    let declared: Vec<PathBuf> = manifest
        .get("test")
        .and_then(|t| t.as_array())
        .expect("fil-cli/Cargo.toml declares [[test]] targets")
        .iter()
        .filter_map(|t| t.get("path")?.as_str())
        .map(|p| normalise(&root.join("fil-cli").join(p)))
        .collect();
    let binary = root.join("tests/integration/main.rs");
    assert_eq!(
        declared,
        std::slice::from_ref(&binary),
        "fil-cli/Cargo.toml must declare exactly one [[test]], path = \"../tests/integration/main.rs\""
    );
    let modules: BTreeSet<String> = declared_mods(&read(&binary)).into_iter().collect();
    let doc = read(&root.join("ARCHITECTURE.md"));
    let tests_section = section(&doc, "tests/");
    let in_section = backticked(tests_section);
    let anywhere = backticked(&doc);

    let mut files: Vec<PathBuf> = std::fs::read_dir(root.join("tests/integration"))
        .expect("listing tests/integration/")
        .map(|e| e.expect("a folder entry").path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "rs"))
        .collect();
    files.sort();
    assert!(
        files.len() > 1,
        "no test files found under {}",
        root.display()
    );

    let mut problems = Vec::new();
    for f in &files {
        let name = f.file_name().unwrap().to_string_lossy().into_owned();
        let module = name.trim_end_matches(".rs");
        if f != &binary && !modules.contains(module) {
            problems.push(format!(
                "tests/integration/{name} is not a module of tests/integration/main.rs (add `mod {module};`), \
                 so it never runs"
            ));
        }
        let full = format!("tests/integration/{name}");
        if !in_section.contains(name.as_str()) && !anywhere.contains(full.as_str()) {
            problems.push(format!(
                "tests/integration/{name} is not named in ARCHITECTURE.md (as `{name}` in its `tests/` \
                 section, or as `{full}`)"
            ));
        }
    }
    for m in &modules {
        if m != "common" && !files.contains(&root.join(format!("tests/integration/{m}.rs"))) {
            problems.push(format!(
                "tests/integration/main.rs declares `mod {m};` but there is no tests/integration/{m}.rs"
            ));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

/// `a/b/../c` as `a/c`, so a manifest's `../tests/x.rs` compares with the listed file.
fn normalise(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            std::path::Component::ParentDir => {
                out.pop();
            }
            std::path::Component::CurDir => {}
            c => out.push(c),
        }
    }
    out
}

#[test]
fn every_crate_module_is_named_in_its_crate_section() {
    let root = root();
    let workspace = toml_of(&root.join("Cargo.toml"));
    let members: Vec<&str> = workspace["workspace"]["members"]
        .as_array()
        .expect("the workspace lists its members")
        .iter()
        .filter_map(|m| m.as_str())
        .collect();
    assert!(members.contains(&"fil-cli"), "{members:?}");
    let doc = read(&root.join("ARCHITECTURE.md"));

    let mut problems = Vec::new();
    for member in members {
        let spans = backticked(section(&doc, member));
        for file in module_roots(&root.join(member)) {
            for m in declared_mods(&read(&file)) {
                if !spans.iter().any(|s| names(s, &m)) {
                    let at = file.strip_prefix(&root).unwrap_or(&file).display();
                    problems.push(format!(
                        "module `{m}` ({at}) is not named in the `{member}` section of ARCHITECTURE.md"
                    ));
                }
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}
