//! The README's shell snippets are tested (issue 38): every fenced shell block of `README.md`
//! (```` ```sh ````, ```` ```bash ````, ```` ```shell ````, ```` ```zsh ````, ```` ```console ````,
//! and a fence with no language at all) either runs here or carries a marked reason not to.
//!
//! **Running.** Each block runs in a scratch folder of its own, its command lines one after the
//! other (`bash -e -o pipefail -c LINE`; a line ending in `\` continues on the next; blank and `#`
//! lines are left out), with the built `fil` first on `PATH` (and in `FIL`, for the scripts) and
//! `TMPDIR` inside the block's folder (`fil cloud serve`'s default work folder goes there). A
//! command passes when it exits 0 within [`COMMAND_LIMIT`] and every file it names with
//! `-o`/`--output` exists afterwards. Where the output is stable it is checked too: in a
//! ```` ```console ```` block the lines after a `$ ` command line are its expected output (each
//! must appear, in order, inside a line of its stdout or stderr; `...` matches anything), and for
//! the other blocks [`EXPECT`] names what a command's output must contain.
//!
//! **Markers.** HTML comments on the lines directly before a fence (no blank line between), which
//! GitHub does not render:
//!
//! - `<!-- readme-test: skip (REASON) -->`: the block does not run; the test prints it with its
//!   reason. For what CI cannot run: the paper pipelines, GPU, hour-long fuzzing, torch, pip,
//!   cargo itself.
//! - ``<!-- readme-test: skip-line `PREFIX` (REASON) -->``: the block runs, but not its command
//!   lines that begin with PREFIX (printed with the reason too). A PREFIX that begins no line of
//!   the block fails the test, so a marker cannot outlive its line.
//! - `<!-- readme-test: needs (NAME NAME ...) -->`: the files the block's commands read, put in
//!   its folder before it runs. A NAME is one of [`PREPARED`] (a copy of an artifact of the
//!   shared test flow, `common::flow`: 32x64 images, 10-15 s drives, one epoch) or, failing that, a
//!   path of this repository (`pipelines/smoke.toml`, `scripts/...`), copied. A NAME the block
//!   never mentions, or that is neither, fails the test.
//!
//! **Nothing is skipped silently.** The test fails on a shell block that is neither runnable
//! here nor marked: one whose command fails (the message says which markers would apply), one
//! with a command that must not run in a test (`cargo`, `rustup`, `pip`, `sudo`, `apt-get`,
//! `curl`, `wget`; see [`NOT_HERE`]) without a skip marker, a marker not directly before a shell
//! fence, an unknown marker, a skip without a reason, an unterminated fence, a command line (run
//! or left out) in usage notation (`[--tolerance 1e-4]`, which fails when pasted), and an
//! [`EXPECT`] entry that matches no command of the README. So a README change that breaks a
//! snippet, or adds one that cannot run, fails the test. It prints every block it skipped, and
//! every line it left out, with the reason.

