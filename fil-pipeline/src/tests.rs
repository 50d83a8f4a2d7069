//! End-to-end runner tests: small `sh` stages in temporary folders.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::exec::{self, Options, Outcome, Reason, Summary};
use crate::graph::Graph;
use crate::lock::Lock;
use crate::progress::Reporter;
use crate::spec::{self, Pipeline};
use crate::{run, select, Action, DagFormat, Executor, RunOptions};

struct Fixture {
    dir: tempfile::TempDir,
    path: PathBuf,
}

impl Fixture {
    fn new(pipeline: &str, files: &[(&str, &str)]) -> Fixture {
        let dir = tempfile::tempdir().unwrap();
        for (name, text) in files {
            let p = dir.path().join(name);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, text).unwrap();
        }
        let path = dir.path().join("p.toml");
        std::fs::write(&path, pipeline).unwrap();
        Fixture { dir, path }
    }

    fn file(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    fn read(&self, name: &str) -> String {
        std::fs::read_to_string(self.file(name)).unwrap()
    }

    fn write(&self, name: &str, text: &str) {
        std::fs::write(self.file(name), text).unwrap();
    }

    fn load(&self, sets: &[&str]) -> (Pipeline, Graph) {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let p = spec::load(&self.path, &sets, None, Path::new("fil")).unwrap();
        let g = Graph::build(&p).unwrap();
        (p, g)
    }

    /// Runs with `jobs` workers, forcing `force`; returns the summary and the event lines.
    fn run_with(&self, sets: &[&str], jobs: usize, force: Option<&str>) -> (Summary, Vec<String>) {
        let (p, g) = self.load(sets);
        let force = force.map(|f| select(&p, f).unwrap()).unwrap_or_default();
        let rep = Arc::new(Reporter::capturing());
        let summary = exec::execute(&p, &g, &Options { jobs, force }, &rep).unwrap();
        (summary, rep.lines())
    }

    fn run(&self, sets: &[&str]) -> Summary {
        self.run_with(sets, 1, None).0
    }

    fn args(&self) -> RunOptions {
        RunOptions {
            pipeline: self.path.clone(),
            fil: PathBuf::from("fil"),
            jobs: 1,
            force: None,
            set: Vec::new(),
            seed: None,
        }
    }

    fn names(&self) -> BTreeSet<String> {
        std::fs::read_dir(self.dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect()
    }
}

fn set(items: &[&str]) -> BTreeSet<String> {
    items.iter().map(|s| s.to_string()).collect()
}

/// A chain whose name order is not its data order: `z_src -> m_mid -> a_end`, plus an
/// independent `b_side`. Every stage appends its name to `runs.log`.
const CHAIN: &str = r#"
[params]
scale = 1
other = 1

[stages.z_src]
cmd = ["sh", "-c", "echo z_src >> runs.log; echo ${scale} | cat - input.txt > z.txt"]
deps = ["input.txt"]
outs = ["z.txt"]

[stages.m_mid]
cmd = ["sh", "-c", "echo m_mid >> runs.log; cat z.txt z.txt > m.txt"]
deps = ["z.txt"]
outs = ["m.txt"]

[stages.a_end]
cmd = ["sh", "-c", "echo a_end >> runs.log; wc -c < m.txt > a.txt"]
deps = ["m.txt"]
outs = ["a.txt"]

[stages.b_side]
cmd = ["sh", "-c", "echo b_side >> runs.log; echo side > b.txt"]
params = ["other"]
outs = ["b.txt"]
"#;

#[test]
fn stages_run_in_topological_order_longest_chain_first() {
    let fx = Fixture::new(CHAIN, &[("input.txt", "hello\n")]);
    let (_, g) = fx.load(&[]);
    // Stages sorted by name: a_end, b_side, m_mid, z_src.
    assert_eq!(g.height, [1, 1, 2, 3]);
    let s = fx.run(&[]);
    // b_side is ready first by name, but heads no chain: the three-stage chain goes first, and
    // b_side, of a_end's height, follows it by index.
    assert_eq!(s.started, ["z_src", "m_mid", "a_end", "b_side"]);
    assert_eq!(fx.read("runs.log"), "z_src\nm_mid\na_end\nb_side\n");
    assert_eq!(fx.read("m.txt"), "1\nhello\n1\nhello\n");
    assert_eq!(fx.read("a.txt").trim(), "16");
    assert_eq!(s.with(Outcome::Ran).len(), 4);
}

#[test]
fn second_run_does_nothing() {
    let fx = Fixture::new(CHAIN, &[("input.txt", "hello\n")]);
    fx.run(&[]);
    let lock = fx.read("p.lock");
    let cache = fx.read("p.hashes");
    let (s, lines) = fx.run_with(&[], 2, None);
    assert!(s.started.is_empty(), "{:?}", s.started);
    assert_eq!(s.with(Outcome::Skipped).len(), 4);
    assert!(lines.iter().all(|l| l.starts_with("skipped")), "{lines:?}");
    assert_eq!(fx.read("runs.log").lines().count(), 4);
    assert_eq!(fx.read("p.lock"), lock);
    assert_eq!(fx.read("p.hashes"), cache);
    // Touching a dep without changing it is not a change either.
    fx.write("input.txt", "hello\n");
    assert!(fx.run(&[]).started.is_empty());
}

#[test]
fn changing_a_param_reruns_its_readers_and_their_dependants() {
    let fx = Fixture::new(CHAIN, &[("input.txt", "hello\n")]);
    fx.run(&[]);
    // `scale` is read by z_src (interpolated); its change flows down to m_mid and a_end.
    let s = fx.run(&["scale=2"]);
    assert_eq!(s.started, ["z_src", "m_mid", "a_end"]);
    assert_eq!(s.outcomes["b_side"], Outcome::Skipped);
    // `other` is read by b_side only (declared in its `params`).
    let s = fx.run(&["scale=2", "other=5"]);
    assert_eq!(s.started, ["b_side"]);
    let lock = Lock::load(&fx.file("p.lock")).unwrap();
    assert_eq!(lock.stages["b_side"].params["other"], "5");
    assert_eq!(lock.stages["z_src"].params["scale"], "2");
}

#[test]
fn identical_outputs_stop_the_rerun_early() {
    // `after` reads a.txt, a byte count: a change of input.txt that keeps its size reruns the
    // chain down to a_end, whose unchanged a.txt stops it there.
    let text = format!(
        "{CHAIN}\n[stages.after]\ncmd = [\"sh\", \"-c\", \"echo after >> runs.log; cp a.txt after.txt\"]\n\
         deps = [\"a.txt\"]\nouts = [\"after.txt\"]\n"
    );
    let fx = Fixture::new(&text, &[("input.txt", "hello\n")]);
    fx.run(&[]);
    fx.write("input.txt", "howdy\n");
    let s = fx.run(&[]);
    assert_eq!(s.started, ["z_src", "m_mid", "a_end"]);
    assert_eq!(s.outcomes["after"], Outcome::Skipped);
    assert_eq!(fx.read("z.txt"), "1\nhowdy\n");

    // A stage whose command changes but whose out comes out the same stops it too.
    let fx = Fixture::new(
        r#"
        [params]
        tag = "a"
        [stages.first]
        cmd = ["sh", "-c", "echo same > one.txt", "${tag}"]
        outs = ["one.txt"]
        [stages.second]
        cmd = ["sh", "-c", "cp one.txt two.txt"]
        deps = ["one.txt"]
        outs = ["two.txt"]
        "#,
        &[],
    );
    fx.run(&[]);
    let s = fx.run(&["tag=b"]);
    assert_eq!(s.started, ["first"]);
    assert_eq!(s.outcomes["second"], Outcome::Skipped);
}

#[test]
fn matrix_stages_expand_and_feed_a_join() {
    let fx = Fixture::new(
        r#"
        [params]
        sensors = ["rgb", "depth"]

        [stages.gen]
        matrix = { sensor = "${sensors}", weather = ["clear", "rain"] }
        cmd = ["sh", "-c", "echo ${sensor}-${weather} > gen/${sensor}_${weather}.txt"]
        outs = ["gen/${sensor}_${weather}.txt"]

        [stages.join]
        cmd = ["sh", "-c", "cat gen/*.txt > all.txt"]
        deps = ["gen/rgb_clear.txt", "gen/rgb_rain.txt", "gen/depth_clear.txt", "gen/depth_rain.txt"]
        outs = ["all.txt"]
        "#,
        &[],
    );
    let (p, g) = fx.load(&[]);
    let names: Vec<&str> = p.stages.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "gen@sensor=depth,weather=clear",
            "gen@sensor=depth,weather=rain",
            "gen@sensor=rgb,weather=clear",
            "gen@sensor=rgb,weather=rain",
            "join"
        ]
    );
    assert_eq!(g.upstream[4], [0, 1, 2, 3]);
    let s = fx.run(&[]);
    assert_eq!(s.started.len(), 5);
    assert_eq!(
        fx.read("all.txt"),
        "depth-clear\ndepth-rain\nrgb-clear\nrgb-rain\n"
    );
    // Forcing by base name reruns every expansion; identical outs keep `join` skipped.
    let (s, _) = fx.run_with(&[], 2, Some("gen"));
    assert_eq!(s.started.len(), 4);
    assert_eq!(s.outcomes["join"], Outcome::Skipped);
    // One expansion only.
    let (s, _) = fx.run_with(&[], 1, Some("gen@sensor=rgb,weather=rain"));
    assert_eq!(s.started, ["gen@sensor=rgb,weather=rain"]);
}

