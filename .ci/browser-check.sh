#!/usr/bin/env bash
# Real-browser check of the web page (issue 3).
#
# Starts `afdi serve` on a free loopback port with a temporary data directory, trains a small
# classifier through the API (curl), opens /#classifier=<id> in headless Chromium and checks that
# the DOM shows that classifier's confusion matrix with the counts and rates of
# GET /classifiers/<id> as the page formats them, and its ROC curves with their AUCs. Then checks
# that an unknown classifier id shows the API's error instead of a blank page, trains a second
# classifier of the case (which does not displace the first as the active one) and checks that
# the page offers to make it active, posts a user case (the three-tank example) and checks that
# the page shows it as user-defined with its model report and fits a 1280-pixel window, trains a
# three-level dynamic test and checks its input staircase, and saves a screenshot for a human. Stops its server and removes its temporary files however it ends.
#
# Usage: .ci/browser-check.sh [AFDI_BINARY]      (default $AFDI_BIN, else target/release/afdi)
# Needs: curl, python3 and Debian's chromium (apt-get install -y chromium).
# Environment (all optional):
#   CHROMIUM              the browser (default: chromium on the PATH)
#   BROWSER_CHECK_OUT     where the screenshot, the dumped DOM and, on failure, the server log go
#                         (default target/browser-check)
#   BROWSER_CHECK_CASE    case to train (default three-tank)
#   BROWSER_CHECK_RUNS    runs per scenario (default 100)
#   BROWSER_CHECK_TIMEOUT seconds to wait for the training (default 300)
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
root=$(dirname "$here")
bin=${1:-${AFDI_BIN:-$root/target/release/afdi}}
out=${BROWSER_CHECK_OUT:-$root/target/browser-check}
case_id=${BROWSER_CHECK_CASE:-three-tank}
runs=${BROWSER_CHECK_RUNS:-100}
train_timeout=${BROWSER_CHECK_TIMEOUT:-300}
checker="$here/browser_check.py"
started=$(date +%s.%N)

log() { printf 'browser-check: %s\n' "$*"; }
fail() {
  printf 'browser-check: FAIL: %s\n' "$*" >&2
  if [[ -n ${work:-} && -f $work/server.log ]]; then
    mkdir -p "$out" && cp "$work/server.log" "$out/server.log" || true
    printf 'browser-check: the server log is in %s/server.log; its end:\n' "$out" >&2
    tail -n 20 "$work/server.log" >&2 || true
  fi
  exit 1
}

[[ -x $bin ]] || fail "no afdi binary at $bin (run cargo build --release, or pass the binary's path)"
chromium=${CHROMIUM:-$(command -v chromium || true)}
[[ -n $chromium && -x $chromium ]] || fail "chromium not found (Debian: apt-get install -y chromium; or set CHROMIUM)"
command -v curl >/dev/null || fail "curl not found"
command -v python3 >/dev/null || fail "python3 not found"

work=$(mktemp -d "${TMPDIR:-/tmp}/afdi-browser-check.XXXXXX")
# keep Chromium's caches and settings out of the user's home
export HOME=${HOME:-$work} XDG_CONFIG_HOME="$work/config" XDG_CACHE_HOME="$work/cache"
server_pid=
cleanup() {
  if [[ -n $server_pid ]] && kill -0 "$server_pid" 2>/dev/null; then
    kill -TERM "$server_pid" 2>/dev/null || true
    for _ in $(seq 50); do kill -0 "$server_pid" 2>/dev/null || break; sleep 0.1; done
    kill -KILL "$server_pid" 2>/dev/null || true
    wait "$server_pid" 2>/dev/null || true
  fi
  rm -rf "$work"
}
trap cleanup EXIT
trap 'exit 130' INT TERM
mkdir -p "$out"
rm -f "$out/page.png" "$out/dom.html" "$out/missing.html" "$out/active.html" "$out/classifier.json" "$out/server.log" \
  "$out/user-case.json" "$out/user-case.html" "$out/steps-case.json" "$out/steps-classifier.json" "$out/staircase.html"

