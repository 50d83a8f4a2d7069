//! One option vocabulary (issue 38): walks the real binary's `--help`, `fil --help` and every
//! subcommand's, nested ones included (`cloud serve`, `bench memory`, ...), and checks the shared
//! options' names: every command that writes a file names it `-o/--output` (and no command has
//! an option `--out`); the commands the README says take `--seed` take it, and the ones it says
//! take none do not, so the README's sentence names every command exactly once; `--repeat` is
//! offered by the benchmarks that repeat and not by `bench memory`, which measures once. Also:
//! the scripts in `scripts/` print their usage and packages with `--help`, and a script that
//! calls fil passes fil's own error on when fil fails.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::{fil, scratch};

/// Commands that write a file or folder the user names: the one named `-o/--output`.
const WRITERS: &[&str] = &[
    "record",
    "render",
    "import ros2",
    "train-local",
    "export-weights",
    "export-onnx",
    "fuse-label",
    "train-guide",
    "transfer",
    "cloud replay",
    "robot",
    "evaluate",
    "predict",
    "report",
    "preview",
];

/// Commands that write no file of their own, and why.
const NON_WRITERS: &[(&str, &str)] = &[
    (
        "cloud serve",
        "publishes to the exchange; --work is its working folder",
    ),
    ("inspect", "prints to stdout"),
    ("run", "the pipeline's stages write their outs"),
    ("bench", "every benchmark prints its figures"),
];

/// One command's options, from its `--help`: long name -> short letter, if any.
type Options = BTreeMap<String, Option<char>>;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the workspace root")
        .to_path_buf()
}

/// `fil WORDS --help`, its stdout.
fn help(words: &[&str]) -> String {
    let dir = std::env::temp_dir();
    let mut args: Vec<&str> = words.to_vec();
    args.push("--help");
    let out = fil(&dir, &args);
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "`fil {}` failed ({}):\n{}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

/// The subcommands a help text lists (its `Commands:` section, `help` left out).
fn subcommands(text: &str) -> Vec<String> {
    let mut names = Vec::new();
    let mut inside = false;
    for line in text.lines() {
        if line.trim_end() == "Commands:" {
            inside = true;
            continue;
        }
        if !inside {
            continue;
        }
        if line.trim().is_empty() || !line.starts_with(' ') {
            break;
        }
        // A name sits at two spaces; wrapped descriptions are indented further.
        let Some(rest) = line.strip_prefix("  ") else {
            continue;
        };
        if rest.starts_with(' ') {
            continue;
        }
        let name = rest.split_whitespace().next().unwrap_or_default();
        if name != "help" {
            names.push(name.to_string());
        }
    }
    names
}

/// The options a help text lists: lines `  -o, --output <OUTPUT>` or `      --seed <SEED>`.
fn options(text: &str) -> Options {
    let mut out = Options::new();
    for line in text.lines() {
        let indent = line.len() - line.trim_start().len();
        if !(2..=6).contains(&indent) {
            continue;
        }
        let t = line.trim_start();
        let (short, rest) = match t.as_bytes() {
            [b'-', c, b',', b' ', ..] if c.is_ascii_alphabetic() => (Some(*c as char), &t[4..]),
            _ => (None, t),
        };
        let Some(long) = rest.strip_prefix("--") else {
            continue;
        };
        let name: String = long
            .chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '-')
            .collect();
        if !name.is_empty() {
            out.insert(name, short);
        }
    }
    out
}

/// Every leaf command ("record", "cloud serve", "bench memory", ...) with its help text.
fn leaves() -> BTreeMap<String, String> {
    fn walk(words: &mut Vec<String>, acc: &mut BTreeMap<String, String>) {
        let args: Vec<&str> = words.iter().map(String::as_str).collect();
        let text = help(&args);
        let subs = subcommands(&text);
        if subs.is_empty() {
            acc.insert(words.join(" "), text);
            return;
        }
        for s in subs {
            words.push(s);
            walk(words, acc);
            words.pop();
        }
    }
    let top = help(&[]);
    let subs = subcommands(&top);
    assert!(
        subs.len() >= 10 && subs.contains(&"record".to_string()),
        "`fil --help` lists too few commands ({subs:?}):\n{top}"
    );
    let mut acc = BTreeMap::new();
    for s in subs {
        walk(&mut vec![s], &mut acc);
    }
    acc
}

