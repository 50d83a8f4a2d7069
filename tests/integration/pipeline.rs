//! The pipeline runner on `pipelines/smoke.toml`: every declared output is made, and a second run is
//! served from the cache without running anything.
//!
//! Every command runs the real binary (`CARGO_BIN_EXE_fil`) in a scratch folder with relative paths, the
//! way a user runs it, at the smallest sizes that exercise every stage (32x64 images, short drives, one
//! epoch).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;

use crate::common::{fil, inspect, mkdir, ok, read, scratch, Scratch};
use serde_json::Value;

/// Every path a pipeline's stages declare in `outs` (params and matrix values substituted), and the number
/// of stage instances (a matrix stage counts once per combination).
fn declared_outs(pipeline: &str) -> (Vec<String>, usize) {
    let spec: toml::Table = toml::from_str(pipeline).expect("smoke.toml parses");
    let params: BTreeMap<String, String> = spec["params"]
        .as_table()
        .expect("params")
        .iter()
        .map(|(k, v)| {
            (
                k.clone(),
                v.as_str().map_or_else(|| v.to_string(), str::to_owned),
            )
        })
        .collect();
    let subst = |s: &str, vars: &BTreeMap<String, String>| {
        let mut s = s.to_owned();
        for (k, v) in vars {
            s = s.replace(&format!("${{{k}}}"), v);
        }
        assert!(!s.contains("${"), "unsubstituted variable in {s}");
        s
    };
    let mut outs = Vec::new();
    let mut instances = 0;
    for (name, stage) in spec["stages"].as_table().expect("stages") {
        // The matrix: every combination of its values.
        let mut combos = vec![params.clone()];
        if let Some(m) = stage.get("matrix").and_then(|m| m.as_table()) {
            for (k, vals) in m {
                // An array, or "${param}" naming an array param.
                let vals = match vals.as_str().and_then(|v| v.strip_prefix("${")) {
                    Some(p) => spec["params"][p.trim_end_matches('}')].as_array(),
                    None => vals.as_array(),
                }
                .unwrap_or_else(|| panic!("{name}: matrix {k}"));
                combos = combos
                    .iter()
                    .flat_map(|c| {
                        vals.iter().map(move |v| {
                            let mut c = c.clone();
                            c.insert(k.clone(), v.as_str().expect("matrix value").to_owned());
                            c
                        })
                    })
                    .collect();
            }
        }
        instances += combos.len();
        for vars in &combos {
            for o in stage["outs"]
                .as_array()
                .unwrap_or_else(|| panic!("{name}: outs"))
            {
                outs.push(subst(o.as_str().expect("out"), vars));
            }
        }
    }
    outs.sort();
    outs.dedup();
    (outs, instances)
}

/// A scratch folder `root` with a copy of `pipelines/NAME` in `root/pipelines`: (root, that
/// folder, the pipeline's text).
fn copy_pipeline(scratch_name: &str, name: &str) -> (Scratch, PathBuf, String) {
    let root = scratch(scratch_name);
    let pipelines = mkdir(&root, "pipelines");
    let source = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../pipelines")
        .join(name);
    let text = std::fs::read_to_string(&source)
        .unwrap_or_else(|e| panic!("reading {}: {e}", source.display()));
    std::fs::write(pipelines.join(name), &text).unwrap_or_else(|e| panic!("copy {name}: {e}"));
    (root, pipelines, text)
}

