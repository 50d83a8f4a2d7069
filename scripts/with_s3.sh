#!/usr/bin/env bash
# Runs a command against a local S3-compatible server: starts a moto server on a free port of
# 127.0.0.1, creates the bucket `fil-ci`, exports the AWS_* settings any S3 client (and fil's
# s3:// exchanges) reads plus FIL_S3_URL=s3://fil-ci/fleet, runs "$@", and stops the server.
#
# usage: scripts/with_s3.sh COMMAND [ARGS...]
#   scripts/with_s3.sh cargo test -p fil-cli --test integration fleet::
#
# packages: moto with its server, and boto3 (pip install 'moto[server]' boto3).
set -euo pipefail
if [ "$#" = 0 ] || [ "$1" = "-h" ] || [ "$1" = "--help" ]; then
  sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "$0"
  [ "$#" = 0 ] && exit 2
  exit 0
fi
log=$(mktemp)
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
moto_server -H 127.0.0.1 -p "$port" >"$log" 2>&1 &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; rm -f "$log"' EXIT
export AWS_ACCESS_KEY_ID=fil-test AWS_SECRET_ACCESS_KEY=fil-test AWS_REGION=us-east-1
export AWS_ENDPOINT="http://127.0.0.1:$port" AWS_ALLOW_HTTP=true
python3 - <<'PY'
import os, sys, time
import boto3
s3 = boto3.client("s3", endpoint_url=os.environ["AWS_ENDPOINT"], region_name="us-east-1")
for _ in range(120):
    try:
        s3.create_bucket(Bucket="fil-ci")
        break
    except Exception as e:  # the server is still starting
        last = e
        time.sleep(0.25)
else:
    sys.exit(f"the moto server on {os.environ['AWS_ENDPOINT']} did not answer: {last}")
PY
export FIL_S3_URL=s3://fil-ci/fleet
"$@"
