#!/usr/bin/env bash
# Idempotent set-up of libtorch for the Burn `tch` backend. Fast (< 1 s) when already present.
#   - a virtualenv .native/venv (git-ignored) holding the PyPI wheel torch==2.9.0, the exact version
#     tch 0.22 expects. PyPI only has the CUDA build (~4 GB download, 6.7 GB on disk); its CUDA
#     libraries are loaded even on CPU, so the dependencies are needed (`--no-deps` does not work).
#   - a stable symlink .native/libtorch -> the wheel's torch/ folder, whatever the Python version.
# The build finds it through .cargo/config.toml (LIBTORCH) and build.rs (rpath to torch/lib), so no
# environment variable is needed afterwards.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
native="$root/.native"
venv="$native/venv"
link="$native/libtorch"
torch_version="2.9.0"

log() { printf '[setup_torch] %s\n' "$*"; }

installed_version() {
  [ -x "$venv/bin/python" ] || return 1
  "$venv/bin/python" - <<'PY' 2>/dev/null
import importlib.metadata as m
print(m.version("torch"))
PY
}

if [ "$(installed_version || true)" != "$torch_version" ]; then
  mkdir -p "$native"
  [ -x "$venv/bin/python" ] || { log "creating $venv"; python3 -m venv "$venv"; }
  log "installing torch==$torch_version into $venv (large download, several minutes)"
  "$venv/bin/pip" install -q "torch==$torch_version"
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