#[test]
fn smoke_pipeline_runs_then_is_cached() {
    let (root, pipelines, text) = copy_pipeline("e2e-smoke", "smoke.toml");
    let args = [
        "run",
        "pipelines/smoke.toml",
        "--set",
        "robot_s=15",
        "--set",
        "cloud_s=8",
        "--set",
        "new_s=10",
        "--set",
        "epochs=1",
        "--set",
        "guide_epochs=1",
        "--set",
        "new_epochs=1",
    ];
    let first = ok(&root, &args);
    let log = |o: &Output| {
        format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )
    };
    let first_log = log(&first);
    let (outs, stages) = declared_outs(&text);
    assert!(outs.len() >= 40, "only {} outputs declared", outs.len());
    let mut kinds: BTreeMap<String, usize> = BTreeMap::new();
    for out in &outs {
        let path = pipelines.join(out);
        assert!(
            path.exists(),
            "declared output {out} is missing:\n{first_log}"
        );
        let rel = format!("pipelines/{out}");
        let kind = if path.is_dir() {
            assert!(path.join("report.md").is_file(), "{out}: no report.md");
            "report".to_owned()
        } else if out.ends_with(".json") {
            serde_json::from_slice::<Value>(&read(&path)).unwrap_or_else(|e| panic!("{out}: {e}"));
            "json".to_owned()
        } else {
            inspect(&root, &rel)["kind"]
                .as_str()
                .unwrap_or("?")
                .to_owned()
        };
        *kinds.entry(kind).or_default() += 1;
    }
    for k in [
        "episode",
        "dataset",
        "model",
        "train-log",
        "fusion",
        "eval",
        "report",
        "json",
    ] {
        assert!(kinds.contains_key(k), "no {k} among the outputs: {kinds:?}");
    }
    let summary = |l: &str| l.lines().find(|x| x.contains(" ran, ")).map(str::to_owned);
    let s1 = summary(&first_log).unwrap_or_else(|| panic!("no summary line:\n{first_log}"));
    assert!(
        s1.contains(&format!(": {stages} ran, 0 up to date, 0 failed")),
        "want all {stages} stages run: {s1}"
    );

    let second = ok(&root, &args);
    let second_log = log(&second);
    let s2 = summary(&second_log).unwrap_or_else(|| panic!("no summary line:\n{second_log}"));
    assert!(
        s2.contains(": 0 ran,") && s2.contains(" 0 failed"),
        "second run reran stages: {s2}\n{second_log}"
    );
    assert!(
        !second_log.lines().any(|l| l.starts_with("running")),
        "second run ran something:\n{second_log}"
    );
}

/// `pipelines/online.toml`: three robots and a cloud service on one file:// exchange per update
/// frequency q, round by round. Every declared output is made; the exchange of q holds R/q
/// generations of each sensor's guide, each fusing the three robots' uploads of its round; the
/// report has every generation's scores and the traffic of each q; a second run is all cached.
#[test]
fn online_pipeline_runs_every_round_for_each_q() {
    let (root, pipelines, text) = copy_pipeline("e2e-online", "online.toml");
    let args = [
        "run",
        "pipelines/online.toml",
        "--set",
        "robot_s=10",
        "--set",
        "cloud_s=10",
        "--set",
        "epochs=1",
        "--set",
        "guide_epochs=1",
    ];
    let first = ok(&root, &args);
    let (outs, stages) = declared_outs(&text);
    for out in &outs {
        assert!(
            pipelines.join(out).exists(),
            "declared output {out} is missing"
        );
    }
    let runs = pipelines.join("../runs/online");
    let rounds = 4u64;
    for q in [1u64, 2] {
        let ex = fil_exchange::Exchange::open(
            runs.join(format!("online-q{q}/exchange"))
                .to_str()
                .expect("path"),
        )
        .expect("exchange");
        let snap = ex.snapshot().expect("snapshot");
        assert_eq!(
            snap.uploads.len() as u64,
            3 * rounds / q,
            "q = {q}: uploads"
        );
        assert!(snap.pending().is_empty(), "q = {q}: unacked uploads");
        for sensor in ["rgb", "depth", "semantic"] {
            let gens = ex.generations(sensor).expect("generations");
            assert_eq!(
                gens,
                (1..=rounds / q).collect::<Vec<_>>(),
                "q = {q}, {sensor}"
            );
            for n in gens {
                let g = ex.generation(sensor, n).expect("generation");
                assert_eq!(g.uploads.len(), 3, "q = {q}, {sensor}/{n}");
                assert!(g.uploads.iter().all(|u| u.upload.seq == n), "{sensor}/{n}");
            }
        }
    }
    let report = String::from_utf8_lossy(&read(&runs.join("report/report.md"))).into_owned();
    let section = report
        .split("## Online FIL: guides per generation")
        .nth(1)
        .expect("an online section")
        .split("\n## ")
        .next()
        .unwrap_or_default();
    let rows = |q: u64| {
        section
            .lines()
            .filter(|l| l.starts_with(&format!("| online-q{q}/cloud |")))
            .count() as u64
    };
    assert_eq!(
        (rows(1), rows(2)),
        (3 * rounds, 3 * rounds / 2),
        "{section}"
    );
    for q in [1, 2] {
        assert!(
            report.contains(&format!("| online-q{q} | robot |")),
            "no traffic row for q = {q}:\n{report}"
        );
    }
    let summary = |o: &Output| {
        String::from_utf8_lossy(&o.stderr)
            .lines()
            .find(|x| x.contains(" ran, "))
            .map(str::to_owned)
            .unwrap_or_default()
    };
    assert!(
        summary(&first).contains(&format!(": {stages} ran, 0 up to date, 0 failed")),
        "{}",
        summary(&first)
    );
    let second = ok(&root, &args);
    assert!(
        summary(&second).contains(": 0 ran,"),
        "{}",
        summary(&second)
    );
}