#[test]
fn a_failing_stage_keeps_earlier_outputs_and_the_lock_intact() {
    let text = r#"
        [params]
        fail = 1

        [stages.good]
        cmd = ["sh", "-c", "echo good > good.txt"]
        outs = ["good.txt"]

        [stages.bad]
        cmd = ["sh", "-c", "echo line1 >&2; echo oops >&2; if [ ${fail} = 1 ]; then exit 3; fi; cp good.txt bad.txt"]
        deps = ["good.txt"]
        outs = ["bad.txt"]

        [stages.below]
        cmd = ["sh", "-c", "cp bad.txt below.txt"]
        deps = ["bad.txt"]
        outs = ["below.txt"]

        [stages.other]
        cmd = ["sh", "-c", "echo other > other.txt"]
        outs = ["other.txt"]
    "#;
    let fx = Fixture::new(text, &[]);
    let (s, lines) = fx.run_with(&[], 2, None);
    assert_eq!(s.outcomes["good"], Outcome::Ran);
    assert_eq!(s.outcomes["bad"], Outcome::Failed);
    assert_eq!(s.outcomes["below"], Outcome::Blocked);
    assert_eq!(s.outcomes["other"], Outcome::Ran);
    let failure = lines.iter().find(|l| l.starts_with("FAILED")).unwrap();
    assert!(failure.contains("FAILED   bad after"), "{failure}");
    assert!(failure.contains("exit status: 3"), "{failure}");
    assert!(failure.contains("command: sh -c 'echo line1"), "{failure}");
    assert!(failure.contains("| line1\n    | oops"), "{failure}");
    assert!(lines
        .iter()
        .any(|l| l == "blocked  below (upstream bad failed)"));

    assert_eq!(fx.read("good.txt"), "good\n");
    let lock = Lock::load(&fx.file("p.lock")).unwrap();
    let locked: Vec<&String> = lock.stages.keys().collect();
    assert_eq!(locked, ["good", "other"]);
    // Nothing half-written: only the declared files, the lock and the hash cache.
    assert_eq!(
        fx.names(),
        set(&["good.txt", "other.txt", "p.toml", "p.lock", "p.hashes"])
    );
    // The error reaches the command line as a non-zero exit.
    let mut args = fx.args();
    args.jobs = 2;
    let err = run(&args, Action::Run, &Executor::Local).unwrap_err();
    assert!(
        format!("{err:#}").contains("failed: bad; not run: below"),
        "{err:#}"
    );

    // After the fix, only the failed stage and its dependants run.
    let s = fx.run(&["fail=0"]);
    assert_eq!(s.started, ["bad", "below"]);
    assert_eq!(fx.read("below.txt"), "good\n");
}

