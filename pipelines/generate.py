"""Writes the FIL experiment pipelines under pipelines/ (one generator keeps the five files consistent).

Run from anywhere: python3 pipelines/generate.py
"""
import os

os.chdir(os.path.dirname(os.path.abspath(__file__)))

ROBOTS = [("rgb", "town", 1), ("semantic", "suburb", 2), ("depth", "industrial", 3)]
SENSORS = ["rgb", "depth", "semantic"]

def q(items):
    return "[" + ", ".join(f'"{i}"' for i in items) + "]"

def pipeline(name, title, params, table1=True, table2=True, lock=None):
    o = []
    o.append(f"# {title}")
    o.append(f"# Run from the repository root: fil run pipelines/{name}.toml   (outputs under {params['out'][3:]}/)")
    o.append("# Stages run in this file's folder; every path is relative to it. Change a param with --set k=v.")
    o.append("")
    if lock:
        o.append(f"# Shares its lock with the other paper-*.toml: the stages they have in common run once.")
        o.append(f'lock = "{lock}"')
        o.append("")
    o.append("[params]")
    for k, v in params.items():
        if isinstance(v, list):
            o.append(f"{k} = {q(v)}")
        else:
            o.append(f"{k} = {v!r}".replace("'", '"') if isinstance(v, str) else f"{k} = {v}")
    o.append("")
    tr = '"--epochs", "${epochs}", "--batch-size", "${batch}", "--lr", "${lr}", "--l2", "${l2}", "--balance", "${balance}", "--seed", "${seed}"'
    noise = '"--noise", "${noise}", "--noise-duration", "${noise_duration}", "--noise-peak", "${noise_peak}"'
    o.append("# ---- Step 1: local robots, one sensor and one world style each (the paper's three companies) ----")
    o.append("# Each robot drives several worlds of its style (`<sensor>_worlds`): validation holds out whole worlds.")
    rounds = params.get("dagger_rounds", 0)
    if rounds:
        o.append(f"# DAgger: {rounds} round(s) of on-policy aggregation per robot (`fil record --policy --beta`): the robot drives")
        o.append("# its worlds with its latest model mixed with the expert (expert share `dagger_beta`), records the expert's labels")
        o.append("# for the states it visits, and retrains on everything it has. Nothing leaves the robot.")
    for sensor, style, s in ROBOTS:
        o.append(f"""
[stages.record_robot_{sensor}]
desc = "expert drives of the {sensor} robot in worlds of its own {style} style, perturbed for recoveries"
matrix = {{ w = "${{{sensor}_worlds}}" }}
cmd = ["${{fil}}", "record", "--style", "{style}", "--seed", "${{w}}", "--duration", "${{robot_s}}", {noise}, "-o", "${{out}}/robots/{sensor}-w${{w}}.mcap"]
outs = ["${{out}}/robots/{sensor}-w${{w}}.mcap"]""")
        logs = [f'"${{out}}/robots/{sensor}-w${{{sensor}_worlds}}.mcap"']
        for r in range(rounds + 1):
            final = r == rounds
            data = f"${{out}}/robots/{sensor}.parquet" if final else f"${{out}}/robots/{sensor}-r{r}.parquet"
            # The final round is trained once per training seed (`train_seeds`), each the start of its own
            # federated chain (upload, fusion, guides, Table 2's controllers); DAgger's rounds run once.
            model = f"${{out}}/models/private_{sensor}" + ("_s${ts}" if final else f"_r{r}")
            sfx = "" if final else f"_r{r}"
            mid = f"local_{sensor}" + ("_s${ts}" if final else sfx)
            matrix = 'matrix = { ts = "${train_seeds}" }\n' if final else ""
            seed = "${ts}" if final else "${seed}"
            o.append(f"""
[stages.render_robot_{sensor}{sfx}]
cmd = ["${{fil}}", "render", {", ".join(logs)}, "--sensors", "{sensor}", "--size", "${{size}}", "--weather", "${{weathers}}", "--every-kind", "${{robot_every_kind}}", "--seed", "${{seed}}", "-o", "{data}"]
deps = [{", ".join(logs)}]
outs = ["{data}"]

[stages.train_local_{sensor}{sfx}]
desc = "behavioural cloning on the robot's private data (formulas 1-2){', one model per training seed' if final else f', DAgger round {r}'}"
{matrix}cmd = ["${{fil}}", "train-local", "--data", "{data}", "--sensor", "{sensor}", {tr.replace('"${seed}"', f'"{seed}"')}, "--lr-schedule", "${{robot_lr_schedule}}", "--select", "${{robot_select}}", "--model-id", "{mid}", "-o", "{model}.safetensors"]
deps = ["{data}"]
outs = ["{model}.safetensors", "{model}.log.parquet"]""")
            if not final:
                n = r + 1
                o.append(f"""
[stages.record_dagger_{sensor}_r{n}]
desc = "DAgger round {n}: the {sensor} robot drives with its model mixed with the expert; the expert labels every state"
matrix = {{ w = "${{{sensor}_worlds}}" }}
cmd = ["${{fil}}", "record", "--style", "{style}", "--world-seed", "${{w}}", "--seed", "${{w}}0{n}", "--duration", "${{dagger_s}}", {noise}, "--policy", "{model}.safetensors", "--beta", "${{dagger_beta}}", "-o", "${{out}}/robots/{sensor}-dagger{n}-w${{w}}.mcap"]
deps = ["{model}.safetensors"]
outs = ["${{out}}/robots/{sensor}-dagger{n}-w${{w}}.mcap"]""")
                logs.append(f'"${{out}}/robots/{sensor}-dagger{n}-w${{{sensor}_worlds}}.mcap"')
        o.append(f"""
[stages.export_{sensor}]
desc = "parameters transmitting: only the model leaves the robot"
matrix = {{ ts = "${{train_seeds}}" }}
cmd = ["${{fil}}", "export-weights", "${{out}}/models/private_{sensor}_s${{ts}}.safetensors", "--data", "${{out}}/robots/{sensor}.parquet", "-o", "${{out}}/uploads/upload_{sensor}_s${{ts}}.safetensors"]
deps = ["${{out}}/models/private_{sensor}_s${{ts}}.safetensors", "${{out}}/robots/{sensor}.parquet"]
outs = ["${{out}}/uploads/upload_{sensor}_s${{ts}}.safetensors"]""")
    o.append("""
# ---- Step 3: the cloud's own multi-sensor, unlabeled scenes from many environments ----
[stages.record_cloud]
matrix = { style = ["town", "suburb", "industrial", "countryside", "downtown"], w = "${cloud_worlds}" }
cmd = ["${fil}", "record", "--style", "${style}", "--seed", "${w}", "--duration", "${cloud_s}", "--noise", "${noise}", "--noise-duration", "${noise_duration}", "--noise-peak", "${noise_peak}", "-o", "${out}/cloud/${style}-w${w}.mcap"]
outs = ["${out}/cloud/${style}-w${w}.mcap"]

[stages.render_cloud]
desc = "three sensors of the same scenes, in a mix of weathers; labels withheld (kept apart only to score the pseudo-labels)"
cmd = ["${fil}", "render", "${out}/cloud/town-w${cloud_worlds}.mcap", "${out}/cloud/suburb-w${cloud_worlds}.mcap", "${out}/cloud/industrial-w${cloud_worlds}.mcap", "${out}/cloud/countryside-w${cloud_worlds}.mcap", "${out}/cloud/downtown-w${cloud_worlds}.mcap", "--sensors", "rgb,depth,semantic", "--size", "${size}", "--weather", "${weathers}", "--seed", "${seed}", "--unlabeled", "--truth-out", "${out}/cloud/truth.parquet", "-o", "${out}/cloud/scenes.parquet"]
deps = ["${out}/cloud/town-w${cloud_worlds}.mcap", "${out}/cloud/suburb-w${cloud_worlds}.mcap", "${out}/cloud/industrial-w${cloud_worlds}.mcap", "${out}/cloud/countryside-w${cloud_worlds}.mcap", "${out}/cloud/downtown-w${cloud_worlds}.mcap"]
outs = ["${out}/cloud/scenes.parquet", "${out}/cloud/truth.parquet"]

[stages.fuse]
desc = "knowledge fusion: every upload of one training seed labels the scenes on its sensor; the label is the median (formulas 3-4)"
matrix = { ts = "${train_seeds}" }
cmd = ["${fil}", "fuse-label", "--data", "${out}/cloud/scenes.parquet", "--models", "${out}/uploads/upload_rgb_s${ts}.safetensors", "${out}/uploads/upload_semantic_s${ts}.safetensors", "${out}/uploads/upload_depth_s${ts}.safetensors", "--method", "median", "--truth", "${out}/cloud/truth.parquet", "--seed", "${seed}", "-o", "${out}/cloud/fused_s${ts}.parquet"]
deps = ["${out}/cloud/scenes.parquet", "${out}/cloud/truth.parquet", "${out}/uploads/upload_rgb_s${ts}.safetensors", "${out}/uploads/upload_semantic_s${ts}.safetensors", "${out}/uploads/upload_depth_s${ts}.safetensors"]
outs = ["${out}/cloud/fused_s${ts}.parquet", "${out}/cloud/fused_s${ts}.quality.json"]

[stages.train_guide]
desc = "one guide policy per sensor and training seed on that seed's fused labels, L2-regularised (formula 5)"
matrix = { sensor = ["rgb", "depth", "semantic"], ts = "${train_seeds}" }
cmd = ["${fil}", "train-guide", "--data", "${out}/cloud/scenes.parquet", "--labels", "${out}/cloud/fused_s${ts}.parquet", "--sensor", "${sensor}", "--epochs", "${guide_epochs}", "--batch-size", "${batch}", "--lr", "${lr}", "--l2", "${l2}", "--balance", "${balance}", "--seed", "${ts}", "--lr-schedule", "${guide_lr_schedule}", "--select", "${guide_select}", "--model-id", "cloud_${sensor}_s${ts}", "-o", "${out}/models/guide_${sensor}_s${ts}.safetensors"]
deps = ["${out}/cloud/scenes.parquet", "${out}/cloud/fused_s${ts}.parquet"]
outs = ["${out}/models/guide_${sensor}_s${ts}.safetensors", "${out}/models/guide_${sensor}_s${ts}.log.parquet"]
""")
    if table1:
        o.append("""# ---- Table 1: local vs cloud controllers, closed loop on held-out seeds of every training style ----
[stages.eval_table1]
matrix = { style = ["town", "suburb", "industrial", "countryside", "downtown"] }
cmd = ["${fil}", "evaluate", "--model", "${out}/models/private_rgb_s${train_seeds}.safetensors", "${out}/models/private_depth_s${train_seeds}.safetensors", "${out}/models/private_semantic_s${train_seeds}.safetensors", "${out}/models/guide_rgb_s${train_seeds}.safetensors", "${out}/models/guide_depth_s${train_seeds}.safetensors", "${out}/models/guide_semantic_s${train_seeds}.safetensors", "--style", "${style}", "--seed", "${table1_seeds}", "--laps", "${laps}", "--weather", "clear", "-o", "${out}/results/table1-${style}.parquet"]
deps = ["${out}/models/private_rgb_s${train_seeds}.safetensors", "${out}/models/private_depth_s${train_seeds}.safetensors", "${out}/models/private_semantic_s${train_seeds}.safetensors", "${out}/models/guide_rgb_s${train_seeds}.safetensors", "${out}/models/guide_depth_s${train_seeds}.safetensors", "${out}/models/guide_semantic_s${train_seeds}.safetensors"]
outs = ["${out}/results/table1-${style}.parquet"]

[stages.eval_train_worlds_rgb]
desc = "memorisation check: the private rgb controllers (every training seed) on the worlds they were trained in"
cmd = ["${fil}", "evaluate", "--model", "${out}/models/private_rgb_s${train_seeds}.safetensors", "--style", "town", "--seed", "${rgb_worlds}", "--laps", "${laps}", "--weather", "clear", "-o", "${out}/results/train-worlds-rgb.parquet"]
deps = ["${out}/models/private_rgb_s${train_seeds}.safetensors"]
outs = ["${out}/results/train-worlds-rgb.parquet"]

[stages.eval_train_worlds_semantic]
desc = "memorisation check: the private semantic controllers (every training seed) on the worlds they were trained in"
cmd = ["${fil}", "evaluate", "--model", "${out}/models/private_semantic_s${train_seeds}.safetensors", "--style", "suburb", "--seed", "${semantic_worlds}", "--laps", "${laps}", "--weather", "clear", "-o", "${out}/results/train-worlds-semantic.parquet"]
deps = ["${out}/models/private_semantic_s${train_seeds}.safetensors"]
outs = ["${out}/results/train-worlds-semantic.parquet"]

[stages.eval_train_worlds_depth]
desc = "memorisation check: the private depth controllers (every training seed) on the worlds they were trained in"
cmd = ["${fil}", "evaluate", "--model", "${out}/models/private_depth_s${train_seeds}.safetensors", "--style", "industrial", "--seed", "${depth_worlds}", "--laps", "${laps}", "--weather", "clear", "-o", "${out}/results/train-worlds-depth.parquet"]
deps = ["${out}/models/private_depth_s${train_seeds}.safetensors"]
outs = ["${out}/results/train-worlds-depth.parquet"]
""")
    if table2:
        o.append("""# ---- Table 2 / Fig. 11: new robots in the held-out neighborhood style, small local data, clear weather ----
[stages.record_new]
matrix = { w = "${new_worlds}" }
cmd = ["${fil}", "record", "--style", "neighborhood", "--seed", "${w}", "--duration", "${new_s}", "--noise", "${noise}", "--noise-duration", "${noise_duration}", "--noise-peak", "${noise_peak}", "-o", "${out}/new/drive-w${w}.mcap"]
outs = ["${out}/new/drive-w${w}.mcap"]

[stages.render_new]
matrix = { sensor = ["rgb", "depth", "semantic"] }
cmd = ["${fil}", "render", "${out}/new/drive-w${new_worlds}.mcap", "--sensors", "${sensor}", "--size", "${size}", "--weather", "${weathers}", "--seed", "${seed}", "-o", "${out}/new/${sensor}.parquet"]
deps = ["${out}/new/drive-w${new_worlds}.mcap"]
outs = ["${out}/new/${sensor}.parquet"]

[stages.transfer]
desc = "layer transfer: the guide's conv layers frozen, the FC layers trained on the local data"
matrix = { sensor = ["rgb", "depth", "semantic"], ts = "${train_seeds}" }
cmd = ["${fil}", "transfer", "--guide", "${out}/models/guide_${sensor}_s${ts}.safetensors", "--data", "${out}/new/${sensor}.parquet", "--freeze", "conv", "--epochs", "${new_epochs}", "--batch-size", "${batch}", "--lr", "${lr}", "--l2", "${l2}", "--balance", "${balance}", "--seed", "${ts}", "--model-id", "transferred_${sensor}_s${ts}", "-o", "${out}/models/transferred_${sensor}_s${ts}.safetensors"]
deps = ["${out}/models/guide_${sensor}_s${ts}.safetensors", "${out}/new/${sensor}.parquet"]
outs = ["${out}/models/transferred_${sensor}_s${ts}.safetensors", "${out}/models/transferred_${sensor}_s${ts}.log.parquet"]

[stages.standard]
desc = "baseline: the same architecture, data and budget, trained from scratch"
matrix = { sensor = ["rgb", "depth", "semantic"], ts = "${train_seeds}" }
cmd = ["${fil}", "transfer", "--from-scratch", "--guide", "${out}/models/guide_${sensor}_s${ts}.safetensors", "--data", "${out}/new/${sensor}.parquet", "--epochs", "${new_epochs}", "--batch-size", "${batch}", "--lr", "${lr}", "--l2", "${l2}", "--balance", "${balance}", "--seed", "${ts}", "--model-id", "standard_${sensor}_s${ts}", "-o", "${out}/models/standard_${sensor}_s${ts}.safetensors"]
deps = ["${out}/models/guide_${sensor}_s${ts}.safetensors", "${out}/new/${sensor}.parquet"]
outs = ["${out}/models/standard_${sensor}_s${ts}.safetensors", "${out}/models/standard_${sensor}_s${ts}.log.parquet"]

[stages.eval_table2]
desc = "closed loop in the held-out style, five weathers, every training seed of every controller"
cmd = ["${fil}", "evaluate", "--model", "${out}/models/standard_rgb_s${train_seeds}.safetensors", "${out}/models/transferred_rgb_s${train_seeds}.safetensors", "${out}/models/standard_depth_s${train_seeds}.safetensors", "${out}/models/transferred_depth_s${train_seeds}.safetensors", "${out}/models/standard_semantic_s${train_seeds}.safetensors", "${out}/models/transferred_semantic_s${train_seeds}.safetensors", "--style", "neighborhood", "--seed", "${table2_seeds}", "--laps", "${laps}", "--weather", "clear,rain,snow,fog,dust", "-o", "${out}/results/table2.parquet"]
deps = ["${out}/models/standard_rgb_s${train_seeds}.safetensors", "${out}/models/transferred_rgb_s${train_seeds}.safetensors", "${out}/models/standard_depth_s${train_seeds}.safetensors", "${out}/models/transferred_depth_s${train_seeds}.safetensors", "${out}/models/standard_semantic_s${train_seeds}.safetensors", "${out}/models/transferred_semantic_s${train_seeds}.safetensors"]
outs = ["${out}/results/table2.parquet"]
""")
    deps = ['"${out}/cloud/fused_s${train_seeds}.quality.json"']
    if table1:
        deps += [f'"${{out}}/results/table1-{s}.parquet"' for s in ["town", "suburb", "industrial", "countryside", "downtown"]]
        deps += [f'"${{out}}/results/train-worlds-{s}.parquet"' for s, _, _ in ROBOTS]
    if table2:
        deps += ['"${out}/results/table2.parquet"'] + [f'"${{out}}/models/{r}_{s}_s${{train_seeds}}.log.parquet"' for r in ["standard", "transferred"] for s in SENSORS]
    # Pipelines sharing an output folder and a lock each write their own report.
    # (report_table1, report_table2; both fusion ablations: report_fusion.)
    tail = name.split('-')[1] if name.startswith("ablation-") else name.split('-')[-1]
    rname, rdir = ("report", "report") if not lock else (f"report_{tail}", f"report-{tail}")
    o.append(f"""# ---- The report: the paper's tables with counts and 95% intervals, Fig. 11 curves ----
[stages.{rname}]
cmd = ["${{fil}}", "report", {", ".join(deps)}, "-o", "${{out}}/{rdir}"]
deps = [{", ".join(deps)}]
outs = ["${{out}}/{rdir}"]
""")
    return "\n".join(o)