use std::fmt::Write as _;
use std::io::{Read, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::flow::flow;
use crate::common::scratch;

/// What a `needs` marker may name: the file (or folder) put in the block's folder, the artifact
/// of the shared flow (`common::flow`) it is a copy of, and what that is.
const PREPARED: &[(&str, &str, &str)] = &[
    (
        "frames.parquet",
        "robots/rgb.parquet",
        "labelled RGB frames of a 15 s town drive",
    ),
    (
        "rgb.parquet",
        "robots/rgb.parquet",
        "labelled RGB frames of a 15 s town drive",
    ),
    (
        "local.parquet",
        "new/rgb.parquet",
        "labelled RGB frames of a 10 s neighborhood drive",
    ),
    (
        "cloud.parquet",
        "cloud/scenes.parquet",
        "unlabeled three-sensor scenes of a 10 s countryside drive",
    ),
    (
        "t.parquet",
        "cloud/truth.parquet",
        "the cloud scenes' withheld labels",
    ),
    (
        "run.mcap",
        "robots/rgb.mcap",
        "the town drive's episode log",
    ),
    (
        "M.safetensors",
        "models/private_rgb.safetensors",
        "the RGB robot's private model",
    ),
    (
        "guide_rgb.safetensors",
        "models/guide_rgb.safetensors",
        "the RGB guide",
    ),
    (
        "results",
        "results",
        "evaluation result tables (Table 1 in town, Table 2)",
    ),
];

/// Output a command of a non-console block must print (stdout and stderr together): a command
/// line beginning with the first string must contain every one of the others. Each entry must
/// match a command that runs, or the test fails (an entry cannot outlive its snippet).
const EXPECT: &[(&str, &[&str])] = &[
    (
        "fil fuse-label",
        &["from 1 models by mean", "-> preds.parquet"],
    ),
    ("fil robot", &["robot rgb round 1: uploaded rgb#1"]),
    (
        "fil cloud serve",
        &[
            "1 accepted, 0 refused",
            "published generation 1 of the rgb guide",
        ],
    ),
    (
        "fil transfer --guide 'exchange+",
        &["guide rgb/1 (sha256", "-> transferred.safetensors"],
    ),
];

/// First words of commands that must not run in a test: such a line needs a skip marker.
const NOT_HERE: &[&str] = &[
    "cargo", "rustup", "pip", "pip3", "sudo", "apt", "apt-get", "curl", "wget",
];

/// The longest one README command may run.
const COMMAND_LIMIT: Duration = Duration::from_secs(300);

const SHELL_LANGS: &[&str] = &[
    "sh",
    "bash",
    "shell",
    "zsh",
    "console",
    "shell-session",
    "sh-session",
];

/// One fenced shell block and the markers before it.
#[derive(Debug, Default)]
struct Block {
    /// The fence's line in the README (1-based).
    line: usize,
    lang: String,
    /// The lines between the fences, with their README line numbers.
    body: Vec<(usize, String)>,
    skip: Option<String>,
    skip_lines: Vec<(String, String)>,
    needs: Vec<String>,
}

impl Block {
    fn title(&self) -> String {
        let mut first = self
            .commands()
            .first()
            .map(|c| words(&c.text).join(" "))
            .unwrap_or_default();
        if first.chars().count() > 72 {
            first = first.chars().take(70).collect::<String>() + " ...";
        }
        format!("README.md:{} ```{}``` ({})", self.line, self.lang, first)
    }

    /// The block's commands with their expected output (console blocks only).
    fn commands(&self) -> Vec<Cmd> {
        let console = self.lang == "console" || self.lang.ends_with("-session");
        let mut cmds: Vec<Cmd> = Vec::new();
        let mut open = false; // the previous line ended in `\`
        for (n, raw) in &self.body {
            let text = raw.trim_end();
            if open {
                let cmd = cmds.last_mut().expect("a command to continue");
                cmd.text.push(' ');
                cmd.text
                    .push_str(text.trim().trim_end_matches('\\').trim_end());
                open = text.ends_with('\\');
                continue;
            }
            let command = if console {
                text.strip_prefix("$ ")
            } else {
                Some(text)
            };
            match command {
                Some(c) if !c.trim().is_empty() && !c.trim_start().starts_with('#') => {
                    open = c.ends_with('\\');
                    cmds.push(Cmd {
                        line: *n,
                        text: c.trim().trim_end_matches('\\').trim_end().to_string(),
                        expect: Vec::new(),
                    });
                }
                Some(_) => {}
                None => {
                    if let Some(cmd) = cmds.last_mut() {
                        if !text.trim().is_empty() {
                            cmd.expect.push(text.trim().to_string());
                        }
                    }
                }
            }
        }
        cmds
    }
}

#[derive(Debug, Clone)]
struct Cmd {
    line: usize,
    text: String,
    expect: Vec<String>,
}

/// The README's shell blocks with their markers, or what is wrong with its markers and fences.
fn parse(readme: &str) -> Result<Vec<Block>, Vec<String>> {
    let mut blocks = Vec::new();
    let mut errors = Vec::new();
    let mut pending: Option<(usize, Block)> = None; // markers seen, the line of the first
    let mut lines = readme.lines().enumerate().map(|(i, l)| (i + 1, l));
    while let Some((n, line)) = lines.next() {
        let t = line.trim_start();
        if let Some(rest) = t.strip_prefix("<!--") {
            let Some(rest) = rest.trim_start().strip_prefix("readme-test:") else {
                continue;
            };
            let (_, block) = pending.get_or_insert_with(|| (n, Block::default()));
            match rest.trim().strip_suffix("-->") {
                Some(directive) => {
                    if let Err(e) = directive_into(directive.trim(), block) {
                        errors.push(format!("README.md:{n}: {e}: {line}"));
                    }
                }
                None => errors.push(format!(
                    "README.md:{n}: a marker must be one line ending in `-->`: {line}"
                )),
            }
            continue;
        }
        let fence = fence_of(t);
        let Some((marks, info)) = fence else {
            if let Some((first, _)) = pending.take() {
                errors.push(format!(
                    "README.md:{first}: readme-test marker not directly before a fence (line {n} \
                     comes between)"
                ));
            }
            continue;
        };
        let lang = info.split_whitespace().next().unwrap_or("").to_lowercase();
        let mut body = Vec::new();
        let mut closed = false;
        for (m, l) in lines.by_ref() {
            let lt = l.trim_start();
            if lt.starts_with(&marks)
                && lt
                    .trim_end()
                    .chars()
                    .all(|c| c == marks.chars().next().unwrap())
            {
                closed = true;
                break;
            }
            body.push((m, l.to_string()));
        }
        if !closed {
            errors.push(format!("README.md:{n}: fence never closed"));
        }
        let shell = lang.is_empty() || SHELL_LANGS.contains(&lang.as_str());
        let mut block = match pending.take() {
            Some((first, _)) if !shell => {
                errors.push(format!(
                    "README.md:{first}: readme-test marker before a ```{lang} fence, which is no \
                     shell block"
                ));
                continue;
            }
            Some((_, b)) => b,
            None if !shell => continue,
            None => Block::default(),
        };
        block.line = n;
        block.lang = if lang.is_empty() {
            "(none)".into()
        } else {
            lang
        };
        block.body = body;
        if block.skip.is_some() && (!block.skip_lines.is_empty() || !block.needs.is_empty()) {
            errors.push(format!(
                "{}: skipped whole, so skip-line and needs markers make no sense",
                block.title()
            ));
        }
        blocks.push(block);
    }
    if let Some((first, _)) = pending {
        errors.push(format!(
            "README.md:{first}: readme-test marker at the end, before no fence"
        ));
    }
    if errors.is_empty() {
        Ok(blocks)
    } else {
        Err(errors)
    }
}

/// A fence opening: its marks (``` or ~~~, three or more) and its info string.
fn fence_of(t: &str) -> Option<(String, &str)> {
    for c in ['`', '~'] {
        let n = t.chars().take_while(|&x| x == c).count();
        if n >= 3 {
            return Some((c.to_string().repeat(n), t[n..].trim()));
        }
    }
    None
}

/// The text between the first `(` and the last `)`, trimmed, not empty.
fn parenthesised<'a>(s: &'a str, what: &str) -> Result<&'a str, String> {
    let (Some(a), Some(b)) = (s.find('('), s.rfind(')')) else {
        return Err(format!("{what} wants its text in parentheses"));
    };
    if b < a {
        return Err(format!("{what} wants its text in parentheses"));
    }
    let inner = s[a + 1..b].trim();
    if inner.is_empty() {
        return Err(format!("{what} wants a non-empty text in parentheses"));
    }
    if !s[b + 1..].trim().is_empty() {
        return Err(format!("text after {what}'s closing parenthesis"));
    }
    Ok(inner)
}