#[test]
fn cycles_missing_deps_and_unknown_params_fail_before_anything_runs() {
    let cases = [
        (
            "[stages.a]\ncmd = [\"sh\", \"-c\", \"touch ran\"]\ndeps = [\"b.txt\"]\nouts = [\"a.txt\"]\n\
             [stages.b]\ncmd = [\"sh\", \"-c\", \"touch ran\"]\ndeps = [\"a.txt\"]\nouts = [\"b.txt\"]\n\
             [stages.c]\ncmd = [\"sh\", \"-c\", \"touch ran\"]\n",
            "dependency cycle: a -> b -> a",
        ),
        (
            "[stages.a]\ncmd = [\"sh\", \"-c\", \"touch ran\"]\ndeps = [\"nowhere.txt\"]\n\
             [stages.c]\ncmd = [\"sh\", \"-c\", \"touch ran\"]\n",
            "missing deps, neither existing files nor outs of any stage: `nowhere.txt` (stage `a`)",
        ),
        (
            "[stages.a]\ncmd = [\"sh\", \"-c\", \"touch ran ${typo}\"]\n",
            "unknown param `${typo}`",
        ),
        (
            "[stages.a]\ncmd = [\"sh\", \"-c\", \"touch ran\"]\nouts = [\"x\"]\n\
             [stages.b]\ncmd = [\"sh\", \"-c\", \"touch ran\"]\nouts = [\"x\"]\n",
            "out `x` is declared by both stage `a` and stage `b`",
        ),
    ];
    for (text, expected) in cases {
        let fx = Fixture::new(text, &[]);
        let err = run(&fx.args(), Action::Run, &Executor::Local).unwrap_err();
        assert!(format!("{err:#}").contains(expected), "{err:#}");
        assert_eq!(fx.names(), set(&["p.toml"]), "{expected}");
    }
}

