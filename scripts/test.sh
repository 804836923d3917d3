#!/usr/bin/env bash
# The whole test suite, from a fresh checkout: installs what the tests need when it is
# missing (the Debian packages of .ci/apt-packages, as root; the dashboard test's npm
# packages), then runs every test target with the Franka driver built in, so its tests
# share the one test build. Extra arguments go to `cargo test` (e.g. `-- --nocapture`).
# Examples are not built here: `cargo clippy --all-targets` checks them.
set -euo pipefail
cd "$(dirname "$0")/.."

if command -v dpkg >/dev/null; then
  missing=()
  while read -r pkg; do
    [ -n "$pkg" ] && ! dpkg -s "$pkg" >/dev/null 2>&1 && missing+=("$pkg")
  done < .ci/apt-packages
  if [ ${#missing[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ]; then
      apt-get update -qq
      apt-get install -y -qq --no-install-recommends "${missing[@]}"
    else
      echo "the tests need these Debian packages: sudo apt-get install ${missing[*]}" >&2
      exit 1
    fi
  fi
fi

# The dashboard test drives Chromium through playwright-core and type-checks the
# dashboard's modules with TypeScript.
if [ ! -d tests/dashboard/node_modules ] ||
  [ tests/dashboard/package-lock.json -nt tests/dashboard/node_modules ]; then
  npm ci --prefix tests/dashboard --no-audit --no-fund
fi

if [ $# -gt 0 ]; then
  exec cargo test --lib --bins --tests --benches --features franka "$@"
fi
# The Franka tests (the driver against its fake controller, 1 kHz over loopback UDP) run
# in an invocation of their own: beside the other hardware tests (the UR fakes, the
# simulated cells) the fake's exchange loses cycles and motions end short of their
# target, reproducibly on a 2-core machine whose cores are mostly idle, while alone
# they pass. The cause is not understood yet (see RELIABILITY.md).
cargo test --lib --bins --tests --benches --features franka -- --skip franka::
cargo test --lib --test hardware --features franka franka::