fn directive_into(d: &str, block: &mut Block) -> Result<(), String> {
    if let Some(rest) = d.strip_prefix("skip-line") {
        let rest = rest.trim_start();
        let prefix = rest
            .strip_prefix('`')
            .and_then(|r| r.split_once('`'))
            .filter(|(p, _)| !p.trim().is_empty());
        let Some((prefix, after)) = prefix else {
            return Err("skip-line wants the line's beginning in backticks".into());
        };
        if !after.trim_start().starts_with('(') {
            return Err("skip-line wants `PREFIX` (REASON)".into());
        }
        let reason = parenthesised(after, "skip-line")?;
        block
            .skip_lines
            .push((prefix.to_string(), reason.to_string()));
    } else if let Some(rest) = d.strip_prefix("skip") {
        if !rest.trim_start().starts_with('(') {
            return Err("skip wants (REASON)".into());
        }
        let reason = parenthesised(rest, "skip")?;
        if block.skip.replace(reason.to_string()).is_some() {
            return Err("two skip markers on one block".into());
        }
    } else if let Some(rest) = d.strip_prefix("needs") {
        if !rest.trim_start().starts_with('(') {
            return Err("needs wants (NAME ...)".into());
        }
        let names = parenthesised(rest, "needs")?;
        block.needs.extend(
            names
                .split([' ', ','])
                .filter(|s| !s.is_empty())
                .map(String::from),
        );
    } else {
        return Err("unknown readme-test marker (skip, skip-line, needs)".into());
    }
    Ok(())
}

