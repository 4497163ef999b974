#!/usr/bin/env bash
# Copies the small, reproducible outputs of finished runs into assets/results/<run>/ so that they
# survive the machine: every evaluation report (report.json holds the per-rollout records that
# `dtamp compare` needs, report.md the summary), the run's config.toml, nn.toml, run.json (seed, borrowed LMP stage), timing.json and
# metrics.jsonl, and a provenance line (the code's commit: $DTAMP_COMMIT when the run's binary was
# built from another commit than HEAD; date; host). Checkpoints and data stay behind.
#   tools/keep_results.sh runs/default-gcbc-s0 runs/default-gcbc-s1 …
# Afterwards `dtamp compare assets/results/<run>/eval …` rebuilds any table from the kept records.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
[ $# -gt 0 ] || { echo "usage: $0 RUN_DIR..." >&2; exit 2; }
for run in "$@"; do
  [ -f "$run/config.toml" ] || { echo "$run: not a run folder (no config.toml)" >&2; exit 1; }
  dest="$root/assets/results/$(basename "$run")"
  mkdir -p "$dest"
  for f in config.toml nn.toml run.json timing.json metrics.jsonl; do
    [ -f "$run/$f" ] && cp "$run/$f" "$dest/$f"
  done
  n=0
  for report in "$run"/eval*/report.json; do
    [ -f "$report" ] || continue
    sub="$dest/$(basename "$(dirname "$report")")"
    mkdir -p "$sub"
    cp "$report" "$sub/report.json"
    [ -f "$(dirname "$report")/report.md" ] && cp "$(dirname "$report")/report.md" "$sub/report.md"
    n=$((n + 1))
  done
  printf 'code at commit %s, kept %s on %s\n' "${DTAMP_COMMIT:-$(git -C "$root" rev-parse --short HEAD)}" \
    "$(date -u +%FT%TZ)" \
    "$(hostname)" >"$dest/provenance.txt"
  echo "$run -> $dest ($n evaluation reports)"
done
