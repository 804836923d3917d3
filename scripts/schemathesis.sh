#!/usr/bin/env bash
# Runs schemathesis against `armcal serve` on the simulated cell, twice: first with auth
# on, then with --no-auth. Each run starts the daemon on a free loopback port with a
# temp data directory, seeds a few records, points schemathesis at the OpenAPI document
# the server serves (/api/v1/openapi.json, whatever it contains) with every check, then
# stops the daemon and prints the daemon's logged internal errors (the causes of any
# 5xx). RELIABILITY.md ("schemathesis") has the last result.
#
#   scripts/schemathesis.sh [extra schemathesis run options]
#
# With auth the script takes the admin token the daemon prints on first start and sends
# it with every request. schemathesis' ignored_auth check also sends requests without
# it and with a wrong one; at the default `[server] auth_failure_limit` (10 a minute per
# address) those probes lock the address out and most later requests get 429, so the
# daemon is started with ARMCAL__SERVER__AUTH_FAILURE_LIMIT raised (AUTH_FAILURE_LIMIT).
# The --no-auth run skips ignored_auth: in that mode every caller is admin by design,
# while the document states the token the daemon asks for in production.
#
# Environment:
#   ARMCAL_BIN         the armcal binary (default: target/release/armcal, else target/debug/armcal)
#   SCHEMATHESIS       the schemathesis command (default: schemathesis on PATH)
#   CHECKS             checks to run (default: all)
#   EXCLUDE_CHECKS     checks to skip in both runs (default: none)
#   MAX_EXAMPLES       examples per operation (default: 30)
#   SEED               hypothesis seed (default: 1, so a run can be repeated)
#   AUTH_FAILURE_LIMIT the daemon's auth-failure limit in the auth run (default: 1000000)
#   MODES              which runs, in order (default: "auth no-auth")
#   SEED_TIMEOUT_S     how long seeding may wait for the capture and the solve (default:
#                      900; a debug binary renders and detects 1920x1080 frames slowly)
#
# Install schemathesis with `pip install schemathesis` (4.x). Exits non-zero when a
# check failed in either run or the daemon died.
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
bin=$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")
st=${SCHEMATHESIS:-schemathesis}
if ! command -v "$st" > /dev/null; then
  echo "schemathesis.sh: '$st' not found; pip install schemathesis, or set SCHEMATHESIS" >&2
  exit 2
fi

work=$(mktemp -d)
pid=
stop_daemon() {
  if [ -n "$pid" ]; then
    kill "$pid" 2> /dev/null || true
    wait "$pid" 2> /dev/null || true
    pid=
  fi
}
cleanup() {
  stop_daemon
  rm -rf "$work"
}
trap cleanup EXIT