/// `name` is `pattern` or, for a pattern naming a command group (`bench`), one of its commands.
fn matches(pattern: &str, name: &str) -> bool {
    name == pattern
        || name
            .strip_prefix(pattern)
            .is_some_and(|r| r.starts_with(' '))
}

/// The README's `--seed` paragraph: (the commands it says take `--seed`, those it says take none).
fn readme_seed_lists() -> (Vec<String>, Vec<String>) {
    let path = repo().join("README.md");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let para = text
        .split("\n\n")
        .find(|p| p.trim_start().starts_with("Where randomness enters"))
        .unwrap_or_else(|| panic!("README.md: no paragraph starting `Where randomness enters`"));
    let para = para.replace('\n', " ");
    let (takes, rest) = para
        .split_once(". ")
        .unwrap_or_else(|| panic!("README.md: the --seed paragraph has one sentence: {para}"));
    let none = rest
        .split("take no `--seed`")
        .next()
        .unwrap_or_else(|| panic!("README.md: no `take no --seed` in: {para}"));
    assert!(
        rest.contains("take no `--seed`"),
        "README.md: the --seed paragraph's second sentence must say which commands \
         take no `--seed`: {para}"
    );
    let names = |s: &str| -> Vec<String> {
        s.split('`')
            .skip(1)
            .step_by(2)
            .filter_map(|c| c.strip_prefix("fil ").map(str::to_string))
            .collect()
    };
    (names(takes), names(none))
}

#[test]
fn every_writer_names_its_output_dash_o_output() {
    let leaves = leaves();
    let mut unclassified = Vec::new();
    for (name, text) in &leaves {
        let opts = options(text);
        assert!(
            !opts.contains_key("out"),
            "`fil {name}` has an option --out (the vocabulary is -o/--output):\n{text}"
        );
        for (long, short) in &opts {
            if *short == Some('o') {
                assert_eq!(long, "output", "`fil {name}`: -o is --{long}:\n{text}");
            }
        }
        let writer = WRITERS.iter().any(|w| w == name);
        let other = NON_WRITERS.iter().any(|(w, _)| matches(w, name));
        match (writer, other) {
            (true, false) => assert_eq!(
                opts.get("output"),
                Some(&Some('o')),
                "`fil {name}` writes a file but does not name it -o/--output:\n{text}"
            ),
            (false, true) => {}
            _ => unclassified.push(name.clone()),
        }
    }
    assert!(
        unclassified.is_empty(),
        "commands neither or both in WRITERS and NON_WRITERS (say which they are): {unclassified:?}"
    );
    for w in WRITERS {
        assert!(leaves.contains_key(*w), "no command `fil {w}` any more");
    }
}

#[test]
fn the_readme_names_exactly_the_commands_that_take_seed() {
    let leaves = leaves();
    let (takes, none) = readme_seed_lists();
    assert!(
        takes.len() >= 5,
        "README.md lists too few commands taking --seed: {takes:?}"
    );
    let mut listed: BTreeMap<&str, &str> = BTreeMap::new();
    for (pattern, says) in takes
        .iter()
        .map(|p| (p, "takes"))
        .chain(none.iter().map(|p| (p, "takes no")))
    {
        let hit: Vec<&String> = leaves.keys().filter(|n| matches(pattern, n)).collect();
        assert!(
            !hit.is_empty(),
            "README.md says `fil {pattern}` {says} --seed, but there is no such command"
        );
        for name in hit {
            let before = listed.insert(name, says);
            assert!(
                before.is_none(),
                "README.md names `fil {name}` twice in its --seed sentences"
            );
            let has = options(&leaves[name]).contains_key("seed");
            assert_eq!(
                has,
                says == "takes",
                "README.md says `fil {name}` {says} --seed; its help:\n{}",
                leaves[name]
            );
        }
    }
    let missing: Vec<&String> = leaves
        .keys()
        .filter(|n| !listed.contains_key(n.as_str()))
        .collect();
    assert!(
        missing.is_empty(),
        "README.md's --seed sentences do not say whether these take --seed: {missing:?}"
    );
    for (name, text) in &leaves {
        assert!(
            !text.to_lowercase().contains("every command takes"),
            "`fil {name} --help` still claims every command takes an option:\n{text}"
        );
    }
}