/// Whether `pid` runs (a zombie or a missing entry does not).
#[cfg(target_os = "linux")]
fn running(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => !matches!(
            stat.rsplit_once(") ").and_then(|(_, s)| s.chars().next()),
            Some('Z') | Some('X') | None
        ),
        Err(_) => false,
    }
}

/// A `fil run` killed with SIGKILL (no chance to stop anything itself) takes its running stage
/// with it, and what the stage started: on Linux the stage's death signal ends the stage, and the
/// runner's warden its process group. (Other systems get no such guarantee.)
#[cfg(target_os = "linux")]
#[test]
fn a_runner_killed_with_sigkill_takes_its_stages_with_it() {
    use std::process::{Command, Stdio};
    use std::time::{Duration, Instant};
    let d = scratch("pipeline-sigkill");
    std::fs::write(
        d.join("p.toml"),
        r#"[stages.slow]
cmd = ["sh", "-c", "sleep 30 & echo $! > child.pid; echo $$ > stage.pid; wait; echo done > out.txt"]
outs = ["out.txt"]
"#,
    )
    .expect("writing p.toml");
    let mut runner = Command::new(env!("CARGO_BIN_EXE_fil"))
        .args(["run", "p.toml"])
        .current_dir(&d)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn fil run");
    let pid = |f: &str| -> Option<u32> {
        std::fs::read_to_string(d.join(f))
            .ok()
            .and_then(|t| t.trim().parse().ok())
    };
    let t0 = Instant::now();
    while (pid("stage.pid").is_none() || pid("child.pid").is_none())
        && t0.elapsed() < Duration::from_secs(30)
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    let (Some(stage), Some(child)) = (pid("stage.pid"), pid("child.pid")) else {
        let _ = runner.kill();
        panic!("the stage never started");
    };
    assert!(running(stage) && running(child), "the stage ended early");
    runner.kill().expect("kill -9 of fil run");
    let _ = runner.wait();
    let t0 = Instant::now();
    while (running(stage) || running(child)) && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let (stage_alive, child_alive) = (running(stage), running(child));
    // Leave nothing behind, whatever the outcome.
    for (p, alive) in [(stage, stage_alive), (child, child_alive)] {
        if alive {
            let _ = Command::new("kill")
                .args(["-KILL", &p.to_string()])
                .status();
        }
    }
    assert!(
        !stage_alive,
        "the stage (pid {stage}) outlived the killed runner"
    );
    assert!(
        !child_alive,
        "the stage's child (pid {child}) outlived the killed runner"
    );
    assert!(!d.join("out.txt").exists(), "the stage finished");
}