/// What a block will do: skipped whole, or its commands to run, the ones it leaves out, and the
/// files to put in its folder (name, source).
#[derive(Debug)]
enum Plan {
    Skip(String),
    Run {
        run: Vec<Cmd>,
        left_out: Vec<(Cmd, String)>,
        needs: Vec<(String, PathBuf)>,
    },
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A block's plan, or what is wrong with its markers (flow: the shared flow's folder, called only
/// if a prepared file is needed).
fn plan(block: &Block, flow: &dyn Fn() -> PathBuf) -> Result<Plan, Vec<String>> {
    if let Some(reason) = &block.skip {
        return Ok(Plan::Skip(reason.clone()));
    }
    let mut errors = Vec::new();
    let title = block.title();
    let mut run = Vec::new();
    let mut left_out = Vec::new();
    let mut used = vec![false; block.skip_lines.len()];
    for cmd in block.commands() {
        // Usage notation is no command: pasted, `[--tolerance 1e-4]` is an error.
        if let Some(w) = words(&cmd.text).iter().find(|w| w.starts_with("[-")) {
            errors.push(format!(
                "{title}: line {} (`{}`) has an optional argument in usage notation, `{w}`: a \
                 snippet is pasted as it stands, so write the option or leave it out",
                cmd.line, cmd.text
            ));
        }
        match block
            .skip_lines
            .iter()
            .position(|(p, _)| cmd.text.starts_with(p.as_str()))
        {
            Some(i) => {
                used[i] = true;
                left_out.push((cmd, block.skip_lines[i].1.clone()));
            }
            None => {
                let words: Vec<&str> = cmd
                    .text
                    .split(|c: char| c.is_whitespace() || c == ';' || c == '&' || c == '|')
                    .filter(|w| !w.is_empty())
                    .collect();
                let first = words.first().copied().unwrap_or("");
                let pip = cmd.text.contains("pip install");
                if NOT_HERE.contains(&first) || pip {
                    errors.push(format!(
                        "{title}: line {} (`{}`) must not run in a test: mark it \
                         `<!-- readme-test: skip-line `{}` (REASON) -->`, or the block \
                         `<!-- readme-test: skip (REASON) -->`",
                        cmd.line, cmd.text, first
                    ));
                }
                run.push(cmd);
            }
        }
    }
    for ((prefix, _), used) in block.skip_lines.iter().zip(used) {
        if !used {
            errors.push(format!(
                "{title}: skip-line `{prefix}` begins no command line of the block"
            ));
        }
    }
    let text: String = block
        .body
        .iter()
        .map(|(_, l)| l.as_str())
        .collect::<Vec<_>>()
        .join("\n");
    let mut needs = Vec::new();
    for name in &block.needs {
        if !text.contains(name.as_str()) {
            errors.push(format!(
                "{title}: needs `{name}`, which the block never mentions"
            ));
            continue;
        }
        if let Some((_, source, _)) = PREPARED.iter().find(|(n, _, _)| n == name) {
            needs.push((name.clone(), flow().join(source)));
        } else if !name.starts_with('/') && !name.contains("..") && repo_root().join(name).exists()
        {
            needs.push((name.clone(), repo_root().join(name)));
        } else {
            errors.push(format!(
                "{title}: needs `{name}`, which is neither a prepared file ({}) nor a path of \
                 the repository",
                PREPARED.iter().map(|p| p.0).collect::<Vec<_>>().join(", ")
            ));
        }
    }
    if errors.is_empty() {
        Ok(Plan::Run {
            run,
            left_out,
            needs,
        })
    } else {
        Err(errors)
    }
}

/// Copies a file or folder.
fn copy(from: &Path, to: &Path) {
    if let Some(parent) = to.parent() {
        std::fs::create_dir_all(parent)
            .unwrap_or_else(|e| panic!("mkdir {}: {e}", parent.display()));
    }
    if from.is_dir() {
        std::fs::create_dir_all(to).unwrap_or_else(|e| panic!("mkdir {}: {e}", to.display()));
        for entry in std::fs::read_dir(from).unwrap_or_else(|e| panic!("{}: {e}", from.display())) {
            let entry = entry.expect("dir entry");
            copy(&entry.path(), &to.join(entry.file_name()));
        }
    } else {
        std::fs::copy(from, to)
            .unwrap_or_else(|e| panic!("copying {} to {}: {e}", from.display(), to.display()));
    }
}

/// Words of a shell command line, quotes removed, up to a `#` comment; good enough to find the
/// files a command names with `-o`/`--output`.
fn words(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut in_word = false;
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        match c {
            '\'' => {
                in_word = true;
                for q in chars.by_ref() {
                    if q == '\'' {
                        break;
                    }
                    cur.push(q);
                }
            }
            '"' => {
                in_word = true;
                while let Some(q) = chars.next() {
                    match q {
                        '"' => break,
                        '\\' => cur.extend(chars.next()),
                        _ => cur.push(q),
                    }
                }
            }
            '#' if !in_word => break,
            c if c.is_whitespace() => {
                if in_word {
                    out.push(std::mem::take(&mut cur));
                    in_word = false;
                }
            }
            c => {
                in_word = true;
                cur.push(c);
            }
        }
    }
    if in_word {
        out.push(cur);
    }
    out
}

