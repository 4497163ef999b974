#!/usr/bin/env bash
# The CPU-default comparison of the baselines-and-ablations issue (3 seeds per method, the
# robustness runs), one run at a time, skipping every run whose results are already kept in
# assets/results/ (tools/keep_results.sh), so that sessions on fresh machines can share the work:
#   tools/campaign.sh            # run what is missing, in the order below, keeping each result
#   tools/campaign.sh --list     # say what is kept and what is missing
#   tools/campaign.sh RUN…       # only these runs of the plan (e.g. default-gcbc-p0.3)
# Every run is also evaluated on the reference's per-task one-task pairs (eval-pairs-pertask/).
# The −Recon and −GCIL ablations borrow the Play-LMP stage of a finished run of their seed when one is
# in runs/ (`calvin-train --lmp-from`), which saves its ≈ 30 min pretraining and ≈ 25 min labelling.
# Each training run takes its stage times from the CPU default (GCBC ≈ 15 min with its evaluation,
# DTAMP−LMP ≈ 65 min, DTAMP and its ablations ≈ 2 h each); the dataset is collected first when missing (≈ 6 min).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bin="${DTAMP_BIN:-target/release/dtamp}"
export OMP_WAIT_POLICY=PASSIVE

# run folder | calvin-train arguments (they name that folder) | extra `dtamp evaluate` agents on it
plan=()
for s in 0 1 2; do plan+=("default-gcbc-s$s|--method gcbc --run default-gcbc-s$s --seed $s|"); done
for s in 0 1 2; do
  plan+=("default-dtamp_no_lmp-s$s|--method dtamp_no_lmp --run default-dtamp_no_lmp-s$s --seed $s|")
done
for s in 0 1 2; do plan+=("default-s$s|--run default-s$s --seed $s|dtamp_replan dtamp_no_planner play_lmp"); done
# Robustness: `--random-action-prob p` collects calvin_data/default-p<p> and trains runs/default-p<p>.
for p in 0.3 0.5; do
  plan+=("default-gcbc-p$p|--method gcbc --run default-gcbc --random-action-prob $p --seed 0|replay")
done
for p in 0.3 0.5; do plan+=("default-p$p|--run default --random-action-prob $p --seed 0|dtamp_replan replay"); done
# The paper's Table 6 ablations.
for m in dtamp_no_recon dtamp_no_gcil; do
  for s in 0 1 2; do plan+=("default-$m-s$s|--method $m --run default-$m-s$s --seed $s|"); done
done

kept() { [ -f "assets/results/$1/eval/report.json" ]; }

if [ "${1:-}" = "--list" ]; then
  for entry in "${plan[@]}"; do
    run="${entry%%|*}"
    if kept "$run"; then echo "kept     $run"; else echo "missing  $run"; fi
  done
  exit 0
fi

[ -x "$bin" ] || { echo "$bin: not built (cargo build --release)" >&2; exit 1; }
lmp_steps="$(sed -n 's/^lmp_steps *= *\([0-9]*\).*/\1/p' configs/default.toml)"
only=" $* "
for want in "$@"; do
  printf '%s\n' "${plan[@]}" | grep -q "^$want|" || { echo "$want: not a run of the plan (--list)" >&2; exit 2; }
done
for entry in "${plan[@]}"; do
  IFS='|' read -r run args agents <<<"$entry"
  [ $# -gt 0 ] && [[ "$only" != *" $run "* ]] && continue
  kept "$run" && continue
  seed="$(sed -n 's/.*--seed \([0-9]*\).*/\1/p' <<<"$args")"
  resume=()
  [ -d "runs/$run/checkpoints" ] && resume=(--resume)
  # The ablations share the Play-LMP stage of a finished DTAMP-family run of their seed (--lmp-from).
  borrow=()
  if [[ "$args" == *"--method dtamp_no_"[rg]* ]]; then
    for src in "default-s$seed" "default-dtamp_no_recon-s$seed" "default-dtamp_no_gcil-s$seed"; do
      [ "$src" != "$run" ] && [ -d "runs/$src/checkpoints/lmp/step_$(printf %08d "$lmp_steps")" ] &&
        { borrow=(--lmp-from "runs/$src"); break; }
    done
  fi
  echo "== $run: calvin-train $args ${resume[*]} ${borrow[*]}"
  # shellcheck disable=SC2086 # $args is a list of words
  "$bin" calvin-train $args "${resume[@]}" "${borrow[@]}"
  for agent in $agents; do
    echo "== $run: evaluate --agent $agent"
    "$bin" evaluate --run "runs/$run" --agent "$agent" --seed "$seed"
  done
  # The reference's one-task protocol as well (2- and 3-task pairs are the same in both orders).
  echo "== $run: evaluate --pair-order per_task --tasks 1"
  "$bin" evaluate --run "runs/$run" --pair-order per_task --tasks 1 --seed "$seed"
  tools/keep_results.sh "runs/$run"
done