def worlds(first, n):
    """World seeds first, first + 1, ... as strings (a robot's worlds never overlap the evaluation seeds)."""
    return [str(first + i) for i in range(n)]

def seeds(first, n):
    return ",".join(str(first + i) for i in range(n))

def params(out, n_robot_worlds=3, n_cloud_worlds=2, n_new_worlds=2, dagger_rounds=0, n_train_seeds=3,
           robot_first=(1, 21, 41), **kw):
    base = dict(seed=0, size="32x64", robot_s=60, cloud_s=30, new_s=20, noise=0.25, noise_duration="2.5,4",
                noise_peak="0.3,0.5", weathers="clear,rain,snow,fog,dust", balance="kind-steer", epochs=8,
                guide_epochs=6, new_epochs=8, batch=32, lr=0.001, l2=0.0001, laps=1, table1_seeds="100",
                table2_seeds="100", robot_every_kind="", robot_lr_schedule="constant", robot_select="best-val",
                guide_lr_schedule="constant", guide_select="best-val", out=out)
    # Robot worlds: rgb town 1.., semantic suburb 21.., depth industrial 41.. (paper: 1001.., 2001.., 3001..);
    # cloud 61..; new robots 81..; evaluation 100..
    for (sensor, _, _), first in zip(ROBOTS, robot_first):
        base[f"{sensor}_worlds"] = worlds(first, n_robot_worlds)
    base["cloud_worlds"] = worlds(61, n_cloud_worlds)
    base["new_worlds"] = worlds(81, n_new_worlds)
    # Training seeds per controller: each seed trains its own chain (the private models, their uploads, the fusion,
    # the guides, Table 2's new controllers); both tables pool them and show their spread.
    base["train_seeds"] = [str(i) for i in range(n_train_seeds)]
    if dagger_rounds:
        # Not a `--set` param: the number of rounds shapes the stage graph (set it in this generator).
        base["dagger_rounds"] = dagger_rounds
        base["dagger_beta"] = 0.5
        base["dagger_s"] = 60
    base.update(kw)
    return base

