#!/usr/bin/env bash
# The README's test command: installs what the tests need, then runs formatting, lints
# and the whole test suite. Safe to run again; each step skips what is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

step() { printf '\n== %s (%s)\n' "$*" "$(date +%T)"; }

step "toolchain"
cargo --version
if ! cargo fmt --version >/dev/null 2>&1 || ! cargo clippy --version >/dev/null 2>&1; then
  echo "cargo fmt and cargo clippy are required (rustup component add rustfmt clippy)" >&2
  exit 1
fi

if [ -x scripts/setup.sh ]; then
  step "setup (runtime libraries and models)"
  scripts/setup.sh
fi

# PyO3's build script (crates/py) uses the interpreter maturin built the package with, so
# the workspace's builds and setup's `maturin develop` agree on it.
if [ -x .venv/bin/python ]; then
  export PYO3_PYTHON="$(pwd)/.venv/bin/python"
fi

step "format"
cargo fmt --all -- --check

step "build (binaries the process tests start, and the tests)"
# One build for both: built alone, the binaries would resolve features without the
# dev-dependencies (criterion, proptest turn on features of shared crates), and the test
# step would build zerocopy, bitflags, itertools and everything above them — zenoh,
# tokenizers, most of the workspace — a second time.
cargo build --workspace --bins --tests

step "lint"
cargo clippy --workspace --all-targets -- -D warnings

step "python tests (crates/py/tests)"
# The cgfm Python package's own tests (scripts/setup.sh built and installed it). Exit
# code 5 is pytest's "collected no tests": a failure here, since the folder has tests.
pytest_rc=0
PYTHONPATH=crates/py/python .venv/bin/python -m pytest -q -p no:cacheprovider crates/py/tests || pytest_rc=$?
if [ "$pytest_rc" -eq 5 ]; then
  echo "pytest collected no tests in crates/py/tests" >&2
  exit 1
elif [ "$pytest_rc" -ne 0 ]; then
  exit "$pytest_rc"
fi

step "test"
if cargo nextest --version >/dev/null 2>&1; then
  cargo nextest run --workspace --no-fail-fast
  cargo test --workspace --doc
else
  cargo test --workspace --no-fail-fast
fi
step "done"
