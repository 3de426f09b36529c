#!/usr/bin/env sh
# Set-up on a fresh machine with python3 and pip: a virtual environment in .venv with uv, every
# dependency at the version in uv.lock, and `just` (from PyPI's rust-just) inside it.
set -eu
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/uv ]; then
    python3 -m venv .venv
    .venv/bin/python -m pip install --quiet --disable-pip-version-check "uv==0.13.*"
fi
UV_PROJECT_ENVIRONMENT=.venv .venv/bin/uv sync --locked --quiet
# Rerun usage analytics off for this user (the viewer sends them; saving files does not).
.venv/bin/rerun analytics disable >/dev/null 2>&1 || true

# Chromium for the browser checks of Rerun's web viewer (tests/test_browser.py, `mason shots`),
# where apt is there and we may use it; without it those checks are skipped and say why.
if ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; } >/dev/null 2>&1 \
        || echo "setup: could not install chromium: the browser checks will be skipped" >&2
fi