# Paper scale: 66x200 (PilotNet's input).
# Robots: 36 worlds of their style each, one minute per world (about one lap: some 80 distinct obstacles per robot,
# where six long drives showed each of a dozen obstacles again and again, and the controllers learnt those), the
# common straight and turn frames thinned by two (`robot_every_kind`), every obstacle frame kept; a cosine learning
# rate, the last epoch kept (the loss on held-out worlds rises while closed-loop driving still improves). The guides
# are trained the same way: on tuning seeds 200-205 of every style (never used in the tables) the depth guide with a
# constant rate kept epoch 5 of 8 by validation loss and hit 26 of 81 obstacles; with the cosine rate and the last
# epoch, 12 of 81, none of them outside the countryside style (where two of the three private models, and so the
# median, steer wrongly).
PAPER_ROBOT_WORLDS = 36
# Cloud: nine worlds of each training style, 50 s each (about 110 distinct obstacles in 22,500 scenes; with three
# worlds a style, some 35, the guides learnt to steer but not to avoid).
PAPER_CLOUD_WORLDS = 9
PAPER_DAGGER_ROUNDS = 1
# Evaluation: nine held-out seeds of every style for Table 1 (per trained model about 110 obstacles, 240 turns and
# 240 straights; with the three training seeds pooled, about 330, 720 and 720 per controller), six of the held-out
# style in five weathers for Table 2 (with the three training seeds pooled, about 230 challenges per weather cell and
# controller).
PAPER = dict(size="66x200", robot_s=60, cloud_s=50, new_s=40, epochs=10, guide_epochs=8, new_epochs=10,
             dagger_s=30, table1_seeds=seeds(100, 9), table2_seeds=seeds(100, 6),
             robot_every_kind="straight=2,turn=2,none=2", robot_lr_schedule="cosine", robot_select="last",
             guide_lr_schedule="cosine", guide_select="last", robot_first=(1001, 2001, 3001))

