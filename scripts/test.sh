#!/usr/bin/env bash
# The whole test suite, from a clean checkout: sets up what the tests need, then runs them.
# README's test command and .ci/run both call exactly this.
set -euo pipefail
cd "$(dirname "$0")/.."

# Python interop clients (pymavlink) live in a local venv, created here, never by hand.
if [ -f tests/requirements.txt ]; then
  if [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
  fi
  .venv/bin/python -m pip install --quiet --disable-pip-version-check -r tests/requirements.txt
  export QUADPILOT_PYTHON="$PWD/.venv/bin/python"
fi

# Release build for everything: SITL flights are only meaningful (and fast) optimised.
cargo build --release --workspace --all-targets
cargo test --release --workspace --all-targets --no-fail-fast "$@"

# A clone stands on its own: the tests and benches that read maps, run again from a copy of the
# checkout that has nothing beside it (a user's clone has only itself). Skipped when the caller
# picked tests by name (`./scripts/test.sh some_test`).
if [ "$#" -eq 0 ]; then
  echo "== the map-reading tests and benches, from a copy of the checkout with no siblings"
  repo="$PWD"
  alone="$(mktemp -d)"
  # The copy's builds of the workspace crates land in the checkout's target directory with the
  # copy's path compiled in (env!("CARGO_MANIFEST_DIR")) and newer than the checkout's sources,
  # so cargo would take them as fresh here and the next run's tests would look in the deleted
  # copy. On the way out (pass or fail), make the checkout's crates newer again.
  trap 'rm -rf "$alone"; touch "$repo/src/lib.rs" "$repo/sitl/src/lib.rs" "$repo/wire/src/lib.rs"' EXIT
  mkdir "$alone/quadpilot"
  if git rev-parse --is-inside-work-tree >/dev/null 2>&1; then
    git ls-files -z --cached --others --exclude-standard |
      (cd "$repo" && xargs -0 cp --parents -t "$alone/quadpilot" 2>/dev/null || true)
  else
    tar -C "$repo" --exclude=./target --exclude=./.venv -cf - . | tar -C "$alone/quadpilot" -xf -
  fi
  # The copy builds into the checkout's target directory, so only the workspace crates build again.
  (cd "$alone/quadpilot" &&
    CARGO_TARGET_DIR="$repo/target" cargo test --release -p quadpilot --no-fail-fast \
      --lib --test cli --test planner --test self_contained &&
    CARGO_TARGET_DIR="$repo/target" cargo bench -p quadpilot --bench planner -- --test)
fi
