#!/usr/bin/env bash
# Instructions the server executes per POST /diagnose, counted by valgrind's callgrind: the same
# count whatever else loads the machine (wall and CPU times on these shared machines swing by
# 2x), so the figure to compare two builds by. Needs valgrind and python3.
#
#   bash benches/callgrind/diagnose.sh [AFDI_BINARY] [REQUESTS]     (defaults: target/release/afdi, 2000)
#
# 1. a native server trains a three-tank classifier (Ds design, 2000 runs per scenario, seed
#    2019) into a temporary data directory, and stops;
# 2. the same binary serves that directory under callgrind, instrumentation off;
# 3. after 200 warm-up requests, instrumentation on for REQUESTS requests of a simulated healthy
#    measurement (17 significant digits per value, as a plant would send), then off.
# Prints the total and the per-request count; the callgrind file is kept for callgrind_annotate.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
bin="$(realpath "${1:-target/release/afdi}")"
requests="${2:-2000}"
dir="$(mktemp -d)"
port=$((20000 + RANDOM % 20000))
json() { python3 -c "import json, sys; print(json.load(sys.stdin)$1)"; }

"$bin" serve --data-dir "$dir/data" --addr "127.0.0.1:$port" >"$dir/train.log" 2>&1 &
server=$!
for _ in $(seq 50); do curl -sf "localhost:$port/health" >/dev/null && break; sleep 0.2; done
design=$(curl -s -X POST "localhost:$port/designs" -H 'Content-Type: application/json' \
  -d '{"case": "three-tank", "criterion": "ds"}' | json '["id"]')
curl -sN "localhost:$port/jobs/$design/events" >/dev/null
training=$(curl -s -X POST "localhost:$port/trainings" -H 'Content-Type: application/json' \
  -d "{\"case\": \"three-tank\", \"design_id\": \"$design\", \"runs_per_scenario\": 2000, \"seed\": 2019}" | json '["id"]')
curl -sN "localhost:$port/jobs/$training/events" >/dev/null
kill "$server"; wait "$server" || true

# a healthy measurement at that design, as the diagnose_load bench sends (the outputs at the
# design's steady state plus sensor noise, from the Monte Carlo test set's first run)
cat >"$dir/body.json" <<'JSON'
{"case": "three-tank", "threshold": 0.5, "samples": [[0.5096382816045882, 0.24820577553692874, 0.36676628715877746], [0.507281653173017, 0.24630578947624987, 0.36645621754944974], [0.5079771215319561, 0.24669474507346462, 0.36644554133631746], [0.5096165892494033, 0.24882935707934153, 0.3650413891995027], [0.509708635597629, 0.24663406828182147, 0.3660299236099924], [0.5081043245357153, 0.24764631265309076, 0.3648106286502993], [0.5086558671595756, 0.24791632963936694, 0.3680014408429454], [0.5083976308154551, 0.24681828432129302, 0.3670914906022371], [0.5074037655659204, 0.24759838816265753, 0.3637428393481832], [0.5079067806466894, 0.24745842364422588, 0.36641329165024983]]}
JSON

valgrind --tool=callgrind --instr-atstart=no --callgrind-out-file="$dir/callgrind.out" \
  "$bin" serve --data-dir "$dir/data" --addr "127.0.0.1:$port" >"$dir/serve.log" 2>&1 &
server=$!
for _ in $(seq 120); do curl -sf "localhost:$port/health" >/dev/null && break; sleep 0.5; done
python3 "$here/client.py" "$port" 200 "$dir/body.json" >/dev/null
callgrind_control -i on "$server" >/dev/null 2>&1
python3 "$here/client.py" "$port" "$requests" "$dir/body.json"
callgrind_control -i off "$server" >/dev/null 2>&1
kill -INT "$server"; wait "$server" || true
total=$(grep -m1 '^totals:' "$dir/callgrind.out" | awk '{print $2}')
echo "server: $total instructions for $requests requests, $((total / requests)) per request"
echo "profile: callgrind_annotate --inclusive=yes $dir/callgrind.out"