FILES = {
    "smoke": ("Smoke pipeline (CI): the whole FIL flow at the smallest size that still exercises every stage.",
              params("../runs/smoke", n_robot_worlds=2, n_cloud_worlds=1, n_new_worlds=1, dagger_rounds=1, n_train_seeds=2, robot_s=15,
                     cloud_s=16, new_s=20, weathers="clear,rain", epochs=2, guide_epochs=2, new_epochs=2, batch=16,
                     dagger_s=8),
              True, True),
    "quickstart": ("Quickstart (the README's main job): both experiments of the paper, end to end, at a small scale.",
                   # Two training seeds: the pooled tables and their spread at two thirds of three chains' time.
                   params("../runs/quickstart", dagger_rounds=1, dagger_s=30, n_train_seeds=2), True, True),
    "paper-table1": ("The paper's first experiment (Table 1): three local robots, the cloud's fusion, local vs cloud controllers.",
                     params("../runs/paper", n_robot_worlds=PAPER_ROBOT_WORLDS, n_cloud_worlds=PAPER_CLOUD_WORLDS,
                            dagger_rounds=PAPER_DAGGER_ROUNDS, **PAPER), True, False, "paper.lock"),
    "paper-table2": ("The paper's second experiment (Table 2, Fig. 11): transferred vs standard controllers in five weathers.",
                     params("../runs/paper", n_robot_worlds=PAPER_ROBOT_WORLDS, n_cloud_worlds=PAPER_CLOUD_WORLDS,
                            dagger_rounds=PAPER_DAGGER_ROUNDS, **PAPER), False, True, "paper.lock"),
}

# Online FIL (Algorithm 1) on a file:// exchange: the rounds and the update frequencies q shape the stage graph.
ONLINE_ROUNDS = 4
ONLINE_QS = [1, 2]

def online():
    """pipelines/online.toml: three robots and a cloud service exchanging models through a file:// exchange, round by
    round, once per update frequency q; the cloud scores every generation against the withheld labels of its scenes."""
    ps = dict(seed=0, size="32x64", robot_s=15, cloud_s=30, noise=0.25, noise_duration="2.5,4", noise_peak="0.3,0.5",
              weathers="clear,rain", epochs=2, guide_epochs=2, batch=16, lr=0.001, l2=0.0001, out="../runs/online")
    tr = '"--epochs", "${epochs}", "--batch-size", "${batch}", "--lr", "${lr}", "--l2", "${l2}", "--seed", "${seed}"'
    gtr = '"--epochs", "${guide_epochs}", "--batch-size", "${batch}", "--lr", "${lr}", "--l2", "${l2}", "--seed", "${seed}"'
    noise = '"--noise", "${noise}", "--noise-duration", "${noise_duration}", "--noise-peak", "${noise_peak}"'
    o = ["# Online FIL (the paper's Algorithm 1): three robots and a cloud service exchanging models through object storage.",
         "# Run from the repository root: fil run pipelines/online.toml   (outputs under runs/online/)",
         "# Stages run in this file's folder; every path is relative to it. Change a param with --set k=v.",
         "",
         "# Generated by pipelines/generate.py: edit it there and rerun `python3 pipelines/generate.py`.",
         f"# {ONLINE_ROUNDS} rounds; one exchange (a folder, file://) per update frequency q in {ONLINE_QS}. In round t every robot",
         "# drives one more world of its style and trains on all it has (`fil robot --from-round t`); it uploads when",
         "# t % q == 0. The cloud then reviews and acks the uploads, fuses them (median), trains a guide per sensor, publishes",
         "# generation t/q and scores it against the withheld labels of its scenes (`--truth`, never used for training);",
         "# each robot transfers its sensor's new guide. The report shows every generation's quality and the traffic per q.",
         "# The exchanges are state: to rerun a changed pipeline, remove runs/online first.",
         "", "[params]"]
    for k, v in ps.items():
        o.append(f'{k} = "{v}"' if isinstance(v, str) else f"{k} = {v}")
    o.append(f"""
[stages.record_cloud]
desc = "the cloud's own drive: its scenes are unlabeled (the labels are kept apart, for scoring only)"
cmd = ["${{fil}}", "record", "--style", "countryside", "--seed", "61", "--duration", "${{cloud_s}}", "-o", "${{out}}/cloud/cloud.mcap"]
outs = ["${{out}}/cloud/cloud.mcap"]

[stages.render_cloud]
cmd = ["${{fil}}", "render", "${{out}}/cloud/cloud.mcap", "--sensors", "rgb,depth,semantic", "--size", "${{size}}", "--weather", "${{weathers}}", "--seed", "${{seed}}", "--unlabeled", "--truth-out", "${{out}}/cloud/truth.parquet", "-o", "${{out}}/cloud/cloud.parquet"]
deps = ["${{out}}/cloud/cloud.mcap"]
outs = ["${{out}}/cloud/cloud.parquet", "${{out}}/cloud/truth.parquet"]""")
    for sensor, style, k in ROBOTS:
        for t in range(1, ONLINE_ROUNDS + 1):
            o.append(f"""
[stages.record_{sensor}_w{t}]
desc = "round {t}: the {sensor} robot drives one more world of its {style} style"
cmd = ["${{fil}}", "record", "--style", "{style}", "--seed", "{k * 10 + t}", "--duration", "${{robot_s}}", {noise}, "-o", "${{out}}/robots/{sensor}-w{t}.mcap"]
outs = ["${{out}}/robots/{sensor}-w{t}.mcap"]""")
            logs = ", ".join(f'"${{out}}/robots/{sensor}-w{u}.mcap"' for u in range(1, t + 1))
            o.append(f"""
[stages.render_{sensor}_upto{t}]
cmd = ["${{fil}}", "render", {logs}, "--sensors", "{sensor}", "--size", "${{size}}", "--weather", "${{weathers}}", "--seed", "${{seed}}", "-o", "${{out}}/robots/{sensor}-upto{t}.parquet"]
deps = [{logs}]
outs = ["${{out}}/robots/{sensor}-upto{t}.parquet"]""")
    reports = []
    for qv in ONLINE_QS:
        run = f"${{out}}/online-q{qv}"
        ex = f"{run}/exchange"
        work = f"{run}/cloud"
        last_cloud = []
        for t in range(1, ONLINE_ROUNDS + 1):
            uploads = t % qv == 0
            robot_outs = []
            for sensor, _, _ in ROBOTS:
                outs = [f"{run}/{sensor}/private_r{t}.safetensors"] + ([f"{run}/{sensor}/upload_r{t}.safetensors"] if uploads else [])
                robot_outs += outs
                deps = [f"${{out}}/robots/{sensor}-upto{t}.parquet"] + last_cloud
                if t > 1:
                    deps.append(f"{run}/{sensor}/private_r{t - 1}.safetensors")
                o.append(f"""
[stages.robot_{sensor}_q{qv}_r{t}]
desc = "q = {qv}, round {t}: the {sensor} robot trains on everything it has{' and uploads' if uploads else ' (no upload: t % q != 0)'}"
cmd = ["${{fil}}", "robot", "--exchange", "{ex}", "--id", "{sensor}", "--sensor", "{sensor}", "--data", "${{out}}/robots/{sensor}-upto{t}.parquet", "--from-round", "{t}", "--rounds", "1", "--q", "{qv}", "--no-guide", {tr}, "-o", "{run}/{sensor}"]
deps = [{", ".join(f'"{d}"' for d in deps)}]
outs = [{", ".join(f'"{x}"' for x in outs)}]""")
            if not uploads:
                continue
            n = t // qv
            scores = [f"{work}/quality/{s}-g{n}.quality.json" for s in SENSORS]
            o.append(f"""
[stages.cloud_q{qv}_r{t}]
desc = "q = {qv}, round {t}: the cloud acks the uploads, fuses them, publishes generation {n} of each guide and scores it"
cmd = ["${{fil}}", "cloud", "serve", "--exchange", "{ex}", "--data", "${{out}}/cloud/cloud.parquet", "--truth", "${{out}}/cloud/truth.parquet", "--work", "{work}", "--once", "--min-uploads", "3", {gtr}]
deps = [{", ".join(f'"{d}"' for d in robot_outs + ["${out}/cloud/cloud.parquet", "${out}/cloud/truth.parquet"])}]
outs = [{", ".join(f'"{x}"' for x in scores)}]""")
            last_cloud = scores
            for sensor, _, _ in ROBOTS:
                out = f"{run}/{sensor}/transferred_g{n}_r{t}.safetensors"
                o.append(f"""
[stages.transfer_{sensor}_q{qv}_r{t}]
desc = "q = {qv}, round {t}: the {sensor} robot takes generation {n} of its guide (sha256 checked) and transfers it"
cmd = ["${{fil}}", "transfer", "--guide", "exchange+{ex}#{sensor}/{n}", "--data", "${{out}}/robots/{sensor}-upto{t}.parquet", {tr}, "--model-id", "{sensor}_q{qv}_g{n}", "-o", "{out}"]
deps = [{", ".join(f'"{d}"' for d in scores)}]
outs = ["{out}", "{run}/{sensor}/guide_{sensor}_g{n}.safetensors"]""")
                reports.append(out)
        reports += last_cloud
    o.append(f"""
[stages.report]
desc = "every generation's quality per q, the robots' training curves, the traffic per robot and generation"
cmd = ["${{fil}}", "report", {", ".join(f'"${{out}}/online-q{qv}"' for qv in ONLINE_QS)}, "-o", "${{out}}/report"]
deps = [{", ".join(f'"{d}"' for d in reports)}]
outs = ["${{out}}/report/report.md"]""")
    return "\n".join(o) + "\n"

