#!/usr/bin/env bash
# Idempotent set-up of the native pieces dtamp needs. Fast (< 1 s) when everything is present.
#   - Debian packages: libosmesa6-dev (offscreen GL), libhdf5-dev + pkg-config (HDF5 store)
#   - MuJoCo 3.17.0 shared library, taken from the PyPI `mujoco==3.17.0` wheel into .native/mujoco/
# The build finds the library through .cargo/config.toml (MUJOCO_DYNAMIC_LINK_DIR) and build.rs (rpath),
# so no environment variable is needed afterwards.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
native="$root/.native"
mujoco_version="3.17.0"
mujoco_dir="$native/mujoco"

log() { printf '[setup] %s\n' "$*"; }

need_apt=()
for pkg in libosmesa6-dev libhdf5-dev pkg-config; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  log "installing Debian packages: ${need_apt[*]}"
  sudo_cmd=""
  [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
  $sudo_cmd apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

if [ ! -e "$mujoco_dir/libmujoco.so.$mujoco_version" ]; then
  log "fetching MuJoCo $mujoco_version from the PyPI wheel"
  tmp="$(mktemp -d)"
  trap 'rm -rf "$tmp"' EXIT
  python3 -m pip download -q --no-deps --only-binary=:all: --platform manylinux_2_28_x86_64 \
    --python-version 3.11 -d "$tmp" "mujoco==$mujoco_version"
  wheel="$(ls "$tmp"/mujoco-*.whl)"
  python3 - "$wheel" "$tmp/x" <<'PY'
import sys, zipfile
with zipfile.ZipFile(sys.argv[1]) as z:
    for n in z.namelist():
        if n.startswith("mujoco/libmujoco.so"):
            z.extract(n, sys.argv[2])
PY
  mkdir -p "$mujoco_dir.tmp"
  cp "$tmp/x/mujoco/libmujoco.so.$mujoco_version" "$mujoco_dir.tmp/"
  ln -sf "libmujoco.so.$mujoco_version" "$mujoco_dir.tmp/libmujoco.so"
  rm -rf "$mujoco_dir"
  mv "$mujoco_dir.tmp" "$mujoco_dir"
fi
log "native pieces ready ($mujoco_dir)"

# libtorch for the neural networks (Burn's tch backend).
bash "$root/tools/setup_torch.sh"
