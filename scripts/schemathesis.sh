#!/usr/bin/env bash
# Runs schemathesis against `armcal serve` on the simulated cell: starts the daemon on
# a free loopback port with a temp data directory (auth on), takes the admin token it
# prints on first start, points schemathesis at the OpenAPI document the server serves
# (/api/v1/openapi.json, whatever it contains), then stops the daemon and prints the
# daemon's logged internal errors (the causes of any 5xx).
#
#   scripts/schemathesis.sh [extra schemathesis run options]
#
# Environment:
#   ARMCAL_BIN     the armcal binary (default: target/release/armcal, else target/debug/armcal)
#   SCHEMATHESIS   the schemathesis command (default: schemathesis on PATH)
#   CHECKS         checks to run (default: all)
#   EXCLUDE_CHECKS checks to skip (default: positive_data_acceptance,ignored_auth).
#                  positive_data_acceptance: the hand-written document declares few
#                  request schemas, so schemathesis takes any body as valid and flags
#                  every 422; drop it once the document has the request schemas.
#                  ignored_auth: its unauthenticated requests trip the auth-failure
#                  limit (10 per minute per address, then 429 even with a valid
#                  token), which leaves the rest of the run untested; the auth matrix
#                  is tested in tests/api/api.rs.
#   MAX_EXAMPLES   examples per operation (default: 30)
#   SEED           hypothesis seed (default: 1, so a run can be repeated)
#
# Install schemathesis with `pip install schemathesis` (4.x). Exits with schemathesis'
# status (non-zero when a check failed).
set -euo pipefail
cd "$(dirname "$0")/.."

bin=${ARMCAL_BIN:-}
if [ -z "$bin" ]; then
  for b in target/release/armcal target/debug/armcal; do
    if [ -x "$b" ]; then bin=$b; break; fi
  done
fi
if [ -z "$bin" ] || [ ! -x "$bin" ]; then
  echo "schemathesis.sh: no armcal binary; run 'cargo build --release' or set ARMCAL_BIN" >&2
  exit 2
fi
st=${SCHEMATHESIS:-schemathesis}
if ! command -v "$st" > /dev/null; then
  echo "schemathesis.sh: '$st' not found; pip install schemathesis, or set SCHEMATHESIS" >&2
  exit 2
fi

work=$(mktemp -d)
pid=
cleanup() {
  if [ -n "$pid" ]; then
    kill "$pid" 2> /dev/null || true
    wait "$pid" 2> /dev/null || true
  fi
  rm -rf "$work"
}
trap cleanup EXIT

"$bin" serve --listen 127.0.0.1:0 --data "$work/data" > "$work/stdout" 2> "$work/stderr" &
pid=$!

addr=
for _ in $(seq 1 600); do
  addr=$(sed -n 's|.* on http://\([^/]*\)/.*|\1|p' "$work/stdout" | head -n 1)
  if [ -n "$addr" ]; then break; fi
  if ! kill -0 "$pid" 2> /dev/null; then
    echo "schemathesis.sh: armcal serve exited:" >&2
    cat "$work/stderr" >&2
    exit 2
  fi
  sleep 0.1
done
if [ -z "$addr" ]; then
  echo "schemathesis.sh: armcal serve did not start listening within 60 s" >&2
  exit 2
fi
token=$(sed -n "s|.*admin token .*: \([^ ]*\)$|\1|p" "$work/stdout" | head -n 1)
if [ -z "$token" ]; then
  echo "schemathesis.sh: armcal serve printed no admin token" >&2
  exit 2
fi
echo "schemathesis.sh: $bin serving on $addr"

# Seed data so operations on {id} reach their handlers: session 1 captured and done,
# its solve 1 and calibration 1 (activated), a created session 2, a disabled schedule 1.
api() { # METHOD PATH [JSON]
  curl -sS -X "$1" -H "Authorization: Bearer $token" -H 'content-type: application/json' \
    ${3:+-d "$3"} "http://$addr/api/v1$2"
}
wait_for() { # PATH PATTERN
  for _ in $(seq 1 1200); do
    if api GET "$1" | grep -q "$2"; then return 0; fi
    sleep 0.1
  done
  echo "schemathesis.sh: seeding: $1 never matched $2" >&2
  exit 2
}
api POST /sessions '{"placements": 2, "poses_per_placement": 4, "test_poses": 1}' > /dev/null
api POST /sessions/1/start > /dev/null
wait_for /sessions/1 '"state":"done"'
api POST /solves '{"session_id": 1, "method": "ba"}' > /dev/null
wait_for /solves/1 '"calibration_id":1'
api POST /calibrations/1/activate > /dev/null
api POST /sessions '{"placements": 1, "poses_per_placement": 2}' > /dev/null
api POST /schedules '{"name": "seed", "cron": "0 2 * * *", "enabled": false}' > /dev/null
cat > "$work/schemathesis.toml" << TOML
[dictionaries.ids]
values = [1, 2]

[parameters]
"path.id" = { dictionary = "ids", probability = 0.5 }
"path.placement" = { dictionary = "ids", probability = 0.5 }
TOML
echo "schemathesis.sh: seeded; running schemathesis"

exclude=()
if [ -n "${EXCLUDE_CHECKS-positive_data_acceptance,ignored_auth}" ]; then
  exclude=(--exclude-checks "${EXCLUDE_CHECKS-positive_data_acceptance,ignored_auth}")
fi
rc=0
# From the temp directory: schemathesis keeps a cache in ./.schemathesis.
cd "$work"
"$st" --config-file "$work/schemathesis.toml" run "http://$addr/api/v1/openapi.json" \
  --url "http://$addr" \
  --header "Authorization: Bearer $token" \
  --checks "${CHECKS:-all}" \
  "${exclude[@]}" \
  --max-examples "${MAX_EXAMPLES:-30}" \
  --seed "${SEED:-1}" \
  --generation-database none \
  "$@" || rc=$?

if grep -q "internal error" "$work/stderr"; then
  echo "schemathesis.sh: internal errors the daemon logged:"
  grep "internal error" "$work/stderr" | sort | uniq -c | sort -rn | head -n 20
fi
if ! kill -0 "$pid" 2> /dev/null; then
  echo "schemathesis.sh: armcal serve died during the run:" >&2
  tail -n 20 "$work/stderr" >&2
  rc=1
fi
exit "$rc"
