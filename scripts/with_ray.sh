#!/usr/bin/env bash
# Runs a command against a local two-node Ray cluster: starts a head node (one CPU, its dashboard
# and Jobs API on a free port of 127.0.0.1) and a second worker node (one CPU) joined to it, waits
# until the Jobs API answers and both nodes are alive, exports FIL_RAY_ADDRESS (the dashboard's
# URL, for `fil run --executor ray --ray-address`) and RAY_API_SERVER_ADDRESS (the same, for the
# `ray job` CLI), runs "$@", and stops both nodes. The cluster runs with RAY_AUTH_MODE=disabled
# (no token); tests/integration/ray.rs checks the token path against a stand-in server of its own.
#
# usage: scripts/with_ray.sh COMMAND [ARGS...]
#   scripts/with_ray.sh cargo test -p fil-cli --test integration ray::
#   RAY=/work/ray-venv/bin/ray scripts/with_ray.sh cargo test -p fil-cli --test integration ray::
#
# packages: Ray with its dashboard (pip install "ray[default]", in a venv: its `ray` command on
# PATH, or named by RAY), and python3 (the standard library only: it waits for the cluster).
set -euo pipefail
if [ "$#" = 0 ] || [ "$1" = "-h" ] || [ "$1" = "--help" ]; then
  sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "$0"
  [ "$#" = 0 ] && exit 2
  exit 0
fi
ray=${RAY:-ray}
if ! command -v "$ray" >/dev/null; then
  echo "with_ray.sh: no ray command (pip install \"ray[default]\" into a venv; put its bin/ on PATH or set RAY)" >&2
  exit 127
fi
# Ray's unix sockets live under its temporary folder, whose path must stay short.
dir=$(mktemp -d /tmp/fil-ray.XXXXXX)
free_port() {
  python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}
gcs=$(free_port)
dash=$(free_port)
# The second node's agents need ports of their own: the defaults are the head's (its dashboard
# agent serves the logs of the jobs that run on its node).
agent_http=$(free_port)
agent_grpc=$(free_port)
runtime_env=$(free_port)
metrics=$(free_port)
export RAY_AUTH_MODE=disabled RAY_USAGE_STATS_ENABLED=0
# Both nodes start in a session of their own (setsid), so stopping the cluster stops exactly its
# processes (GCS, raylets, dashboard, agents, workers: every one keeps the session), by session
# id, and no other Ray process of the user; `ray stop` would stop them all.
stop() {
  if [ -s "$dir/sid" ]; then
    local sid
    sid=$(cat "$dir/sid")
    pkill -TERM -s "$sid" 2>/dev/null || true
    for _ in $(seq 50); do
      pgrep -s "$sid" >/dev/null || break
      sleep 0.1
    done
    pkill -KILL -s "$sid" 2>/dev/null || true
  fi
  rm -rf "$dir"
}
trap stop EXIT
export DIR="$dir" GCS_PORT="$gcs" DASH_PORT="$dash" AGENT_HTTP="$agent_http" AGENT_GRPC="$agent_grpc"
export RUNTIME_ENV_PORT="$runtime_env" METRICS_PORT="$metrics"
RAY="$ray" setsid bash -c '
  echo $$ >"$DIR/sid"
  "$RAY" start --head --num-cpus 1 --disable-usage-stats --temp-dir "$DIR" \
    --node-ip-address 127.0.0.1 --port "$GCS_PORT" \
    --include-dashboard true --dashboard-host 127.0.0.1 --dashboard-port "$DASH_PORT" \
    >"$DIR/head.log" 2>&1 || { cat "$DIR/head.log" >&2; exit 1; }
  "$RAY" start --address "127.0.0.1:$GCS_PORT" --num-cpus 1 --disable-usage-stats \
    --node-ip-address 127.0.0.1 --dashboard-agent-listen-port "$AGENT_HTTP" \
    --dashboard-agent-grpc-port "$AGENT_GRPC" --runtime-env-agent-port "$RUNTIME_ENV_PORT" \
    --metrics-export-port "$METRICS_PORT" >"$DIR/worker.log" 2>&1 || { cat "$DIR/worker.log" >&2; exit 1; }
' </dev/null
export FIL_RAY_ADDRESS="http://127.0.0.1:$dash"
export RAY_API_SERVER_ADDRESS="$FIL_RAY_ADDRESS"
python3 - <<'PY'
import json, os, sys, time, urllib.request
base = os.environ["FIL_RAY_ADDRESS"]
last = None
for _ in range(240):
    try:
        urllib.request.urlopen(base + "/api/version", timeout=5).read()
        nodes = json.load(urllib.request.urlopen(base + "/api/v0/nodes?limit=10", timeout=5))
        alive = [n for n in nodes["data"]["result"]["result"] if n["state"] == "ALIVE"]
        if len(alive) >= 2:
            break
        last = f"{len(alive)} node(s) alive"
    except Exception as e:  # the dashboard is still starting
        last = e
    time.sleep(0.25)
else:
    sys.exit(f"the Ray cluster at {base} did not come up with two nodes: {last}")
PY
"$@"