# --- the server: port 0, the kernel picks a free port; read it from the start-up log
RUST_LOG=info "$bin" serve --addr 127.0.0.1:0 --data-dir "$work/data" >"$work/server.log" 2>&1 &
server_pid=$!
base=
for _ in $(seq 300); do
  kill -0 "$server_pid" 2>/dev/null || fail "the server exited at start"
  base=$(grep -o 'listening on http://127\.0\.0\.1:[0-9]*' "$work/server.log" | head -n 1 | sed 's/^listening on //' || true)
  [[ -n $base ]] && break
  sleep 0.1
done
[[ -n $base ]] || fail "the server did not log its address ('listening on http://…') within 30 s"
curl -fsS --max-time 5 "$base/health" >/dev/null || fail "GET $base/health failed"
log "server at $base (data in a temporary directory)"

# --- a small training through the API
api() { # METHOD PATH OUTFILE [BODY] -> prints the HTTP status
  local args=(-sS --max-time 30 -X "$1" -o "$3" -w '%{http_code}' -H 'Accept: application/json')
  [[ $# -ge 4 ]] && args+=(-H 'Content-Type: application/json' --data "$4")
  curl "${args[@]}" "$base$2" || echo "000"
}
status=$(api GET "/cases/$case_id" "$work/case.json")
[[ $status == 200 ]] || fail "GET /cases/$case_id answered $status: $(cat "$work/case.json" 2>/dev/null)"
design=$(python3 -c 'import json,sys; print(json.dumps(json.load(open(sys.argv[1]))["nominal_design"]))' "$work/case.json")
train() { # SEED -> prints the classifier id of a training at the nominal design with this seed
  local body="{\"case\":\"$case_id\",\"design\":$design,\"runs_per_scenario\":$runs,\"seed\":$1}"
  local status job state deadline
  status=$(api POST /trainings "$work/job.json" "$body")
  [[ $status == 202 ]] || fail "POST /trainings $body answered $status: $(cat "$work/job.json")"
  job=$(python3 "$checker" json "$work/job.json" id)
  log "training $job: $case_id at the design $design, $runs runs per scenario, seed $1" >&2
  deadline=$(( $(date +%s) + train_timeout ))
  while :; do
    status=$(api GET "/trainings/$job" "$work/job.json")
    [[ $status == 200 ]] || fail "GET /trainings/$job answered $status: $(cat "$work/job.json")"
    state=$(python3 "$checker" json "$work/job.json" status)
    case $state in
      succeeded) break ;;
      failed | cancelled) fail "training $job $state: $(cat "$work/job.json")" ;;
    esac
    (( $(date +%s) < deadline )) || fail "training $job still $state after $train_timeout s"
    sleep 0.2
  done
  python3 "$checker" json "$work/job.json" result.classifier_id
}
id=$(train 7)
status=$(api GET "/classifiers/$id" "$out/classifier.json")
[[ $status == 200 ]] || fail "GET /classifiers/$id answered $status"
log "classifier $id, accuracy $(python3 "$checker" json "$out/classifier.json" accuracy)"

# --- headless Chromium
browse() { # MODE(dom|dom1280|png) URL OUTFILE
  local profile
  profile=$(mktemp -d "$work/profile.XXXXXX")
  local args=(--headless --no-sandbox --disable-gpu --disable-quic --no-first-run
    --disable-background-networking --disable-component-update --disable-sync --disable-extensions
    --disable-default-apps --no-default-browser-check --hide-scrollbars --mute-audio
    "--user-data-dir=$profile" --virtual-time-budget=15000)
  if [[ $1 == dom || $1 == dom1280 ]]; then
    if [[ $1 == dom ]]; then args+=(--window-size=1366,900); else args+=(--window-size=1280,900); fi
    args+=(--dump-dom "$2")
    timeout -k 5 120 "$chromium" "${args[@]}" >"$3" 2>"$work/chromium.log" \
      || fail "chromium --dump-dom $2 failed (exit $?): $(tail -n 5 "$work/chromium.log")"
  else
    args+=(--window-size=1366,2300 "--screenshot=$3" "$2")
    timeout -k 5 120 "$chromium" "${args[@]}" >/dev/null 2>"$work/chromium.log" \
      || fail "chromium --screenshot $2 failed (exit $?): $(tail -n 5 "$work/chromium.log")"
  fi
}