# run_one auth|no-auth: one daemon, seeded, one schemathesis run; its status. (Called
# in an `||` list, where `set -e` does not apply, so every failure returns explicitly.)
run_one() {
  local mode=$1 dir=$work/$1
  mkdir -p "$dir"
  local flags=() exclude=${EXCLUDE_CHECKS:-}
  if [ "$mode" = no-auth ]; then
    flags=(--no-auth)
    exclude=${exclude:+$exclude,}ignored_auth
  fi
  ARMCAL__SERVER__AUTH_FAILURE_LIMIT=${AUTH_FAILURE_LIMIT:-1000000} \
    "$bin" serve --listen 127.0.0.1:0 --data "$dir/data" "${flags[@]}" \
    > "$dir/stdout" 2> "$dir/stderr" &
  pid=$!

  local addr=
  for _ in $(seq 1 600); do
    addr=$(sed -n 's|.* on http://\([^/]*\)/.*|\1|p' "$dir/stdout" | head -n 1)
    if [ -n "$addr" ]; then break; fi
    if ! kill -0 "$pid" 2> /dev/null; then
      echo "schemathesis.sh: armcal serve exited:" >&2
      cat "$dir/stderr" >&2
      return 2
    fi
    sleep 0.1
  done
  if [ -z "$addr" ]; then
    echo "schemathesis.sh: armcal serve did not start listening within 60 s" >&2
    return 2
  fi
  local token= auth=()
  if [ "$mode" = auth ]; then
    token=$(sed -n "s|.*admin token .*: \([^ ]*\)$|\1|p" "$dir/stdout" | head -n 1)
    if [ -z "$token" ]; then
      echo "schemathesis.sh: armcal serve printed no admin token" >&2
      return 2
    fi
    auth=(-H "Authorization: Bearer $token")
  fi
  echo "schemathesis.sh: [$mode] $bin serving on $addr"

  # Seed data so operations on {id} reach their handlers: session 1 captured and done,
  # its solve 1 and calibration 1 (activated), a created session 2, a disabled schedule 1.
  api() { # METHOD PATH [JSON]
    curl -sS -X "$1" "${auth[@]}" -H 'content-type: application/json' \
      ${3:+-d "$3"} "http://$addr/api/v1$2"
  }
  wait_for() { # PATH PATTERN
    for _ in $(seq 1 $((${SEED_TIMEOUT_S:-900} * 2))); do
      if api GET "$1" | grep -q "$2"; then return 0; fi
      sleep 0.5
    done
    echo "schemathesis.sh: seeding: $1 did not match $2 within ${SEED_TIMEOUT_S:-900} s" >&2
    return 2
  }
  api POST /sessions '{"placements": 2, "poses_per_placement": 4, "test_poses": 1}' > /dev/null
  api POST /sessions/1/start > /dev/null
  wait_for /sessions/1 '"state":"done"' || return 2
  api POST /solves '{"session_id": 1, "method": "ba"}' > /dev/null
  wait_for /solves/1 '"calibration_id":1' || return 2
  api POST /calibrations/1/activate > /dev/null
  api POST /sessions '{"placements": 1, "poses_per_placement": 2}' > /dev/null
  api POST /schedules '{"name": "seed", "cron": "0 2 * * *", "enabled": false}' > /dev/null
  cat > "$dir/schemathesis.toml" << TOML
[dictionaries.ids]
values = [1, 2]

[parameters]
"path.id" = { dictionary = "ids", probability = 0.5 }
"path.placement" = { dictionary = "ids", probability = 0.5 }
TOML
  echo "schemathesis.sh: [$mode] seeded; running schemathesis"

  local args=() rc=0 start=$SECONDS
  if [ -n "$exclude" ]; then args+=(--exclude-checks "$exclude"); fi
  if [ -n "$token" ]; then args+=(--header "Authorization: Bearer $token"); fi
  # From the run's directory: schemathesis keeps a cache in ./.schemathesis.
  (cd "$dir" && "$st" --config-file "$dir/schemathesis.toml" run \
    "http://$addr/api/v1/openapi.json" \
    --url "http://$addr" \
    --checks "${CHECKS:-all}" \
    "${args[@]}" \
    --max-examples "${MAX_EXAMPLES:-30}" \
    --seed "${SEED:-1}" \
    --generation-database none \
    "${extra[@]}") || rc=$?
  echo "schemathesis.sh: [$mode] schemathesis exited $rc after $((SECONDS - start)) s"

  if grep -q "internal error" "$dir/stderr"; then
    echo "schemathesis.sh: [$mode] internal errors the daemon logged:"
    grep "internal error" "$dir/stderr" | sort | uniq -c | sort -rn | head -n 20
  fi
  if ! kill -0 "$pid" 2> /dev/null; then
    echo "schemathesis.sh: [$mode] armcal serve died during the run:" >&2
    tail -n 20 "$dir/stderr" >&2
    rc=1
  fi
  stop_daemon
  return "$rc"
}

extra=("$@")
status=0
for mode in ${MODES:-auth no-auth}; do
  case $mode in
    auth | no-auth) ;;
    *)
      echo "schemathesis.sh: unknown mode '$mode' in MODES (auth, no-auth)" >&2
      exit 2
      ;;
  esac
  run_one "$mode" || status=1
  stop_daemon
done
exit "$status"
