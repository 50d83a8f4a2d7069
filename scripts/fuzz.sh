#!/usr/bin/env bash
# Fuzzes every reader of fil-formats (fuzz/fuzz_targets: episode, frames, tables, model) and the
# pipeline runner's parsers (pipeline: pipeline files; lock: lock files) for a set time
# each, with libFuzzer through the cargo-fuzz layout in fuzz/ (nightly toolchain; `cargo fuzz` is not
# needed: this builds the targets with the same instrumentation flags).
#
# usage: scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]      (default: 30 s, every target)
#        RUNS=N scripts/fuzz.sh ...   also stops each target after N executions
#        FUZZ_SEED=S scripts/fuzz.sh ... fixes libFuzzer's seed (with RUNS: the same inputs every time, as in CI)
#        FUZZ_PROFILE=smoke scripts/fuzz.sh ... builds the targets with fuzz/Cargo.toml's smoke profile (opt-level 1,
#                                 no debug info: a shorter cold build for CI's few thousand executions; default release)
#        FUZZ_BUILD_ONLY=1 scripts/fuzz.sh  builds the targets and stops (CI builds them in the background, niced,
#                                 while the tests run; the fuzzing run after it finds them built)
#
# Seeds come from the `fil` binary (FIL, default target/debug/fil, which the script builds with
# `cargo build -p fil-cli` when it is missing and FIL is not set):
# a short episode log, a small three-sensor frame dataset, an evaluation table, a training log,
# fused labels and a model. A crash is saved under fuzz/artifacts/TARGET/ and fails the script; found
# crashes become regression inputs in fuzz/regressions/TARGET/ (replayed first by every run, and fed to the
# real binary by tests/integration/fuzz_regressions.rs). Prints, per target, executions and crashes.
#
# packages: a nightly Rust toolchain (rustup toolchain install nightly); no Python.
set -euo pipefail
if [ "${1:-}" = "-h" ] || [ "${1:-}" = "--help" ]; then
  sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "$0"
  exit 0
fi
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
SECS="${1:-30}"
shift || true
TARGETS=("$@")
[ ${#TARGETS[@]} -gt 0 ] || TARGETS=(episode frames tables model pipeline lock)
TRIPLE="x86_64-unknown-linux-gnu"
export RUSTFLAGS="-Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares --cfg fuzzing -Cdebug-assertions -Coverflow-checks"
PROFILE="${FUZZ_PROFILE:-release}"
(cd "$ROOT/fuzz" && cargo +nightly build --profile "$PROFILE" --target "$TRIPLE" --bins --quiet)
[ "${FUZZ_BUILD_ONLY:-}" = 1 ] && exit 0
BIN="$ROOT/fuzz/target/$TRIPLE/$PROFILE"
# The seeding binary (not needed to build: CI builds the targets while the workspace builds).
if [ -z "${FIL:-}" ]; then
  FIL="$ROOT/target/debug/fil"
  [ -x "$FIL" ] || (cd "$ROOT" && cargo build -p fil-cli --quiet)
fi
[ -x "$FIL" ] || { echo "fuzz.sh: no fil binary at $FIL (cargo build -p fil-cli, or set FIL)" >&2; exit 2; }

# Seeds, once per checkout (fuzz/corpus is ignored by git).
SEEDS="$ROOT/fuzz/corpus"
if [ ! -f "$SEEDS/.seeded" ]; then
  tmp="$(mktemp -d)"
  trap 'rm -rf "$tmp"' EXIT
  (
    cd "$tmp"
    "$FIL" record --style town --seed 1 --duration 3 -o ep.mcap 2>/dev/null
    "$FIL" record --style town --seed 2 --duration 3 --camera rgb -o cam.mcap 2>/dev/null
    "$FIL" render ep.mcap --sensors rgb,depth,semantic --size 32x64 --every 6 -o frames.parquet 2>/dev/null
    "$FIL" render ep.mcap --sensors rgb --size 32x64 --every 6 --unlabeled -o cloud.parquet 2>/dev/null
    "$FIL" train-local --data frames.parquet --sensor rgb --epochs 1 -o m.safetensors 2>/dev/null
    "$FIL" fuse-label --data cloud.parquet --models m.safetensors -o fused.parquet 2>/dev/null
    "$FIL" evaluate --model m.safetensors --style town --seed 3 --laps 1 -o eval.parquet >/dev/null 2>&1
    "$FIL" predict --model m.safetensors --data frames.parquet -o preds.parquet >/dev/null 2>&1
  )
  mkdir -p "$SEEDS"/{episode,frames,tables,model}
  cp "$tmp/ep.mcap" "$tmp/cam.mcap" "$SEEDS/episode/"
  cp "$tmp/frames.parquet" "$tmp/cloud.parquet" "$SEEDS/frames/"
  cp "$tmp/eval.parquet" "$tmp/m.log.parquet" "$tmp/fused.parquet" "$tmp/preds.parquet" "$SEEDS/tables/"
  cp "$tmp/m.safetensors" "$SEEDS/model/"
  touch "$SEEDS/.seeded"
fi

# The pipeline files and a lock file of this checkout (a lock: from a smoke run of fil's own).
if [ ! -d "$SEEDS/pipeline" ]; then
  mkdir -p "$SEEDS/pipeline"
  cp "$ROOT"/pipelines/*.toml "$SEEDS/pipeline/"
fi
if [ ! -d "$SEEDS/lock" ]; then
  mkdir -p "$SEEDS/lock"
  tmp="$(mktemp -d)"
  mkdir -p "$tmp/pipelines"
  printf '[params]\nout = "out"\n\n[stages.a]\ncmd = ["${fil}", "record", "--style", "town", "--seed", "1", "--duration", "2", "-o", "${out}/a.mcap"]\nouts = ["${out}/a.mcap"]\n' \
    >"$tmp/pipelines/tiny.toml"
  (cd "$tmp" && "$FIL" run pipelines/tiny.toml >/dev/null 2>&1)
  cp "$tmp"/pipelines/*.lock "$SEEDS/lock/"
  rm -rf "$tmp"
fi

status=0
for t in "${TARGETS[@]}"; do
  mkdir -p "$SEEDS/$t" "$ROOT/fuzz/artifacts/$t"
  # The regression inputs join the corpus, so every run replays them first.
  [ -d "$ROOT/fuzz/regressions/$t" ] && cp -n "$ROOT/fuzz/regressions/$t"/* "$SEEDS/$t/" 2>/dev/null || true
  log="$(mktemp)"
  runs=()
  [ -n "${RUNS:-}" ] && runs=(-runs="$RUNS")
  [ -n "${FUZZ_SEED:-}" ] && runs+=(-seed="$FUZZ_SEED")
  if "$BIN/$t" "$SEEDS/$t" "${runs[@]}" -max_total_time="$SECS" -rss_limit_mb=4096 -malloc_limit_mb=4096 \
      -max_len=2000000 -print_final_stats=1 -artifact_prefix="$ROOT/fuzz/artifacts/$t/" >"$log" 2>&1; then
    crashes=0
  else
    crashes=1
    status=1
  fi
  execs="$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo 0)"
  echo "$t: ${execs:-0} executions (limit ${SECS} s${RUNS:+ or $RUNS runs}), ${crashes} crash(es)"
  if [ "$crashes" != 0 ]; then
    grep -E "panicked|ERROR|SUMMARY|Test unit written" "$log" | head -20 >&2
  fi
  rm -f "$log"
done
exit $status