#[test]
fn dry_run_and_status_run_nothing_and_say_why() {
    let fx = Fixture::new(CHAIN, &[("input.txt", "hello\n")]);
    let args = fx.args();
    for action in [Action::DryRun, Action::Status, Action::Dag(DagFormat::Dot)] {
        assert!(run(&args, action, &Executor::Local).unwrap().is_some());
    }
    assert_eq!(fx.names(), set(&["p.toml", "input.txt"]));

    let (p, g) = fx.load(&[]);
    let plan = exec::plan(&p, &g, &BTreeSet::new()).unwrap();
    let reasons: Vec<Option<Reason>> = plan.into_iter().map(|(_, r)| r).collect();
    assert_eq!(
        reasons,
        [
            Some(Reason::NeverRun),
            Some(Reason::NeverRun),
            Some(Reason::Upstream("z_src".into())),
            Some(Reason::Upstream("m_mid".into())),
        ]
    );

    fx.run(&[]);
    let (p, g) = fx.load(&["scale=3"]);
    let plan = exec::plan(&p, &g, &BTreeSet::new()).unwrap();
    let by_name: Vec<(&str, Option<Reason>)> = plan
        .into_iter()
        .map(|(i, r)| (p.stages[i].name.as_str(), r))
        .collect();
    assert_eq!(
        by_name,
        [
            ("b_side", None),
            (
                "z_src",
                Some(Reason::ParamChanged {
                    name: "scale".into(),
                    old: Some("1".into()),
                    new: Some("3".into())
                })
            ),
            ("m_mid", Some(Reason::Upstream("z_src".into()))),
            ("a_end", Some(Reason::Upstream("m_mid".into()))),
        ]
    );
    let text = crate::describe_plan(&p, &g, &BTreeSet::new(), false).unwrap();
    assert!(
        text.contains("stale       z_src: param scale changed: 1 -> 3"),
        "{text}"
    );
    assert!(text.ends_with("3 of 4 stages stale\n"), "{text}");
    // Nothing ran: the log still holds one run of each stage.
    assert_eq!(fx.read("runs.log").lines().count(), 4);
}

