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
