#!/usr/bin/env bash
# Schema fuzzing: schemathesis against a freshly started server, over every operation of the
# server's own OpenAPI document, with positive and negative data (examples, coverage, fuzzing
# and stateful phases), every check on. Passes when there is no 5xx, every response (problem+json
# errors included, with its status and headers) conforms to the document, and the server is
# still up afterwards and stops cleanly on SIGTERM.
#
#   bash .ci/schemathesis.sh [path/to/afdi]        # default target/release/afdi (build it first)
#
# Environment: AFDI_ST_EXAMPLES (examples per operation and phase, default 50), AFDI_ST_SEED
# (default fixed, for reproducible runs), AFDI_ST_VENV (where schemathesis is installed),
# AFDI_ST_SERVER_FLAGS (more `afdi serve` flags, e.g. "--protect-reads --protect-diagnose"),
# AFDI_ST_STORE (a PostgreSQL server's URL, e.g. $AFDI_TEST_PG: the server then keeps its data
# in a fresh database made on it for this run, `--store`, and dropped at the end, so it cannot
# meet the test suite's data; trainings then run in shards, 10 runs each, so that even the
# fuzzer's small trainings are split).
#
# The fuzzed server is configured so that the fuzzer's trainings and designs stay short: at
# most 100 Monte Carlo runs per scenario (its /openapi.json says so: the document a server
# serves states its own limits), a 5 s limit per job, 2 running and 4 queued jobs (beyond
# them: 429 with Retry-After, declared where jobs are submitted). It has a token, so
# the authentication of every operation is fuzzed too (the `ignored_auth` check).
set -euo pipefail
cd "$(dirname "$0")/.."

BIN=${1:-target/release/afdi}
ST_VERSION=4.32.5
EXAMPLES=${AFDI_ST_EXAMPLES:-50}
SEED=${AFDI_ST_SEED:-20191213}
VENV=${AFDI_ST_VENV:-${TMPDIR:-/tmp}/afdi-schemathesis-$ST_VERSION}

if [ ! -x "$BIN" ]; then
  echo "schemathesis.sh: $BIN not found; run cargo build --release first" >&2
  exit 2
fi
if ! "$VENV/bin/st" --version 2>/dev/null | grep -q "$ST_VERSION"; then
  if ! python3 -c 'import venv, ensurepip' 2>/dev/null; then
    echo "schemathesis.sh: needs python3 with venv and ensurepip (Debian: apt-get install python3-venv)" >&2
    exit 2
  fi
  echo "installing schemathesis $ST_VERSION into $VENV"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "schemathesis==$ST_VERSION"
fi

work=$(mktemp -d)
server_pid=
fuzz_db=
cleanup() {
  if [ -n "$server_pid" ] && kill -0 "$server_pid" 2>/dev/null; then
    kill -KILL "$server_pid" 2>/dev/null || true
  fi
  if [ -n "$fuzz_db" ]; then
    psql "$AFDI_ST_STORE" -v ON_ERROR_STOP=1 -qc "DROP DATABASE IF EXISTS $fuzz_db WITH (FORCE)" >/dev/null || true
  fi
  rm -rf "$work"
}
trap cleanup EXIT

# where the server keeps its data: a temporary data directory, or a fresh PostgreSQL database
store_flags=(--data-dir "$work/data")
if [ -n "${AFDI_ST_STORE:-}" ]; then
  if ! command -v psql >/dev/null 2>&1; then
    echo "schemathesis.sh: AFDI_ST_STORE needs psql (Debian: postgresql-client-15)" >&2
    exit 2
  fi
  fuzz_db="afdi_fuzz_$(od -An -N8 -tx1 /dev/urandom | tr -d ' \n')"
  psql "$AFDI_ST_STORE" -v ON_ERROR_STOP=1 -qc "CREATE DATABASE $fuzz_db" >/dev/null
  # the same URL with the new database as its path (the query, if any, kept)
  store_url=$(python3 -c 'import sys, urllib.parse as u; p = u.urlsplit(sys.argv[1]); print(u.urlunsplit(p._replace(path="/" + sys.argv[2])))' \
    "$AFDI_ST_STORE" "$fuzz_db")
  store_flags=(--store "$store_url" --runs-per-shard 10)
  echo "the server keeps its data in PostgreSQL database $fuzz_db"
fi

