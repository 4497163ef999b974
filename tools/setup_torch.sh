#!/usr/bin/env bash
# Idempotent set-up of libtorch for Burn's `tch` backend. Fast (< 1 s) when already present.
#   - a virtualenv holding the PyPI wheel torch==2.9.0, the exact version tch 0.22 expects. PyPI only
#     has the CUDA build (~4 GB download, 6.7 GB on disk); its CUDA libraries are loaded even on CPU, so
#     the dependencies are needed (`--no-deps` does not work). The virtualenv lives in a per-user cache
#     (${DTAMP_CACHE:-~/.cache/dtamp}), shared by every clone on the machine, and .native/venv (git-ignored)
#     links to it, so a fresh clone (CI) does not download and unpack 4 GB again.
#   - a stable symlink .native/libtorch -> the wheel's torch/ folder, whatever the Python version.
# The build finds it through .cargo/config.toml (LIBTORCH) and build.rs (rpath to torch/lib), so no
# environment variable is needed afterwards.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
native="$root/.native"
torch_version="2.9.0"
cache="${DTAMP_CACHE:-$HOME/.cache/dtamp}"
venv="$cache/venv-torch-$torch_version"
link="$native/libtorch"

log() { printf '[setup_torch] %s\n' "$*"; }

installed_version() {
  [ -x "$venv/bin/python" ] || return 1
  "$venv/bin/python" - <<'PY' 2>/dev/null
import importlib.metadata as m
print(m.version("torch"))
PY
}

if [ "$(installed_version || true)" != "$torch_version" ]; then
  mkdir -p "$cache"
  [ -x "$venv/bin/python" ] || { log "creating $venv"; python3 -m venv "$venv"; }
  log "installing torch==$torch_version into $venv (large download, several minutes)"
  "$venv/bin/python" -m pip install -q "torch==$torch_version"
fi

mkdir -p "$native"
if [ "$(readlink "$native/venv" 2>/dev/null || true)" != "$venv" ]; then
  rm -rf "$native/venv"
  ln -sfn "$venv" "$native/venv"
fi
torch_dir="$("$venv/bin/python" - <<'PY'
import importlib.util, pathlib
print(pathlib.Path(importlib.util.find_spec("torch").origin).parent)
PY
)"
[ -e "$torch_dir/lib/libtorch_cpu.so" ] || { log "error: $torch_dir/lib/libtorch_cpu.so missing"; exit 1; }
if [ "$(readlink "$link" 2>/dev/null || true)" != "$torch_dir" ]; then
  ln -sfn "$torch_dir" "$link"
fi
log "libtorch ready ($link -> $torch_dir)"