/// Every pipeline file is what `pipelines/generate.py` writes (where python3 is here), and each
/// plans (`fil run --dry-run`; the budget ablation once the paper's guides are there). The fusion ablations share the quickstart's lock and the paper's:
/// each stage an ablation has in common with its base file has the same text in both, so it runs
/// once for both.
#[test]
fn pipeline_files_are_generated_and_plan() {
    use std::process::Command;
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../pipelines");
    let root = scratch("e2e-generated");
    let gen = mkdir(&root, "pipelines");
    let names = [
        "smoke.toml",
        "quickstart.toml",
        "paper-table1.toml",
        "paper-table2.toml",
        "online.toml",
        "ablation-fusion.toml",
        "ablation-fusion-paper.toml",
        "ablation-robots.toml",
        "ablation-budget.toml",
    ];
    std::fs::copy(src.join("generate.py"), gen.join("generate.py")).expect("copy generate.py");
    match Command::new("python3")
        .arg("generate.py")
        .current_dir(&gen)
        .output()
    {
        Ok(o) if o.status.success() => {
            for n in names {
                let (want, got) = (read(&src.join(n)), read(&gen.join(n)));
                assert!(
                    want == got,
                    "pipelines/{n} differs from what generate.py writes: rerun `python3 pipelines/generate.py`"
                );
            }
        }
        Ok(o) => panic!("generate.py failed: {}", String::from_utf8_lossy(&o.stderr)),
        Err(e) => eprintln!("generated pipelines not compared: no python3 ({e})"),
    }
    for n in names {
        std::fs::copy(src.join(n), gen.join(n)).expect("copy pipeline");
    }
    // The budget ablation takes the paper's guides: without them it names what is missing, with
    // them it plans.
    let out = fil(
        &root,
        &["run", "pipelines/ablation-budget.toml", "--dry-run"],
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("missing deps") && err.contains("guide_rgb_s0.safetensors"),
        "{err}"
    );
    let guides = mkdir(&root, "runs/paper/models");
    for s in ["rgb", "depth", "semantic"] {
        for ts in 0..3 {
            std::fs::write(guides.join(format!("guide_{s}_s{ts}.safetensors")), b"")
                .expect("write a guide");
        }
    }
    for n in names {
        let out = ok(&root, &["run", &format!("pipelines/{n}"), "--dry-run"]);
        let plan = String::from_utf8_lossy(&out.stdout);
        assert!(plan.contains("would run"), "{n}: {plan}");
    }
    // Stages of the same name in the ablation and the quickstart are the same text.
    let stages = |n: &str| -> BTreeMap<String, String> {
        let text = String::from_utf8_lossy(&read(&src.join(n))).into_owned();
        let mut out = BTreeMap::new();
        for block in text.split("\n[stages.").skip(1) {
            let (name, body) = block.split_once("]\n").expect("a stage header");
            // The stage's own lines (a comment heading the next section is not part of it).
            let own: Vec<&str> = body.lines().filter(|l| !l.starts_with('#')).collect();
            out.insert(name.to_string(), own.join("\n").trim_end().to_string());
        }
        out
    };
    for (base, ablation) in [
        ("quickstart.toml", "ablation-fusion.toml"),
        ("paper-table1.toml", "ablation-fusion-paper.toml"),
    ] {
        let (quick, ablation) = (stages(base), stages(ablation));
        let shared: Vec<&String> = ablation.keys().filter(|k| quick.contains_key(*k)).collect();
        assert!(shared.len() >= 20, "only {} shared stages", shared.len());
        for name in shared {
            assert_eq!(
                quick[name], ablation[name],
                "stage {name} differs between {base} and its ablation"
            );
        }
    }
}