url="$base/#classifier=$id"
browse dom "$url" "$out/dom.html"
[[ -s $out/dom.html ]] || fail "chromium dumped an empty DOM for $url"
python3 "$checker" matrix "$out/classifier.json" "$out/dom.html" \
  || fail "the page at $url does not show the classifier's confusion matrix (DOM in $out/dom.html)"

missing=00000000-0000-4000-8000-000000000000
browse dom "$base/#classifier=$missing" "$out/missing.html"
python3 "$checker" missing "$missing" "$out/missing.html" \
  || fail "the page does not show the error for an unknown classifier (DOM in $out/missing.html)"

# a second classifier of the case is not made active by its training: the page offers to
second=$(train 8)
browse dom "$base/#classifier=$second" "$out/active.html"
python3 "$checker" active "$id" "$second" "$out/active.html" \
  || fail "the page does not offer to make classifier $second active (DOM in $out/active.html)"

# a user-defined case (the three-tank example under another id) shows its source and report,
# and the page fits a 1280-pixel window
post_case() { # EXAMPLE ID STEPS OUTFILE: posts the example under ID (with STEPS levels when not 0), saves GET /cases/ID
  python3 -c 'import json,sys; d=json.load(open(sys.argv[1])); d["id"]=sys.argv[2]
if int(sys.argv[3]): d["test"]["steps"]=int(sys.argv[3]); d["test"]["switching"]={"min_duration_s": 300}
print(json.dumps(d))' "$root/examples/$1" "$2" "$3" >"$work/$2.json"
  local status
  status=$(api POST /cases "$work/posted.json" "@$work/$2.json")
  [[ $status == 201 ]] || fail "POST /cases ($1 as $2) answered $status: $(cat "$work/posted.json")"
  status=$(api GET "/cases/$2" "$4")
  [[ $status == 200 ]] || fail "GET /cases/$2 answered $status"
}
user_case=tanks-user
post_case three-tank.json "$user_case" 0 "$out/user-case.json"
browse dom1280 "$base/" "$out/user-case.html"
python3 "$checker" usercase "$out/user-case.json" "$out/user-case.html" \
  || fail "the page does not show the user case's report, or does not fit 1280 px (DOM in $out/user-case.html)"

# a three-level dynamic test (the dynamic example under another id, steps = 3, its switching
# times free): the classifier's page draws its input profile as a staircase at the trained
# levels and switching times
steps_case=tanks-steps
post_case three-tank-dynamic.json "$steps_case" 3 "$out/steps-case.json"
case_id=$steps_case runs=25 \
  design='{"u1[1]":2e-5,"u2[1]":8e-5,"u1[2]":7e-5,"u2[2]":1e-5,"u1[3]":4e-5,"u2[3]":5e-5,"switch[2]":3600,"switch[3]":5100}'
steps_id=$(train 9)
status=$(api GET "/classifiers/$steps_id" "$out/steps-classifier.json")
[[ $status == 200 ]] || fail "GET /classifiers/$steps_id answered $status"
browse dom "$base/#classifier=$steps_id" "$out/staircase.html"
python3 "$checker" staircase "$out/steps-case.json" "$out/steps-classifier.json" "$out/staircase.html" \
  || fail "the page does not draw the three-level input profile (DOM in $out/staircase.html)"

browse png "$url" "$out/page.png"
[[ -s $out/page.png ]] || fail "chromium wrote no screenshot"
elapsed=$(python3 -c 'import sys; print(f"{float(sys.argv[2]) - float(sys.argv[1]):.1f}")' "$started" "$(date +%s.%N)")
log "screenshot of $url in $out/page.png"
log "OK in $elapsed s"