# The fusion ablation (issue 29): the quickstart's robots, uploads and cloud scenes (one lock, so the stages they share
# run once), fused by every rule; per rule, a guide per sensor and training seed and Table 1 on the same held-out seeds.
# calibrated:30 labels 1 % of the quickstart's 3,000 cloud scenes, calibrated:300 10 %.
FUSION_RULES = [("domain", "domain-median"), ("abstain", "abstain"), ("crh", "crh:10"), ("calibrated30", "calibrated:30"),
                ("calibrated300", "calibrated:300"), ("stacked30", "stacked:30"), ("stacked300", "stacked:300"),
                ("stacked300drive8", "stacked:300 --clusters drive:8"), ("oracle", "oracle")]
STYLES = ["town", "suburb", "industrial", "countryside", "downtown"]

# At paper scale (pipelines/ablation-fusion-paper.toml, sharing paper.lock with paper-table1.toml): 22,500 cloud
# scenes, so calibrated:225 and stacked:225 label 1 %; every rule's controllers drive Table 1's nine held-out seeds
# of every style, so the median's rows are paper-table1.toml's own (results/table1-<style>.parquet).
# A rule may name fuse-label's --clusters after the method: "stacked:225 --clusters drive:8" weighs the teachers
# per cluster of the drives' image statistics (the cloud needs no style labels), not per style.
PAPER_FUSION_RULES = [("stacked225", "stacked:225"), ("stacked225drive8", "stacked:225 --clusters drive:8"),
                      ("crh", "crh:10"), ("calibrated225", "calibrated:225"),
                      ("domain", "domain-median"), ("abstain", "abstain"), ("oracle", "oracle")]

