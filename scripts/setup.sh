#!/usr/bin/env bash
# Installs what a fresh Debian 12 machine lacks for building and testing sd360. Idempotent: it only
# installs what is missing, so running it on a warm machine costs seconds.
set -euo pipefail
cd "$(dirname "$0")/.."

apt_packages=()
# Lavapipe (Vulkan on the CPU) for the headless GPU tests.
for p in mesa-vulkan-drivers libvulkan1; do
  dpkg -s "$p" >/dev/null 2>&1 || apt_packages+=("$p")
done
python3 -c "import venv, ensurepip" >/dev/null 2>&1 || apt_packages+=(python3-venv)
if [ ${#apt_packages[@]} -gt 0 ]; then
  echo "setup: apt-get install ${apt_packages[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -q
  apt-get install -y -q --no-install-recommends "${apt_packages[@]}"
fi

command -v cargo >/dev/null || { echo "setup: cargo (Rust) is required" >&2; exit 1; }

# Python venv for the PyTorch side and the third-party reader tests; reinstalled when the pinned
# requirements change.
req=python-export/requirements.txt
stamp=.venv/.requirements.sha256
want=$(sha256sum "$req" | cut -d' ' -f1)
if [ ! -x .venv/bin/python ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup: creating .venv from $req (torch is a large download the first time)"
  python3 -m venv .venv
  .venv/bin/pip install -q --upgrade pip
  .venv/bin/pip install -q -r "$req"
  echo "$want" > "$stamp"
fi