export AFDI_FUZZ_TOKEN="fuzz-$(od -An -N16 -tx1 /dev/urandom | tr -d ' \n')"
# the server reads its token from the environment (never the command line)
AFDI_TOKEN=$AFDI_FUZZ_TOKEN RUST_LOG=${RUST_LOG:-info} "$BIN" serve \
  --addr 127.0.0.1:0 "${store_flags[@]}" \
  --max-runs-per-scenario 100 --job-timeout-secs 5 \
  --max-running-jobs 2 --max-queued-jobs 4 --retry-after-secs 1 \
  ${AFDI_ST_SERVER_FLAGS:-} >"$work/server.log" 2>&1 &
server_pid=$!
url=
for _ in $(seq 1 100); do
  url=$(sed -n 's/.*listening on \(http:[^ ]*\).*/\1/p' "$work/server.log" | head -n 1)
  [ -n "$url" ] && break
  if ! kill -0 "$server_pid" 2>/dev/null; then
    cat "$work/server.log" >&2
    echo "schemathesis.sh: the server did not start" >&2
    exit 1
  fi
  sleep 0.1
done
if [ -z "$url" ]; then
  echo "schemathesis.sh: the server did not log its address" >&2
  exit 1
fi
# one small classifier per case, so that /diagnose is fuzzed past "no classifier yet" (409)
python3 - "$url" "$work/seeded" <<'PY'
import json, sys, time, urllib.request
url, token = sys.argv[1], __import__("os").environ["AFDI_FUZZ_TOKEN"]
def call(method, path, body=None):
    req = urllib.request.Request(url + path, method=method,
        data=None if body is None else json.dumps(body).encode(),
        headers={"Content-Type": "application/json", "Authorization": "Bearer " + token})
    with urllib.request.urlopen(req, timeout=30) as r:
        return json.load(r)
jobs = []
for case in call("GET", "/cases")["items"]:
    jobs.append(call("POST", "/trainings", {"case": case["id"], "design": case["nominal_design"],
                                            "runs_per_scenario": 25})["url"])
for job in jobs:
    for _ in range(600):
        j = call("GET", job)
        if j["status"] not in ("queued", "running"):
            break
        time.sleep(0.05)
    if j["status"] != "succeeded":
        sys.exit(f"seeding: training {job} ended {j['status']}: {j.get('error')}")
print(f"seeded {len(jobs)} classifiers")
open(sys.argv[2], "w").write(str(len(jobs)))
PY
if [ -n "$fuzz_db" ]; then
  # the seeded classifiers are rows of the fresh database: the server really runs on it
  stored=$(psql "$store_url" -Atc "SELECT count(*) FROM classifiers")
  seeded=$(cat "$work/seeded")
  if [ "$stored" != "$seeded" ]; then
    echo "schemathesis.sh: $stored classifiers stored in $fuzz_db, $seeded seeded" >&2
    exit 1
  fi
  echo "$stored classifiers stored in $fuzz_db"
fi
# the document this server serves, read from a file: loaded from its URL, schemathesis would
# leave out GET /openapi.json itself
python3 -c 'import sys, urllib.request; sys.stdout.write(urllib.request.urlopen(sys.argv[1]).read().decode())' \
  "$url/openapi.json" >"$work/openapi.json"
export AFDI_FUZZ_URL=$url
echo "fuzzing $url (schemathesis $ST_VERSION, $EXAMPLES examples per operation, seed $SEED)"

status=0
start=$(date +%s)
# one worker: CPython before 3.11.8 / 3.12.2 can fail ast.parse in concurrent threads
# ("AST constructor recursion depth mismatch", python/cpython#106905), which hypothesis calls
"$VENV/bin/st" --no-color --config-file .ci/schemathesis.toml run "$work/openapi.json" --url "$url" \
  --mode all --max-examples "$EXAMPLES" --seed "$SEED" \
  --workers 1 --request-timeout 30 \
  --report junit --report-junit-path "$work/junit.xml" || status=$?
echo "schemathesis took $(($(date +%s) - start)) s"

# no crash: the server still answers, and stops cleanly (exit 0) on SIGTERM
if ! "$BIN" healthcheck --addr "${url#http://}"; then
  echo "schemathesis.sh: the server does not answer /health after the run" >&2
  status=1
fi
kill -TERM "$server_pid"
if wait "$server_pid"; then
  echo "server stopped cleanly"
else
  echo "schemathesis.sh: the server exited with status $? on SIGTERM" >&2
  status=1
fi
server_pid=
if grep -Eq 'panicked|internal error' "$work/server.log"; then
  echo "schemathesis.sh: the server logged a panic or an internal error:" >&2
  grep -E 'panicked|internal error' "$work/server.log" | head -n 20 >&2
  status=1
fi
if grep -qF "$AFDI_FUZZ_TOKEN" "$work/server.log"; then
  echo "schemathesis.sh: the token appears in the server log" >&2
  status=1
fi
exit "$status"