def ablation_fusion(paper=False):
    """pipelines/ablation-fusion.toml: quickstart.toml's pipeline plus, for each fusion rule beside the median, its
    fused labels, guides, Table 1 evaluation and report. paper=True: ablation-fusion-paper.toml, the same on
    paper-table1.toml's pipeline."""
    if paper:
        ps = params("../runs/paper", n_robot_worlds=PAPER_ROBOT_WORLDS, n_cloud_worlds=PAPER_CLOUD_WORLDS,
                    dagger_rounds=PAPER_DAGGER_ROUNDS, **PAPER)
        ps["ablation_seeds"] = ps["table1_seeds"]
        name, lock, rules = "ablation-fusion-paper", "paper.lock", PAPER_FUSION_RULES
        title = "Fusion ablation at paper scale (issue 29): Table 1 for each knowledge-fusion rule, paper-table1.toml's robots and cloud."
        shares = "paper-table1.toml"
    else:
        # Every rule's controllers, the median's included, drive the same three held-out seeds of every style.
        ps = params("../runs/quickstart", dagger_rounds=1, dagger_s=30, n_train_seeds=2, ablation_seeds="100,101,102")
        name, lock, rules = "ablation-fusion", "quickstart.lock", FUSION_RULES
        title = "Fusion ablation (issue 29): Table 1 for each knowledge-fusion rule, the quickstart's robots and cloud."
        shares = "quickstart.toml"
    text = pipeline(name, title, ps, table1=True, table2=False, lock=lock)
    # The shared stages must be byte-identical to the shared file's; the report of this file is report_fusion.
    text = text.replace("# Shares its lock with the other paper-*.toml: the stages they have in common run once.",
                        f"# Shares its lock with {shares}: the stages they have in common run once.")
    o = [text]
    ups = lambda: ", ".join(f'"${{out}}/uploads/upload_{s}_s${{ts}}.safetensors"' for s, _, _ in ROBOTS)
    locals_ = [f'"${{out}}/models/private_{s}_s${{train_seeds}}.safetensors"' for s in ["rgb", "depth", "semantic"]]
    # At paper scale the median's rows are Table 1's own (the same seeds): no stage of its own here.
    for slug, rule in ([] if paper else [("median", "median")]) + rules:
        guides = [f'"${{out}}/models/guide-{slug}_{s}_s${{train_seeds}}.safetensors"' for s in ["rgb", "depth", "semantic"]]
        if slug == "median":
            # The quickstart's own fusion and guides, on the ablation's seeds.
            guides = [f'"${{out}}/models/guide_{s}_s${{train_seeds}}.safetensors"' for s in ["rgb", "depth", "semantic"]]
            o.append(f"""
# ---- the paper's median: the quickstart's own fused labels and guides, on the ablation's seeds ----
[stages.eval_table1_median]
matrix = {{ style = {q(STYLES)} }}
cmd = ["${{fil}}", "evaluate", "--model", {", ".join(locals_ + guides)}, "--style", "${{style}}", "--seed", "${{ablation_seeds}}", "--laps", "${{laps}}", "--weather", "clear", "-o", "${{out}}/results/table1-median-${{style}}.parquet"]
deps = [{", ".join(locals_ + guides)}]
outs = ["${{out}}/results/table1-median-${{style}}.parquet"]

[stages.report_fusion_median]
desc = "Table 1 with the median's guides, on the ablation's seeds"
cmd = ["${{fil}}", "report", "${{out}}/cloud/fused_s${{train_seeds}}.quality.json", {", ".join(f'"${{out}}/results/table1-median-{st}.parquet"' for st in STYLES)}, "-o", "${{out}}/report-fusion-median"]
deps = ["${{out}}/cloud/fused_s${{train_seeds}}.quality.json", {", ".join(f'"${{out}}/results/table1-median-{st}.parquet"' for st in STYLES)}]
outs = ["${{out}}/report-fusion-median"]""")
            continue
        note = " (the withheld truth: the ceiling, not available to a real cloud)" if rule == "oracle" else ""
        method = '", "--clusters", "'.join(rule.split(" --clusters "))
        o.append(f"""
# ---- fusion rule {rule}{note} ----
[stages.fuse_{slug}]
desc = "knowledge fusion by {rule}: the same uploads and scenes as the median's"
matrix = {{ ts = "${{train_seeds}}" }}
cmd = ["${{fil}}", "fuse-label", "--data", "${{out}}/cloud/scenes.parquet", "--models", {ups()}, "--method", "{method}", "--truth", "${{out}}/cloud/truth.parquet", "--seed", "${{seed}}", "-o", "${{out}}/cloud/fused-{slug}_s${{ts}}.parquet"]
deps = ["${{out}}/cloud/scenes.parquet", "${{out}}/cloud/truth.parquet", {ups()}]
outs = ["${{out}}/cloud/fused-{slug}_s${{ts}}.parquet", "${{out}}/cloud/fused-{slug}_s${{ts}}.quality.json"]

[stages.train_guide_{slug}]
matrix = {{ sensor = ["rgb", "depth", "semantic"], ts = "${{train_seeds}}" }}
cmd = ["${{fil}}", "train-guide", "--data", "${{out}}/cloud/scenes.parquet", "--labels", "${{out}}/cloud/fused-{slug}_s${{ts}}.parquet", "--sensor", "${{sensor}}", "--epochs", "${{guide_epochs}}", "--batch-size", "${{batch}}", "--lr", "${{lr}}", "--l2", "${{l2}}", "--balance", "${{balance}}", "--seed", "${{ts}}", "--lr-schedule", "${{guide_lr_schedule}}", "--select", "${{guide_select}}", "--model-id", "cloud-{slug}_${{sensor}}_s${{ts}}", "-o", "${{out}}/models/guide-{slug}_${{sensor}}_s${{ts}}.safetensors"]
deps = ["${{out}}/cloud/scenes.parquet", "${{out}}/cloud/fused-{slug}_s${{ts}}.parquet"]
outs = ["${{out}}/models/guide-{slug}_${{sensor}}_s${{ts}}.safetensors", "${{out}}/models/guide-{slug}_${{sensor}}_s${{ts}}.log.parquet"]

[stages.eval_table1_{slug}]
matrix = {{ style = {q(STYLES)} }}
cmd = ["${{fil}}", "evaluate", "--model", {", ".join(locals_ + guides)}, "--style", "${{style}}", "--seed", "${{ablation_seeds}}", "--laps", "${{laps}}", "--weather", "clear", "-o", "${{out}}/results/table1-{slug}-${{style}}.parquet"]
deps = [{", ".join(locals_ + guides)}]
outs = ["${{out}}/results/table1-{slug}-${{style}}.parquet"]

[stages.report_fusion_{slug}]
desc = "Table 1 with the guides of {rule}"
cmd = ["${{fil}}", "report", "${{out}}/cloud/fused-{slug}_s${{train_seeds}}.quality.json", {", ".join(f'"${{out}}/results/table1-{slug}-{st}.parquet"' for st in STYLES)}, "-o", "${{out}}/report-fusion-{slug}"]
deps = ["${{out}}/cloud/fused-{slug}_s${{train_seeds}}.quality.json", {", ".join(f'"${{out}}/results/table1-{slug}-{st}.parquet"' for st in STYLES)}]
outs = ["${{out}}/report-fusion-{slug}"]""")
    return "\n".join(o) + "\n"

# The robots ablation (issue 29, the paper's scalability question): 3, 6, 12 and 24 robots, each sensor in 1, 2, 4
# and 8 robots; a sensor's j-th robot drives two worlds of the j-th style after its own (rgb from town, segmentation
# from suburb, depth from industrial), so more robots also cover more styles (countryside from the third robot of
# rgb and the second of depth on). The same robots nest: the 6 are the 3 and three more. Per size: the fused labels
# of each rule, and with one upload broken (rgb's first robot stuck at +1); guides of the median and of the rule
# the fusion ablation found best by label MAE (crh) and of stacked:30 (1 % of the scenes labelled, the paper-scale
# ablation's best), on the same held-out seeds of every style as every robot.
ROBOT_SIZES = [1, 2, 4, 8]
SCALE_RULES = [("median", "median"), ("crh", "crh:10"), ("calibrated30", "calibrated:30"), ("stacked30", "stacked:30"),
               ("stacked300", "stacked:300"), ("domain", "domain-median")]
SCALE_GUIDES = ["median", "crh", "stacked30"]