#[test]
fn missing_or_modified_outs_rerun_their_stage() {
    let fx = Fixture::new(CHAIN, &[("input.txt", "hello\n")]);
    fx.run(&[]);
    std::fs::remove_file(fx.file("b.txt")).unwrap();
    fx.write("m.txt", "tampered\n");
    let (p, g) = fx.load(&[]);
    let plan = exec::plan(&p, &g, &BTreeSet::new()).unwrap();
    assert_eq!(plan[0].1, Some(Reason::OutMissing("b.txt".into())));
    assert_eq!(plan[2].1, Some(Reason::OutModified("m.txt".into())));
    let s = fx.run(&[]);
    // m_mid (heading a longer chain) starts before b_side; it restores the same m.txt as before,
    // so a_end is cut off.
    assert_eq!(s.started, ["m_mid", "b_side"]);
    assert_eq!(fx.read("m.txt"), "1\nhello\n1\nhello\n");
}

#[test]
fn folder_outs_are_hashed_recursively() {
    let fx = Fixture::new(
        r#"
        [params]
        n = 1
        [stages.make]
        cmd = ["sh", "-c", "mkdir -p d/sub && echo ${n} > d/sub/x && echo y > d/y"]
        outs = ["d"]
        [stages.use]
        cmd = ["sh", "-c", "echo use >> runs.log; cat d/sub/x d/y > u.txt"]
        deps = ["d/sub/x"]
        outs = ["u.txt"]
        "#,
        &[],
    );
    fx.run(&[]);
    assert_eq!(fx.read("u.txt"), "1\ny\n");
    fx.write("d/y", "z\n");
    let s = fx.run(&[]);
    assert_eq!(
        s.started,
        ["make"],
        "a changed file inside a folder out is a modified out"
    );
    assert!(fx.run(&["n=2"]).started == ["make", "use"]);
}

#[test]
fn independent_stages_run_in_parallel() {
    // `a_wait` can only finish while `b_flag` runs beside it (it waits for b's flag file, giving
    // up after about 20 s); with -j 2 both must succeed.
    let fx = Fixture::new(
        r#"
        [stages.a_wait]
        cmd = ["sh", "-c", "i=0; while [ ! -f flag ]; do i=$((i+1)); [ $i -gt 400 ] && exit 1; sleep 0.05; done; cp flag a.txt"]
        outs = ["a.txt"]
        [stages.b_flag]
        cmd = ["sh", "-c", "echo up > flag.tmp && mv flag.tmp flag && echo b > b.txt"]
        outs = ["b.txt"]
        "#,
        &[],
    );
    let (s, lines) = fx.run_with(&[], 2, None);
    assert_eq!(s.with(Outcome::Ran).len(), 2, "{lines:?}");
}

#[test]
fn lock_files_are_deterministic() {
    let a = Fixture::new(CHAIN, &[("input.txt", "hello\n")]);
    let b = Fixture::new(CHAIN, &[("input.txt", "hello\n")]);
    a.run(&[]);
    b.run_with(&[], 3, None);
    assert_eq!(a.read("p.lock"), b.read("p.lock"));
    assert!(a.read("p.lock").contains("\"z.txt\": \""));
}

#[test]
fn force_patterns_select_stages() {
    let fx = Fixture::new(CHAIN, &[("input.txt", "hello\n")]);
    let (p, _) = fx.load(&[]);
    assert_eq!(select(&p, "*").unwrap().len(), 4);
    assert_eq!(select(&p, "*_s*").unwrap().len(), 2);
    assert!(select(&p, "nope").is_err());
    fx.run(&[]);
    let (s, _) = fx.run_with(&[], 1, Some("*"));
    assert_eq!(s.started.len(), 4);
}

