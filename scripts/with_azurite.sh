#!/usr/bin/env bash
# Runs a command against a local Azure Blob Storage emulator: starts Azurite's blob service on a
# free port of 127.0.0.1 (in a temporary folder, its data in memory), creates the container
# `fil-ci`, exports the settings object_store's Azure client (and fil's az:// exchanges) reads for
# an emulator (AZURE_STORAGE_USE_EMULATOR, AZURITE_BLOB_STORAGE_URL; the account devstoreaccount1
# with its well-known key) plus FIL_AZ_URL=az://fil-ci/fleet, runs "$@", and stops the emulator.
#
# usage: scripts/with_azurite.sh COMMAND [ARGS...]
#   scripts/with_azurite.sh cargo test -p fil-cli --test integration -- exchange:: fleet::
#   scripts/with_s3.sh scripts/with_azurite.sh cargo test --workspace   (both stores, as CI)
#
# packages: Azurite, the npm package (npm install -g azurite: its azurite-blob command), and
# python3 (the standard library only: it signs the request that creates the container).
set -euo pipefail
if [ "$#" = 0 ] || [ "$1" = "-h" ] || [ "$1" = "--help" ]; then
  sed -n '2,/^set -euo/{/^set -euo/d;s/^# \{0,1\}//;p}' "$0"
  [ "$#" = 0 ] && exit 2
  exit 0
fi
if ! command -v azurite-blob >/dev/null; then
  echo "with_azurite.sh: no azurite-blob command (npm install -g azurite)" >&2
  exit 127
fi
dir=$(mktemp -d)
port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
# --skipApiVersionCheck: object_store may name a newer service version than this Azurite knows;
# --inMemoryPersistence: nothing written to disk (run from the temporary folder all the same).
(cd "$dir" && exec azurite-blob --blobHost 127.0.0.1 --blobPort "$port" --inMemoryPersistence \
  --silent --skipApiVersionCheck --disableTelemetry >"$dir/azurite.log" 2>&1) &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; rm -rf "$dir"' EXIT
export AZURE_STORAGE_USE_EMULATOR=true AZURITE_BLOB_STORAGE_URL="http://127.0.0.1:$port"
export AZURE_STORAGE_ACCOUNT_NAME=devstoreaccount1
export AZURE_STORAGE_ACCOUNT_KEY='Eby8vdM02xNOcqFlqUwJPLlmEtlCDXJ1OUzFT50uSRZ6IFsuFq2UVErCz4I6tq/K1SZFPTOtr/KBHBeksoGMGw=='
export AZURE_ALLOW_HTTP=true
python3 - "$dir/azurite.log" <<'PY'
# Create Container (PUT ?restype=container), signed with the account's shared key; 409 (it
# already exists) counts as done.
import base64, email.utils, hashlib, hmac, os, sys, time, urllib.error, urllib.request
base, account = os.environ["AZURITE_BLOB_STORAGE_URL"], os.environ["AZURE_STORAGE_ACCOUNT_NAME"]
key = base64.b64decode(os.environ["AZURE_STORAGE_ACCOUNT_KEY"])
def create(container):
    date, version = email.utils.formatdate(usegmt=True), "2021-08-06"
    to_sign = "PUT\n" + "\n" * 11 + f"x-ms-date:{date}\nx-ms-version:{version}\n" \
        + f"/{account}/{account}/{container}\nrestype:container"
    sig = base64.b64encode(hmac.new(key, to_sign.encode(), hashlib.sha256).digest()).decode()
    req = urllib.request.Request(f"{base}/{account}/{container}?restype=container", method="PUT",
        headers={"x-ms-date": date, "x-ms-version": version, "Content-Length": "0",
                 "Authorization": f"SharedKey {account}:{sig}"})
    try:
        urllib.request.urlopen(req, timeout=5).close()
    except urllib.error.HTTPError as e:
        if e.code != 409:
            raise
for _ in range(240):
    try:
        create("fil-ci")
        break
    except urllib.error.HTTPError as e:  # an answer, but a refusal: say it
        sys.exit(f"creating the container on {base}: {e.code} {e.reason}: {e.read()[:500]!r}")
    except (urllib.error.URLError, ConnectionError) as e:  # the emulator is still starting
        last = e
        time.sleep(0.25)
else:
    sys.exit(f"Azurite on {base} did not answer: {last}\n" + open(sys.argv[1]).read()[-2000:])
PY
export FIL_AZ_URL=az://fil-ci/fleet
"$@"