def ablation_robots():
    """pipelines/ablation-robots.toml (see ROBOT_SIZES)."""
    o = ["""# Robots ablation (issue 29): fused-label MAE and Table 1 against the number of robots (3, 6, 12, 24), at the
# quickstart's scale, one training seed. Run from the repository root: fil run pipelines/ablation-robots.toml -j 2
# Then: python3 scripts/fusion_ablation.py --robots runs/ablation-robots
# Generated by pipelines/generate.py: edit it there and rerun `python3 pipelines/generate.py`.

[params]
seed = 0
size = "32x64"
robot_s = 45
cloud_s = 30
noise = 0.25
noise_duration = "2.5,4"
noise_peak = "0.3,0.5"
weathers = "clear,rain,snow,fog,dust"
balance = "kind-steer"
epochs = 8
guide_epochs = 6
batch = 32
lr = 0.001
l2 = 0.0001
laps = 1
eval_seeds = "100,101"
out = "../runs/ablation-robots"
cloud_worlds = ["61", "62"]
"""]
    noise = '"--noise", "${noise}", "--noise-duration", "${noise_duration}", "--noise-peak", "${noise_peak}"'
    tr = '"--epochs", "${epochs}", "--batch-size", "${batch}", "--lr", "${lr}", "--l2", "${l2}", "--balance", "${balance}", "--seed", "${seed}"'
    start = {"rgb": 0, "semantic": 1, "depth": 2}
    robots = {}
    for si, sensor in enumerate(["rgb", "semantic", "depth"]):
        for j in range(max(ROBOT_SIZES)):
            style = STYLES[(start[sensor] + j) % len(STYLES)]
            w = [str(500 + 20 * si + 2 * j), str(501 + 20 * si + 2 * j)]
            rid = f"{sensor}{j}"
            robots[rid] = (sensor, style)
            o.append(f"""[stages.record_{rid}]
desc = "robot {rid}: the {sensor} robot number {j} drives two worlds of {style}"
matrix = {{ w = {q(w)} }}
cmd = ["${{fil}}", "record", "--style", "{style}", "--seed", "${{w}}", "--duration", "${{robot_s}}", {noise}, "-o", "${{out}}/robots/{rid}-w${{w}}.mcap"]
outs = ["${{out}}/robots/{rid}-w${{w}}.mcap"]

[stages.render_{rid}]
cmd = ["${{fil}}", "render", {", ".join(f'"${{out}}/robots/{rid}-w{x}.mcap"' for x in w)}, "--sensors", "{sensor}", "--size", "${{size}}", "--weather", "${{weathers}}", "--seed", "${{seed}}", "-o", "${{out}}/robots/{rid}.parquet"]
deps = [{", ".join(f'"${{out}}/robots/{rid}-w{x}.mcap"' for x in w)}]
outs = ["${{out}}/robots/{rid}.parquet"]

[stages.train_{rid}]
cmd = ["${{fil}}", "train-local", "--data", "${{out}}/robots/{rid}.parquet", "--sensor", "{sensor}", {tr}, "--model-id", "local-{rid}_{sensor}_s0", "-o", "${{out}}/models/private_{rid}.safetensors"]
deps = ["${{out}}/robots/{rid}.parquet"]
outs = ["${{out}}/models/private_{rid}.safetensors", "${{out}}/models/private_{rid}.log.parquet"]

[stages.export_{rid}]
cmd = ["${{fil}}", "export-weights", "${{out}}/models/private_{rid}.safetensors", "--data", "${{out}}/robots/{rid}.parquet", "-o", "${{out}}/uploads/{rid}.safetensors"]
deps = ["${{out}}/models/private_{rid}.safetensors", "${{out}}/robots/{rid}.parquet"]
outs = ["${{out}}/uploads/{rid}.safetensors"]
""")
    o.append(f"""[stages.record_cloud]
matrix = {{ style = {q(STYLES)}, w = "${{cloud_worlds}}" }}
cmd = ["${{fil}}", "record", "--style", "${{style}}", "--seed", "${{w}}", "--duration", "${{cloud_s}}", {noise}, "-o", "${{out}}/cloud/${{style}}-w${{w}}.mcap"]
outs = ["${{out}}/cloud/${{style}}-w${{w}}.mcap"]

[stages.render_cloud]
cmd = ["${{fil}}", "render", {", ".join(f'"${{out}}/cloud/{st}-w${{cloud_worlds}}.mcap"' for st in STYLES)}, "--sensors", "rgb,depth,semantic", "--size", "${{size}}", "--weather", "${{weathers}}", "--seed", "${{seed}}", "--unlabeled", "--truth-out", "${{out}}/cloud/truth.parquet", "-o", "${{out}}/cloud/scenes.parquet"]
deps = [{", ".join(f'"${{out}}/cloud/{st}-w${{cloud_worlds}}.mcap"' for st in STYLES)}]
outs = ["${{out}}/cloud/scenes.parquet", "${{out}}/cloud/truth.parquet"]
""")
    models = []
    for n in ROBOT_SIZES:
        ups = [f'"${{out}}/uploads/{s}{j}.safetensors"' for s in ["rgb", "semantic", "depth"] for j in range(n)]
        for slug, rule in SCALE_RULES:
            for broken in ([False, True] if slug in SCALE_GUIDES else [False]):
                tag = f"n{3 * n}-{slug}" + ("-broken" if broken else "")
                corrupt = ', "--corrupt", "local-rgb0_rgb_s0:constant"' if broken else ""
                o.append(f"""[stages.fuse_{tag.replace("-", "_")}]
cmd = ["${{fil}}", "fuse-label", "--data", "${{out}}/cloud/scenes.parquet", "--models", {", ".join(ups)}, "--method", "{rule}"{corrupt}, "--truth", "${{out}}/cloud/truth.parquet", "--seed", "${{seed}}", "-o", "${{out}}/cloud/fused-{tag}.parquet"]
deps = ["${{out}}/cloud/scenes.parquet", "${{out}}/cloud/truth.parquet", {", ".join(ups)}]
outs = ["${{out}}/cloud/fused-{tag}.parquet", "${{out}}/cloud/fused-{tag}.quality.json"]
""")
        for slug in SCALE_GUIDES:
            tag = f"n{3 * n}-{slug}"
            o.append(f"""[stages.train_guide_{tag.replace("-", "_")}]
matrix = {{ sensor = {q(["rgb", "depth", "semantic"])} }}
cmd = ["${{fil}}", "train-guide", "--data", "${{out}}/cloud/scenes.parquet", "--labels", "${{out}}/cloud/fused-{tag}.parquet", "--sensor", "${{sensor}}", "--epochs", "${{guide_epochs}}", "--batch-size", "${{batch}}", "--lr", "${{lr}}", "--l2", "${{l2}}", "--balance", "${{balance}}", "--seed", "${{seed}}", "--model-id", "cloud-{tag.replace("-", "")}_${{sensor}}_s0", "-o", "${{out}}/models/guide-{tag}_${{sensor}}.safetensors"]
deps = ["${{out}}/cloud/scenes.parquet", "${{out}}/cloud/fused-{tag}.parquet"]
outs = ["${{out}}/models/guide-{tag}_${{sensor}}.safetensors", "${{out}}/models/guide-{tag}_${{sensor}}.log.parquet"]
""")
            models += [f'"${{out}}/models/guide-{tag}_{s}.safetensors"' for s in ["rgb", "depth", "semantic"]]
    models += [f'"${{out}}/models/private_{rid}.safetensors"' for rid in robots]
    o.append(f"""[stages.eval]
desc = "every robot and every guide of every size on the same held-out seeds of every style"
matrix = {{ style = {q(STYLES)} }}
cmd = ["${{fil}}", "evaluate", "--model", {", ".join(models)}, "--style", "${{style}}", "--seed", "${{eval_seeds}}", "--laps", "${{laps}}", "--weather", "clear", "-o", "${{out}}/results/robots-${{style}}.parquet"]
deps = [{", ".join(models)}]
outs = ["${{out}}/results/robots-${{style}}.parquet"]""")
    return "\n".join(o) + "\n"

