#!/usr/bin/env bash
# Installs what a fresh Debian 12 machine lacks to build and test the testbed software:
# clang and libclang (the OpenCV bindings are generated with them), OpenCV 4.6 with contrib,
# fontconfig and a font (plot labels), the packaging and deployment tests' tools (binutils'
# strip, systemd-analyze, mmdebstrap for the scratch Debian root, ssh and sshd for the deploy
# test), Slurm and munge for the single-node cluster of the campaign test, the Rust components
# the checks use, and pymavlink in a virtual environment under
# target/ (a test sets parameters with it, as a third-party ground station would).
# Idempotent and quick when everything is present.
set -euo pipefail

packages=(clang libclang-dev libopencv-dev pkg-config libfontconfig1-dev libfreetype-dev fonts-dejavu-core
    python3-venv binutils systemd mmdebstrap openssh-client openssh-server slurm-wlm munge)
missing=()
for p in "${packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "setup: installing ${missing[*]}" >&2
    sudo=""
    [ "$(id -u)" -eq 0 ] || sudo="sudo"
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${missing[@]}" >/dev/null
fi

if ! command -v cargo >/dev/null 2>&1; then
    echo "setup: cargo not found; install the Rust toolchain (rustup) first" >&2
    exit 1
fi
for component in clippy rustfmt; do
    if ! cargo "${component/rustfmt/fmt}" --version >/dev/null 2>&1; then
        rustup component add "$component"
    fi
done
if ! cargo nextest --version >/dev/null 2>&1; then
    echo "setup: installing cargo-nextest" >&2
    cargo install --locked cargo-nextest
fi

# pymavlink for the parameter protocol's interoperability test (sim-backend/tests/realtime_params.rs).
venv="$(dirname "$0")/../target/pymavlink"
if ! "$venv/bin/python3" -c "import pymavlink" >/dev/null 2>&1; then
    echo "setup: installing pymavlink into $venv" >&2
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q pymavlink==2.4.50
fi