#[test]
fn repeat_is_offered_where_a_benchmark_repeats() {
    let leaves = leaves();
    let benches: Vec<&String> = leaves.keys().filter(|n| matches("bench", n)).collect();
    assert!(benches.len() >= 5, "too few benchmarks: {benches:?}");
    for name in benches {
        let has = options(&leaves[name]).contains_key("repeat");
        // The two measured once: memory (a 10 GiB dataset) and executor (a pipeline run twice).
        assert_eq!(
            has,
            name != "bench memory" && name != "bench executor",
            "`fil {name}`: --repeat offered = {has}:\n{}",
            leaves[name]
        );
    }
}

#[test]
fn robot_still_takes_its_old_out_option() {
    let argv = |flag: &'static str| {
        [
            "robot",
            "--exchange",
            "ex",
            "--id",
            "r",
            "--sensor",
            "rgb",
            "--data",
            "d.parquet",
            flag,
            "dir",
        ]
    };
    for flag in ["-o", "--output", "--out"] {
        let a: fil_steps::robot::RobotArgs =
            fil_steps::parse_args(argv(flag)).unwrap_or_else(|e| panic!("{flag}: {e}"));
        assert_eq!(a.output, PathBuf::from("dir"), "{flag}");
    }
    let text = help(&["robot"]);
    assert!(
        !options(&text).contains_key("out"),
        "--out is shown:\n{text}"
    );
}

/// A Python 3 to run the scripts with, or `None` (the script tests then say they skip).
fn python() -> Option<&'static str> {
    let ok = Command::new("python3")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    ok.then_some("python3")
}

#[test]
fn every_script_prints_its_usage_and_packages() {
    let dir = repo().join("scripts");
    let mut scripts: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("listing {}: {e}", dir.display()))
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "py" || x == "sh"))
        .collect();
    scripts.sort();
    assert!(scripts.len() >= 5, "too few scripts: {scripts:?}");
    let py = python();
    let mut checked = BTreeSet::new();
    for s in &scripts {
        let is_py = s.extension().is_some_and(|x| x == "py");
        let out = if is_py {
            let Some(py) = py else {
                eprintln!("skipping {}: no python3 on PATH", s.display());
                continue;
            };
            Command::new(py).arg(s).arg("--help").output()
        } else {
            Command::new("bash").arg(s).arg("--help").output()
        }
        .unwrap_or_else(|e| panic!("running {} --help: {e}", s.display()));
        let text = String::from_utf8_lossy(&out.stdout).to_lowercase();
        assert!(
            out.status.success(),
            "{} --help failed ({}):\n{}",
            s.display(),
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            text.contains("usage"),
            "{} --help shows no usage:\n{text}",
            s.display()
        );
        assert!(
            text.contains("packages"),
            "{} --help names no packages:\n{text}",
            s.display()
        );
        checked.insert(s.file_name().map(|n| n.to_string_lossy().into_owned()));
    }
    eprintln!("checked --help of {} scripts", checked.len());
}

#[test]
fn robust_fusion_passes_fils_error_on() {
    let Some(py) = python() else {
        eprintln!("skipping: no python3 on PATH");
        return;
    };
    let dir = scratch("cli-vocabulary-robust-fusion");
    let out = Command::new(py)
        .arg(repo().join("scripts/robust_fusion.py"))
        .arg(env!("CARGO_BIN_EXE_fil"))
        .arg(dir.join("no-such-run"))
        .output()
        .expect("running scripts/robust_fusion.py");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "succeeded on a missing run:\n{err}");
    assert!(!err.contains("Traceback"), "a Python traceback:\n{err}");
    assert!(
        err.contains("fuse-label") && err.contains("no-such-run"),
        "no command line naming the input:\n{err}"
    );
    assert!(err.contains("error:"), "not fil's own error:\n{err}");
}