# Data-budget ablation (issue 36): the new robot's frames at several budgets, 400 frames (one 40-second drive) per
# neighborhood world, worlds 81, 82, ... in order (each budget holds the smaller ones' worlds; 800 frames are Table
# 2's two worlds). World seeds stay below the evaluation seeds (100..).
BUDGET_WORLDS = [1, 2, 4, 8, 16]
# Budgets up to this many worlds train three seeds (the paper's chains 0, 1, 2); larger ones train seed 0 only, to
# fit the hour on two cores.
BUDGET_SMALL = 4

def ablation_budget():
    """pipelines/ablation-budget.toml (see BUDGET_WORLDS)."""
    budgets = [400 * n for n in BUDGET_WORLDS]
    small = [b for n, b in zip(BUDGET_WORLDS, budgets) if n <= BUDGET_SMALL]
    o = [f"""# Data-budget ablation (issue 36): Table 2 at {", ".join(map(str, budgets))} frames of the new robot's data, standard
# (from scratch) against transferred (from the paper's guides) at every budget, the same epochs and settings.
# Run the paper pipelines first (this takes their guides, `guides`), then from the repository root:
#   fil run pipelines/ablation-budget.toml -j 2
# Budgets of up to {400 * BUDGET_SMALL} frames train the three seeds of the paper's chains (`small_budget_seeds`), larger ones seed 0
# (`large_budget_seeds`). The report (`fil report`) shows the failure rates against the budget, the paired tests at
# every budget, the data multiple and the training curves per budget.
# Generated by pipelines/generate.py: edit it there and rerun `python3 pipelines/generate.py`.

[params]
seed = 0
size = "66x200"
new_s = 40
noise = 0.25
noise_duration = "2.5,4"
noise_peak = "0.3,0.5"
weathers = "clear,rain,snow,fog,dust"
balance = "kind-steer"
new_epochs = 10
batch = 32
lr = 0.001
l2 = 0.0001
laps = 1
table2_seeds = "{seeds(100, 6)}"
guides = "../runs/paper/models"
out = "../runs/ablation-budget"
new_worlds = {q(worlds(81, max(BUDGET_WORLDS)))}
small_budget_seeds = ["0", "1", "2"]
large_budget_seeds = ["0"]

[stages.record_new]
desc = "the new robot's expert drives, one per neighborhood world"
matrix = {{ w = "${{new_worlds}}" }}
cmd = ["${{fil}}", "record", "--style", "neighborhood", "--seed", "${{w}}", "--duration", "${{new_s}}", "--noise", "${{noise}}", "--noise-duration", "${{noise_duration}}", "--noise-peak", "${{noise_peak}}", "-o", "${{out}}/new/drive-w${{w}}.mcap"]
outs = ["${{out}}/new/drive-w${{w}}.mcap"]
"""]
    tr = '"--epochs", "${new_epochs}", "--batch-size", "${batch}", "--lr", "${lr}", "--l2", "${l2}", "--balance", "${balance}", "--seed", "${ts}"'
    results = []
    logs = []
    for n, b in zip(BUDGET_WORLDS, budgets):
        drives = [f'"${{out}}/new/drive-w{w}.mcap"' for w in worlds(81, n)]
        ts = "${small_budget_seeds}" if n <= BUDGET_SMALL else "${large_budget_seeds}"
        data = f"${{out}}/new/b{b}-${{sensor}}.parquet"
        o.append(f"""[stages.render_b{b}]
desc = "{b} frames: the first {n} world(s)' drives, one sensor each, in the five weathers"
matrix = {{ sensor = {q(SENSORS)} }}
cmd = ["${{fil}}", "render", {", ".join(drives)}, "--sensors", "${{sensor}}", "--size", "${{size}}", "--weather", "${{weathers}}", "--seed", "${{seed}}", "-o", "{data}"]
deps = [{", ".join(drives)}]
outs = ["{data}"]
""")
        for role, extra in [("transferred", '"--freeze", "conv", '), ("standard", '"--from-scratch", ')]:
            model = f"${{out}}/models/{role}_${{sensor}}_b{b}_s${{ts}}"
            o.append(f"""[stages.{role}_b{b}]
matrix = {{ sensor = {q(SENSORS)}, ts = "{ts}" }}
cmd = ["${{fil}}", "transfer", {extra if role == "standard" else ""}"--guide", "${{guides}}/guide_${{sensor}}_s${{ts}}.safetensors", "--data", "{data}", {extra if role == "transferred" else ""}{tr}, "--model-id", "{role}_${{sensor}}_b{b}_s${{ts}}", "-o", "{model}.safetensors"]
deps = ["${{guides}}/guide_${{sensor}}_s${{ts}}.safetensors", "{data}"]
outs = ["{model}.safetensors", "{model}.log.parquet"]
""")
        models = [f'"${{out}}/models/{role}_{s}_b{b}_s{ts}.safetensors"' for s in SENSORS for role in ["standard", "transferred"]]
        o.append(f"""[stages.eval_b{b}]
desc = "Table 2's protocol at {b} frames: held-out neighborhood seeds, five weathers, every training seed"
cmd = ["${{fil}}", "evaluate", "--model", {", ".join(models)}, "--style", "neighborhood", "--seed", "${{table2_seeds}}", "--laps", "${{laps}}", "--weather", "clear,rain,snow,fog,dust", "-o", "${{out}}/results/budget-{b}.parquet"]
deps = [{", ".join(models)}]
outs = ["${{out}}/results/budget-{b}.parquet"]
""")
        results.append(f'"${{out}}/results/budget-{b}.parquet"')
        logs += [f'"${{out}}/models/{role}_{s}_b{b}_s{ts}.log.parquet"' for s in SENSORS for role in ["standard", "transferred"]]
    deps = results + logs
    o.append(f"""[stages.report]
cmd = ["${{fil}}", "report", {", ".join(deps)}, "-o", "${{out}}/report"]
deps = [{", ".join(deps)}]
outs = ["${{out}}/report"]""")
    return "\n".join(o) + "\n"

if __name__ == "__main__":
    for name, spec in FILES.items():
        title, ps, t1, t2 = spec[:4]
        lock = spec[4] if len(spec) > 4 else None
        text = pipeline(name, title, ps, table1=t1, table2=t2, lock=lock)
        text = text.replace("\n[params]", "\n# Generated by pipelines/generate.py: edit it there and rerun `python3 pipelines/generate.py`.\n\n[params]", 1)
        with open(f"{name}.toml", "w") as f:
            f.write(text)
    with open("online.toml", "w") as f:
        f.write(online())
    for name, paper in [("ablation-fusion", False), ("ablation-fusion-paper", True)]:
        with open(f"{name}.toml", "w") as f:
            f.write(ablation_fusion(paper).replace("\n[params]", "\n# Generated by pipelines/generate.py: edit it there and rerun `python3 pipelines/generate.py`.\n\n[params]", 1))
    with open("ablation-robots.toml", "w") as f:
        f.write(ablation_robots())
    with open("ablation-budget.toml", "w") as f:
        f.write(ablation_budget())