#[test]
fn pipelines_sharing_a_lock_skip_each_others_shared_stages() {
    // Two pipelines with a common upstream stage and one stage of their own each.
    let common = r#"
lock = "shared.lock"

[params]
n = 2

[stages.base]
cmd = ["sh", "-c", "echo base >> runs.log; echo ${n} > base.txt"]
outs = ["base.txt"]
"#;
    let a = format!(
        "{common}\n[stages.only_a]\ncmd = [\"sh\", \"-c\", \"echo only_a >> runs.log; cat base.txt > a.txt\"]\ndeps = [\"base.txt\"]\nouts = [\"a.txt\"]\n"
    );
    let b = format!(
        "{common}\n[stages.only_b]\ncmd = [\"sh\", \"-c\", \"echo only_b >> runs.log; cat base.txt > b.txt\"]\ndeps = [\"base.txt\"]\nouts = [\"b.txt\"]\n"
    );
    let fx = Fixture::new(&a, &[("b.toml", &b)]);
    let s = fx.run(&[]);
    assert_eq!(s.started, ["base", "only_a"]);
    let names = fx.names();
    assert!(
        names.contains("shared.lock") && names.contains("shared.hashes"),
        "{names:?}"
    );
    assert!(!names.contains("p.lock"));
    // The second pipeline finds `base` up to date in the shared lock.
    let pb = spec::load(&fx.file("b.toml"), &[], None, Path::new("fil")).unwrap();
    let gb = Graph::build(&pb).unwrap();
    let rep = Arc::new(Reporter::capturing());
    let sb = exec::execute(
        &pb,
        &gb,
        &Options {
            jobs: 1,
            force: Default::default(),
        },
        &rep,
    )
    .unwrap();
    assert_eq!(sb.started, ["only_b"]);
    assert_eq!(fx.read("runs.log"), "base\nonly_a\nonly_b\n");
    // Both pipelines' entries are kept: a rerun of either does nothing.
    assert!(fx.run(&[]).started.is_empty());
    let lock = Lock::load(&fx.file("shared.lock")).unwrap();
    assert_eq!(lock.stages.len(), 3);
    // A lock key must name a .lock file.
    let bad = Fixture::new("lock = \"x.toml\"\n", &[]);
    let err = spec::load(&bad.path, &[], None, Path::new("fil")).unwrap_err();
    assert!(format!("{err:#}").contains("must be a relative path ending in .lock"));
}

#[test]
fn a_new_fil_binary_reruns_the_stages_that_run_it() {
    // The fixture's `${fil}` is the file `fil` in the pipeline folder.
    let text = r#"
[stages.uses_fil]
cmd = ["sh", "-c", "echo uses_fil >> runs.log; echo ${fil} > a.txt"]
outs = ["a.txt"]

[stages.plain]
cmd = ["sh", "-c", "echo plain >> runs.log; echo x > b.txt"]
outs = ["b.txt"]
"#;
    let fx = Fixture::new(text, &[("fil", "build 1")]);
    assert_eq!(fx.run(&[]).started, ["plain", "uses_fil"]);
    assert!(fx.run(&[]).started.is_empty());
    fx.write("fil", "build 2");
    let (p, g) = fx.load(&[]);
    let plan = exec::plan(&p, &g, &BTreeSet::new()).unwrap();
    let reasons: Vec<(String, Option<Reason>)> = plan
        .into_iter()
        .map(|(i, r)| (p.stages[i].name.clone(), r))
        .collect();
    assert_eq!(
        reasons,
        [
            ("plain".to_string(), None),
            ("uses_fil".to_string(), Some(Reason::ToolChanged))
        ]
    );
    assert_eq!(fx.run(&[]).started, ["uses_fil"]);
    assert_eq!(fx.read("runs.log"), "plain\nuses_fil\nuses_fil\n");
}