/// The files a command line names as its outputs.
fn outputs(line: &str) -> Vec<String> {
    let w = words(line);
    let mut outs = Vec::new();
    for (i, word) in w.iter().enumerate() {
        if word == "-o" || word == "--output" {
            outs.extend(w.get(i + 1).cloned());
        } else if let Some(v) = word.strip_prefix("--output=") {
            outs.push(v.to_string());
        }
    }
    outs
}

/// Runs `bash -e -o pipefail -c LINE` in `dir` with `fil` first on PATH; kills its process group
/// after [`COMMAND_LIMIT`]. Returns (success, exit description, stdout + stderr).
fn sh(dir: &Path, line: &str) -> (bool, String, String) {
    let bin = PathBuf::from(env!("CARGO_BIN_EXE_fil"));
    let bin_dir = bin.parent().expect("fil's folder");
    let path = std::env::var_os("PATH").unwrap_or_default();
    let mut paths = vec![bin_dir.to_path_buf()];
    paths.extend(std::env::split_paths(&path));
    // Temporary files (`fil cloud serve`'s default work folder) stay in the block's folder.
    let tmp = dir.join(".tmp");
    std::fs::create_dir_all(&tmp).unwrap_or_else(|e| panic!("mkdir {}: {e}", tmp.display()));
    let mut child = Command::new("bash")
        .args(["-e", "-o", "pipefail", "-c", line])
        .current_dir(dir)
        .env("PATH", std::env::join_paths(paths).expect("PATH"))
        .env("FIL", &bin)
        .env("TMPDIR", &tmp)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .process_group(0)
        .spawn()
        .unwrap_or_else(|e| panic!("cannot spawn bash: {e}"));
    let drain = |r: Option<Box<dyn Read + Send>>| {
        std::thread::spawn(move || {
            let mut buf = Vec::new();
            if let Some(mut r) = r {
                r.read_to_end(&mut buf)
                    .expect("reading the command's output");
            }
            buf
        })
    };
    let stdout = drain(child.stdout.take().map(|r| Box::new(r) as _));
    let stderr = drain(child.stderr.take().map(|r| Box::new(r) as _));
    let deadline = Instant::now() + COMMAND_LIMIT;
    let status = loop {
        if let Some(status) = child.try_wait().expect("waiting for bash") {
            break Some(status);
        }
        if Instant::now() > deadline {
            // SAFETY: kill(2) on the process group this test made for the command.
            unsafe { libc::kill(-(child.id() as i32), libc::SIGKILL) };
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut text = String::from_utf8_lossy(&stdout.join().expect("stdout reader")).into_owned();
    text.push_str(&String::from_utf8_lossy(
        &stderr.join().expect("stderr reader"),
    ));
    match status {
        Some(s) => (s.success(), s.to_string(), text),
        None => (
            false,
            format!("still running after {COMMAND_LIMIT:?}, killed"),
            text,
        ),
    }
}

/// `expect` lines, in order, each inside some line of `output` (`...` matches anything).
fn missing_expected(output: &str, expect: &[String]) -> Option<String> {
    let mut lines = output.lines();
    for e in expect.iter().filter(|e| e.as_str() != "...") {
        if !lines.any(|l| l.contains(e.as_str())) {
            return Some(e.clone());
        }
    }
    None
}

/// Runs a planned block in a scratch folder; returns its failures.
fn run_block(
    block: &Block,
    index: usize,
    run: &[Cmd],
    needs: &[(String, PathBuf)],
    expect_used: &mut [bool],
) -> Vec<String> {
    let title = block.title();
    let dir = scratch(&format!("readme-block-{index}"));
    for (name, source) in needs {
        copy(source, &dir.join(name));
    }
    let mut failures = Vec::new();
    for cmd in run {
        let started = Instant::now();
        let (ok, status, output) = sh(&dir, &cmd.text);
        let took = started.elapsed().as_secs_f64();
        let _ = writeln!(
            std::io::stderr(),
            "  ran README.md:{} in {took:.1} s: {}",
            cmd.line,
            cmd.text
        );
        if !ok {
            failures.push(format!(
                "{title}: README.md:{} `{}` failed ({status}) in {}:\n{output}\n(a snippet that \
                 cannot run here wants a marker before its fence: \
                 `<!-- readme-test: skip (REASON) -->`, ``<!-- readme-test: skip-line `PREFIX` \
                 (REASON) -->``, or `<!-- readme-test: needs (FILE ...) -->` for the files it \
                 reads: {})",
                cmd.line,
                cmd.text,
                dir.display(),
                PREPARED.iter().map(|p| p.0).collect::<Vec<_>>().join(", ")
            ));
            // The block's later lines build on this one.
            break;
        }
        for out in outputs(&cmd.text) {
            if !dir.join(&out).exists() {
                failures.push(format!(
                    "{title}: README.md:{} `{}` exited 0 but wrote no `{out}`:\n{output}",
                    cmd.line, cmd.text
                ));
            }
        }
        if let Some(e) = missing_expected(&output, &cmd.expect) {
            failures.push(format!(
                "{title}: README.md:{} `{}`: its output lacks the README's line {e:?}:\n{output}",
                cmd.line, cmd.text
            ));
        }
        for (i, (prefix, needles)) in EXPECT.iter().enumerate() {
            if !cmd.text.starts_with(prefix) {
                continue;
            }
            expect_used[i] = true;
            for n in needles.iter() {
                if !output.contains(n) {
                    failures.push(format!(
                        "{title}: README.md:{} `{}`: its output lacks {n:?}:\n{output}",
                        cmd.line, cmd.text
                    ));
                }
            }
        }
    }
    failures
}

#[test]
fn every_readme_shell_block_runs_or_is_marked_skipped() {
    let started = Instant::now();
    let path = repo_root().join("README.md");
    let readme = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let blocks =
        parse(&readme).unwrap_or_else(|e| panic!("README.md's markers:\n{}", e.join("\n")));
    assert!(!blocks.is_empty(), "README.md has no shell block");
    let flow_dir = || flow().to_path_buf();
    let mut plans = Vec::new();
    let mut errors = Vec::new();
    for block in &blocks {
        match plan(block, &flow_dir) {
            Ok(p) => plans.push(p),
            Err(e) => errors.extend(e),
        }
    }
    assert!(
        errors.is_empty(),
        "README.md's shell blocks:\n{}",
        errors.join("\n")
    );

    let mut report = String::from("README shell blocks:\n");
    let mut failures = Vec::new();
    let mut expect_used = vec![false; EXPECT.len()];
    for (i, (block, plan)) in blocks.iter().zip(&plans).enumerate() {
        match plan {
            Plan::Skip(reason) => {
                let _ = writeln!(report, "  skipped {}: {reason}", block.title());
            }
            Plan::Run {
                run,
                left_out,
                needs,
            } => {
                let _ = writeln!(
                    report,
                    "  ran {}: {} command(s){}",
                    block.title(),
                    run.len(),
                    if needs.is_empty() {
                        String::new()
                    } else {
                        format!(
                            ", on {}",
                            needs
                                .iter()
                                .map(|n| n.0.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        )
                    }
                );
                for (cmd, reason) in left_out {
                    let _ = writeln!(
                        report,
                        "    skipped its line README.md:{} `{}`: {reason}",
                        cmd.line, cmd.text
                    );
                }
                failures.extend(run_block(block, i, run, needs, &mut expect_used));
            }
        }
    }
    for ((prefix, _), used) in EXPECT.iter().zip(&expect_used) {
        if !used {
            failures.push(format!(
                "EXPECT names `{prefix}`, which begins no README command that ran: update the test"
            ));
        }
    }
    let _ = writeln!(report, "  ({:.1} s)", started.elapsed().as_secs_f64());
    // Straight to stderr, past the test harness's capture: the skipped blocks are always shown.
    let _ = std::io::stderr().write_all(report.as_bytes());
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

/// The parser and planner on small READMEs: what they accept and what they refuse.
#[cfg(test)]
mod markers {
    use super::*;

    fn planned(md: &str) -> Result<Vec<Plan>, Vec<String>> {
        let no_flow = || -> PathBuf { panic!("this README needs no prepared file") };
        let blocks = parse(md)?;
        let mut plans = Vec::new();
        let mut errors = Vec::new();
        for b in &blocks {
            match plan(b, &no_flow) {
                Ok(p) => plans.push(p),
                Err(e) => errors.extend(e),
            }
        }
        if errors.is_empty() {
            Ok(plans)
        } else {
            Err(errors)
        }
    }

    fn refused(md: &str, needle: &str) {
        match planned(md) {
            Ok(p) => panic!("accepted {md:?}: {p:?}"),
            Err(e) => assert!(
                e.iter().any(|e| e.contains(needle)),
                "{md:?}: no error mentions {needle:?}: {e:?}"
            ),
        }
    }

    #[test]
    fn blocks_and_their_markers() {
        let md =
            "text\n\n```sh\nfil inspect a \\\n  --json  # c\n# comment\n\nfil report r -o x\n```\n\
                  ```toml\nnot = 'shell'\n```\n\
                  <!-- readme-test: skip (needs a GPU) -->\n```bash\nfil bench train\n```\n\
                  <!-- readme-test: skip-line `python3` (needs torch) -->\n```console\n\
                  $ python3 x.py\n$ fil --version\nfil 0.1\n```\n~~~\nls\n~~~\n";
        let plans = planned(md).expect("a good README");
        assert_eq!(plans.len(), 4, "{plans:?}");
        let Plan::Run { run, .. } = &plans[0] else {
            panic!("{plans:?}")
        };
        let texts: Vec<&str> = run.iter().map(|c| c.text.as_str()).collect();
        assert_eq!(texts, ["fil inspect a --json  # c", "fil report r -o x"]);
        assert_eq!(run[0].line, 4);
        assert!(matches!(&plans[1], Plan::Skip(r) if r == "needs a GPU"));
        let Plan::Run { run, left_out, .. } = &plans[2] else {
            panic!("{plans:?}")
        };
        assert_eq!(run.len(), 1);
        assert_eq!(run[0].expect, ["fil 0.1"]);
        assert_eq!(left_out.len(), 1);
        assert_eq!(left_out[0].1, "needs torch");
        assert!(matches!(&plans[3], Plan::Run { run, .. } if run[0].text == "ls"));
    }

    #[test]
    fn bad_markers_and_unrunnable_lines_fail() {
        refused(
            "<!-- readme-test: skip () -->\n```sh\nx\n```\n",
            "non-empty",
        );
        refused("<!-- readme-test: skip -->\n```sh\nx\n```\n", "skip wants");
        refused(
            "<!-- readme-test: ignore (x) -->\n```sh\nx\n```\n",
            "unknown",
        );
        refused(
            "<!-- readme-test: skip (x) -->\n\n```sh\nx\n```\n",
            "not directly before",
        );
        refused(
            "<!-- readme-test: skip (x) -->\n```toml\nx\n```\n",
            "no shell block",
        );
        refused("```sh\nx\n", "never closed");
        refused("```sh\ncargo test\n```\n", "must not run in a test");
        refused(
            "```sh\npython3 -m venv v && v/bin/pip install torch\n```\n",
            "must not run",
        );
        refused(
            "<!-- readme-test: skip-line `fil run` (slow) -->\n```sh\nfil inspect x\n```\n",
            "begins no command line",
        );
        refused(
            "<!-- readme-test: needs (cloud.parquet) -->\n```sh\nfil inspect x\n```\n",
            "never mentions",
        );
        refused(
            "<!-- readme-test: needs (nowhere.bin) -->\n```sh\nfil inspect nowhere.bin\n```\n",
            "neither a prepared file",
        );
        refused("text\n<!-- readme-test: skip (x) -->\n", "before no fence");
        refused(
            "<!-- readme-test: skip-line `x` (torch) -->\n```sh\nx --a 1 [--b 2]\n```\n",
            "usage notation",
        );
    }

    /// Blocks run for real: a snippet whose command fails, whose output differs from the lines a
    /// console block shows, or that writes no `-o` file, fails; a right one passes.
    #[test]
    fn broken_snippets_fail_when_run() {
        let md = "```console\n$ fil --version\nfil 0.1\n```\n\
                  ```console\n$ fil --version\nfil 9.9\n```\n\
                  ```sh\nfil inspect nothing-here.parquet\nfil --version\n```\n\
                  ```sh\nfil --version -o made.txt\n```\n";
        let blocks = parse(md).expect("a good README");
        let no_flow = || -> PathBuf { panic!("no prepared file") };
        let mut failures = Vec::new();
        for (i, b) in blocks.iter().enumerate() {
            let Ok(Plan::Run { run, needs, .. }) = plan(b, &no_flow) else {
                panic!("block {i} does not run")
            };
            failures.push(run_block(
                b,
                900 + i,
                &run,
                &needs,
                &mut vec![false; EXPECT.len()],
            ));
        }
        assert!(failures[0].is_empty(), "{:?}", failures[0]);
        assert!(
            failures[1].len() == 1 && failures[1][0].contains("\"fil 9.9\""),
            "{failures:?}"
        );
        assert!(
            failures[2].len() == 1 && failures[2][0].contains("nothing-here.parquet"),
            "{failures:?}"
        );
        assert!(
            failures[3].len() == 1 && failures[3][0].contains("no `made.txt`"),
            "{failures:?}"
        );
    }

    #[test]
    fn words_outputs_and_expected_lines() {
        assert_eq!(
            words("fil transfer --guide 'exchange+ex/#rgb' -o \"a b\" # note"),
            [
                "fil",
                "transfer",
                "--guide",
                "exchange+ex/#rgb",
                "-o",
                "a b"
            ]
        );
        assert_eq!(
            outputs("fil x -o a.parquet --output=b c --output d"),
            ["a.parquet", "b", "d"]
        );
        let out = "one\ntwo three\nfour";
        assert_eq!(
            missing_expected(out, &["one".into(), "...".into(), "three".into()]),
            None
        );
        assert_eq!(
            missing_expected(out, &["three".into(), "one".into()]),
            Some("one".into())
        );
    }
}
