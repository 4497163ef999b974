#!/usr/bin/env bash
# Fault injection, end to end, against a release binary (docs/design.md, "Faults").
#
# Re-tries every fault that the 175-try fault-injection run of 2026-12 found (its Panics, Silently
# wrong, Work lost and Errors-that-come-too-late bullets, plus kill -9 in the middle of `collect` and
# of a training stage, then --resume), each as a user would: a command line, a config file with one
# bad value, a damaged dataset, a second process, a read-only folder. Each try is classified as
#
#   clear error     non-zero exit, the message names the file / field / value, nothing was broken or
#                   written wrongly (and it came before the work, where the fault was a late error)
#   recovered       the command succeeded and its result is the correct one (compared with a clean run)
#   silently wrong  exit 0 (or a result) where the input should have been refused, or a wrong result
#   panic           exit 101, a signal, "panicked at" in the output, or a hang killed by the time limit
#   lost work       finished work thrown away or damaged (another writer's, an error after the work)
#
# plus "unexpected error" (an error where a result was expected, or one that does not name the fault),
# which is listed below the table. One line per try is printed; the summary table
# `| faults tried | clear error | recovered | silently wrong | panic | lost |` and every try's line go to
# $FAULT_DIR/faults.md. The exit status is non-zero when any try is silently wrong, panics, loses work
# or ends in an unexpected error.
#
# Usage:  tools/fault_injection.sh            (from the repository root, after `cargo build --release`)
# Environment:
#   DTAMP_BIN  the binary under test (default target/release/dtamp)
#   FAULT_DIR  the scratch folder (default: a new `mktemp -d`); every command runs in $FAULT_DIR/work
#   FAULT_PY   a Python with h5py, to write NaN / Inf into an episode and to compare HDF5 files by content
#              (default: python3 if it has h5py, else a venv in /tmp/dtamp-faults-venv, made with pip
#              when missing; without one, the NaN tries are reported as not run and files are compared
#              byte for byte)
#
# Everything is tiny (configs/tiny.toml: 16 px images, a few hundred frames, a dozen updates): the
# whole script takes one to two minutes on 2 cores. Commands run one at a time with OMP_NUM_THREADS=1,
# except where a fault *is* a second process (two collectors, two trainers, two evaluations).
# Read-only folders are made with a read-only bind mount in a private mount namespace
# (`unshare -m`, root only), which root cannot write through either (chmod does not stop root); the
# mount disappears with the command. Nothing outside $FAULT_DIR (and the venv above) is written.

set -u -o pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
BIN=${DTAMP_BIN:-$REPO/target/release/dtamp}
[[ $BIN == /* ]] || BIN=$PWD/$BIN
[[ -x $BIN ]] || { echo "no executable dtamp at $BIN (set DTAMP_BIN)" >&2; exit 2; }
FAULT_DIR=${FAULT_DIR:-$(mktemp -d /tmp/dtamp-faults.XXXXXX)}
mkdir -p "$FAULT_DIR"
FAULT_DIR=$(cd "$FAULT_DIR" && pwd)
W=$FAULT_DIR/work      # the working directory of every command (tiny.toml's dataset path is relative)
LOGS=$FAULT_DIR/logs   # one log per command
CFG=$FAULT_DIR/cfg     # the config variants
rm -rf "$W" "$LOGS" "$CFG"
mkdir -p "$W" "$LOGS" "$CFG"
export OMP_NUM_THREADS=1
T_START=$(date +%s.%N)

# ---------------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------------

now() { date +%s.%N; }
secs() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }
gt() { awk -v a="$1" -v b="$2" 'BEGIN { exit !(a > b) }'; }

# The Python with h5py (see FAULT_PY above); PY stays empty when none can be had.
PY=${FAULT_PY:-}
if [[ -z $PY ]]; then
  for c in python3 /tmp/dtamp-faults-venv/bin/python; do
    if command -v "$c" >/dev/null && "$c" -c 'import h5py' 2>/dev/null; then PY=$c; break; fi
  done
fi
if [[ -z $PY ]] && command -v python3 >/dev/null; then
  echo "(making /tmp/dtamp-faults-venv with h5py for the NaN tries)"
  if python3 -m venv /tmp/dtamp-faults-venv >/dev/null 2>&1 &&
    /tmp/dtamp-faults-venv/bin/pip install -q h5py >/dev/null 2>&1; then
    PY=/tmp/dtamp-faults-venv/bin/python
  fi
fi
if [[ -n $PY ]]; then
  # h5poke FILE DATASET ROW COLUMN VALUE: one element of a 2-d HDF5 dataset set in place (nan, inf, -inf).
  cat >"$FAULT_DIR/h5poke.py" <<'EOF'
import h5py, sys
f, d, i, j, v = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
with h5py.File(f, "r+") as h:
    x = h[d][()]
    x[i, j] = v
    h[d][...] = x
EOF
  # h5sum FILE: one line per attribute and dataset (name, dtype, shape, md5 of the values).
  cat >"$FAULT_DIR/h5sum.py" <<'EOF'
import h5py, hashlib, sys, numpy as np
def h(x):
    a = np.asarray(x)
    return hashlib.md5(a.tobytes() if a.dtype != object else repr(a.tolist()).encode()).hexdigest()[:12]
with h5py.File(sys.argv[1], "r") as f:
    out = [f"/@{k}={h(a)}" for k, a in sorted(f.attrs.items())]
    def visit(name, obj):
        out.extend(f"{name}@{k}={h(a)}" for k, a in sorted(obj.attrs.items()))
        if isinstance(obj, h5py.Dataset):
            out.append(f"{name} {obj.dtype} {obj.shape} {h(obj[()])}")
    f.visititems(visit)
    print("\n".join(out))
EOF
fi
h5poke() { "$PY" "$FAULT_DIR/h5poke.py" "$@"; }

# Read-only bind mounts need a private mount namespace (root).
RO_OK=0
mkdir -p "$FAULT_DIR/ro-probe"
if unshare -m bash -c 'mount --bind -o ro "$0" "$0" && ! touch "$0/x" 2>/dev/null' "$FAULT_DIR/ro-probe" 2>/dev/null; then
  RO_OK=1
fi
# ro DIR CMD...: CMD with DIR mounted read-only (for itself only).
RO=(unshare -m bash -c 'mount --bind -o ro "$0" "$0" && exec "$@"')

# Results: parallel arrays, one entry per try (or per try not run).
R_ID=() R_FAULT=() R_STATUS=() R_DETAIL=()
record() { # record ID "FAULT" STATUS "DETAIL"
  R_ID+=("$1") R_FAULT+=("$2") R_STATUS+=("$3") R_DETAIL+=("$4")
  printf '%-4s %-15s %s — %s\n' "$1" "[$3]" "$2" "$4"
}
not_run() { record "$1" "$2" "not run" "$3"; }

# run ID LIMIT CMD...: CMD in $W under a time limit (SIGKILL after LIMIT s); sets RC, EL (seconds),
# LIMIT and LOG (stdout and stderr together).
run() {
  local id=$1
  LIMIT=$2
  shift 2
  LOG=$LOGS/$id.log
  local t0
  t0=$(now)
  (cd "$W" && exec timeout -s KILL "$LIMIT" "$@") >"$LOG" 2>&1
  RC=$?
  EL=$(secs "$t0" "$(now)")
}

# The message to quote: the first line of the output that says "error", else its last line.
msg() {
  local m
  m=$(grep -m1 -i 'error' "$LOG" || tail -n1 "$LOG")
  m=${m//|/\\|}
  echo "${m:0:220}"
}

# crashed: succeeds (printing why) when the last command panicked, died of a signal or hung.
crashed() {
  if ((RC == 137)) && ! gt "$LIMIT" "$EL"; then
    echo "hung: no result within ${LIMIT} s, killed"
  elif ((RC == 101)) || grep -q 'panicked at' "$LOG"; then
    echo "exit $RC: $(grep -m1 'panicked at' "$LOG" | cut -c1-200)"
  elif ((RC > 128)); then
    echo "killed by signal $((RC - 128))"
  else
    return 1
  fi
}

# expect_error ID "FAULT" PATTERN MAXSEC HARM [NOTE]: the fault must end in a non-zero exit whose
# output matches the extended regex PATTERN, within MAXSEC seconds (before the work), and HARM (the
# caller's checks of what was written; "" when all is well, else "STATUS|what") must be empty. NOTE
# is added to the line of a clear error (what else was checked).
expect_error() {
  local id=$1 fault=$2 pat=$3 maxsec=$4 harm=$5 note=${6:-} why hit
  if why=$(crashed); then
    record "$id" "$fault" panic "$why"
  elif ((RC == 0)); then
    record "$id" "$fault" "silently wrong" "accepted: exit 0 in ${EL} s${harm:+; ${harm#*|}}"
  elif [[ -n $harm ]]; then
    record "$id" "$fault" "${harm%%|*}" "${harm#*|} (exit $RC: $(msg))"
  elif ! grep -Eq -- "$pat" "$LOG"; then
    record "$id" "$fault" "unexpected error" "exit $RC, the message does not name the fault (/$pat/): $(msg)"
  elif gt "$EL" "$maxsec"; then
    record "$id" "$fault" "lost work" "refused only after ${EL} s (> ${maxsec} s): $(msg)"
  else
    # The message, and the line that names the fault where that is another one.
    hit=$(grep -m1 -E -- "$pat" "$LOG" | cut -c1-200)
    hit=${hit//|/\\|}
    [[ $(msg) == *"$hit"* ]] && hit=""
    record "$id" "$fault" "clear error" "exit $RC in ${EL} s: $(msg)${hit:+ … $hit}${note:+; $note}"
  fi
}

# expect_ok ID "FAULT" PROBLEM "WHAT": the command must succeed and PROBLEM (the caller's comparison
# with the correct result; "" when equal, else "STATUS|what differs") must be empty. WHAT says what
# was compared.
expect_ok() {
  local id=$1 fault=$2 problem=$3 what=$4 why
  if why=$(crashed); then
    record "$id" "$fault" panic "$why"
  elif ((RC != 0)); then
    record "$id" "$fault" "unexpected error" "exit $RC in ${EL} s where a result was expected: $(msg)"
  elif [[ -n $problem ]]; then
    record "$id" "$fault" "${problem%%|*}" "${problem#*|}"
  else
    record "$id" "$fault" recovered "exit 0 in ${EL} s; $what"
  fi
}

# The regular files under DIR (none when it is missing), relative, one a line.
files_in() { [[ -e $1 ]] && (cd "$1" && find . -type f | sort); }
# nothing_in DIR: "" when DIR is missing or holds no file (an empty folder is harmless).
nothing_in() {
  local f
  f=$(files_in "$W/$1" | head -3 | tr '\n' ' ')
  [[ -z $f ]] || echo "silently wrong|wrote $1: $f"
}
# snapshot DIR: md5 of every file under DIR (to check that a refused command left it alone).
snapshot() { (cd "$W/$1" && find . -type f ! -name .lock -print0 | sort -z | xargs -0 -r md5sum); }
# unchanged DIR SNAPFILE STATUS: "" when DIR still matches SNAPFILE.
unchanged() { diff -q "$2" <(snapshot "$1") >/dev/null || echo "${3:-silently wrong}|$1 was changed"; }

# same_h5 A B: the two HDF5 files hold the same attributes and data.
same_h5() {
  if [[ -n $PY ]]; then
    diff -q <("$PY" "$FAULT_DIR/h5sum.py" "$1" 2>&1) <("$PY" "$FAULT_DIR/h5sum.py" "$2" 2>&1) >/dev/null
  else
    cmp -s "$1" "$2"
  fi
}
# same_dataset A B: "" when the dataset folders A and B hold the same index and episodes.
same_dataset() {
  local a=$W/$1 b=$W/$2 f n=0
  [[ -f $b/dataset.h5 ]] || { echo "$2 has no dataset.h5"; return; }
  for f in "$a"/dataset.h5 "$a"/episode_*.h5; do
    n=$((n + 1))
    [[ -f $b/$(basename "$f") ]] || { echo "$2 lacks $(basename "$f")"; return; }
    same_h5 "$f" "$b/$(basename "$f")" || { echo "$2/$(basename "$f") differs from $1's"; return; }
  done
  local extra
  extra=$(comm -13 <(cd "$a" && ls episode_*.h5 | sort) <(cd "$b" && ls episode_*.h5 | sort) | head -3 | tr '\n' ' ')
  [[ -z $extra ]] || echo "$2 has extra episodes: $extra"
}
# losses METRICS: every row of a metrics.jsonl without its timings (the losses, stage by stage).
losses() {
  python3 -c '
import json, sys
for line in open(sys.argv[1]):
    r = json.loads(line)
    r.pop("time_s", None); r.pop("wait_fraction", None)
    print(json.dumps(r, sort_keys=True))' "$W/$1" 2>&1
}
# rollouts REPORT: each rollout of an evaluation report (start, success, steps, completed tasks).
rollouts() {
  python3 -c '
import json, sys
r = json.load(open(sys.argv[1]))
for x in r["rollouts"]:
    print(x["start"], x["success"], x["steps"], x["completed"], x.get("error"))' "$W/$1" 2>&1
}
# wait_for COND_CMD SECONDS: polls COND_CMD every 50 ms.
wait_for() {
  local i
  for ((i = 0; i < $2 * 20; i++)); do eval "$1" && return 0; sleep 0.05; done
  return 1
}
episodes_in() { find "$W/$1" -maxdepth 1 -name 'episode_*.h5' 2>/dev/null | wc -l; }

# variant NAME SED: configs/tiny.toml edited by SED into $CFG/NAME.toml (refused if SED changed nothing).
TINY=$CFG/tiny.toml
cp "$REPO/configs/tiny.toml" "$TINY"
variant() {
  sed -e "$2" "$TINY" >"$CFG/$1.toml"
  if cmp -s "$TINY" "$CFG/$1.toml"; then echo "variant $1: '$2' changed nothing in tiny.toml" >&2; exit 2; fi
}
C_SEC='/^\[collect\]/,/^\[train\]/' # the [collect] section (its static_size, not [render]'s)
dataset_at() { echo "s#^dataset = .*#dataset = \"$1\"#"; }

echo "binary: $BIN"
echo "scratch: $FAULT_DIR"
echo

# ---------------------------------------------------------------------------------------------------
# Fixtures (made once, copied where a try would damage them)
# ---------------------------------------------------------------------------------------------------
# runs/tiny + calvin_data/tiny: configs/tiny.toml from the command line (16 px, 300 + 600 frames,
# seed 0). This is also the try of "the shipped tiny.toml cannot train from the command line".
run L4 300 "$BIN" calvin-train --config "$TINY" --out runs
p=""
[[ -f $W/runs/tiny/eval/report.json ]] || p="lost work|no runs/tiny/eval/report.json"
[[ -z $p && -f $W/runs/tiny/skills.bin ]] || p=${p:-"silently wrong|no runs/tiny/skills.bin"}
grep -q '"static_size": 16' "$W/calvin_data/tiny/collect.json" 2>/dev/null || p=${p:-"silently wrong|calvin_data/tiny is not 16 px"}
[[ ! -e $W/runs/tiny/.lock ]] || p=${p:-"silently wrong|runs/tiny/.lock left behind"}
expect_ok L4 "shipped configs/tiny.toml trains from the command line" "$p" \
  "collected 16 px images, trained, evaluated; labels in runs/tiny/skills.bin; no lock left"
[[ -f $W/runs/tiny/eval/report.json ]] || { echo "the tiny run could not be made: stopping" >&2; exit 2; }

variant s64 "${C_SEC}s/^static_size = 16/static_size = 64/"
variant ep100 's/^episode_frames = 300/episode_frames = 100/'
fixture() { # fixture ID CMD...: a command whose success later tries need
  run "$1" 300 "${@:2}"
  ((RC == 0)) || { echo "fixture $1 failed (exit $RC, $LOG): stopping" >&2; exit 2; }
}
fixture fx-data64 "$BIN" collect --config "$CFG/s64.toml" --frames 300 --validation-frames 300 --out data64
fixture fx-small "$BIN" collect --config "$TINY" --frames 300 --validation-frames 300 --out small
fixture fx-multi "$BIN" collect --config "$CFG/ep100.toml" --frames 600 --validation-frames 300 --out multi
fixture fx-kbase "$BIN" collect --config "$CFG/ep100.toml" --frames 1500 --validation-frames 300 --seed 1 --out kbase
# An unfinished collection: `multi` without its index and its last three episodes (what a kill leaves).
unfinished() {
  rm -rf "${W:?}/$1"
  cp -r "$W/multi" "$W/$1"
  rm -f "$W/$1/dataset.h5" "$W/$1"/episode_0000{6,7,8}.h5
  snapshot "$1" >"$FAULT_DIR/$1.snap"
}
# A tiny training of 120 DTAMP updates (long enough to be killed, or raced, in the DTAMP stage).
fixture fx-t0 "$BIN" calvin-train --config "$TINY" --out t0 --steps 120

echo
echo "## Panics"
variant ef0 's/^episode_frames = 300/episode_frames = 0/'
run P1 30 "$BIN" collect --config "$CFG/ef0.toml" --out p1
expect_error P1 "collect.episode_frames = 0" 'collect\.episode_frames.* 0' 5 "$(nothing_in p1)"

variant idlenan 's/^idle_prob = 0.05/idle_prob = nan/'
run P2a 30 "$BIN" collect --config "$CFG/idlenan.toml" --out p2
expect_error P2a "collect.idle_prob = nan" 'collect\.idle_prob.*NaN' 5 "$(nothing_in p2)"
run P2b 30 "$BIN" collect --config "$CFG/idlenan.toml" --out p2 --resume
expect_error P2b "collect.idle_prob = nan, then the suggested --resume" 'collect\.idle_prob.*NaN' 5 "$(nothing_in p2)"

# --device cuda on this machine (no GPU): a clear error in the first seconds, before any data is
# loaded or collected. calvin-train is given a missing dataset: nothing may be collected.
variant p3 "$(dataset_at p3data)"
for spec in "P3a|calvin-train --config $CFG/p3.toml --out p3runs --device cuda" \
  "P3b|calvin-train --config $CFG/p3.toml --out p3runs --device cuda:1" \
  "P3c|evaluate --run runs/tiny --out p3eval --device cuda" \
  "P3d|dump-milestones --run runs/tiny --out p3dump --pairs 1 --tasks 1 --device cuda" \
  "P3e|probe-planner --run runs/tiny --out p3probe --steps 5 --sequences 4 --device cuda" \
  "P3f|bench nn --skip-paper --updates 1 --control-steps 1 --device cuda"; do
  id=${spec%%|*} args=${spec#*|}
  # shellcheck disable=SC2086
  run "$id" 60 "$BIN" $args
  dev=${args##*--device } cmd=${args%% --*}
  expect_error "$id" "$cmd --device $dev without a GPU" "device $dev.*CUDA|CUDA.*$dev" 3 \
    "$(nothing_in p3data)$(nothing_in p3runs)$(nothing_in p3eval)$(nothing_in p3dump)$(nothing_in p3probe)"
done

# A run trained on 16 px images given a 64 px dataset.
run P4a 60 "$BIN" probe-planner --run runs/tiny --dataset data64 --out p4probe --steps 5 --sequences 4
expect_error P4a "probe-planner: 16 px run, 64 px dataset" '64 px.*16 px' 5 "$(nothing_in p4probe)"
run P4b 60 "$BIN" dump-milestones --run runs/tiny --dataset data64 --out p4dump --pairs 1 --tasks 1
expect_error P4b "dump-milestones: 16 px run, 64 px dataset" '64 px.*16 px' 5 "$(nothing_in p4dump)"

run P5a 30 "$BIN" collect --config "$TINY" --workers 5000 --out p5
expect_error P5a "collect --workers 5000" 'workers.* 5000' 5 "$(nothing_in p5)"

# evaluate --workers 5000 (not among the 175 tries; the same missing cap). A clear error would come
# within a second; the try is stopped after 5 s, before its simulators fill the machine's memory.
LOG=$LOGS/P5b.log LIMIT=5
t0=$(now)
(cd "$W" && exec "$BIN" evaluate --run runs/tiny --workers 5000 --out p5eval) >"$LOG" 2>&1 &
pid=$!
wait_for "! kill -0 $pid 2>/dev/null" "$LIMIT"
if kill -0 "$pid" 2>/dev/null; then
  threads=$(awk '/^Threads/ {print $2}' "/proc/$pid/status")
  rss=$(awk '/^VmRSS/ {printf "%.1f", $2 / 1048576}' "/proc/$pid/status")
  kill -9 "$pid"
  wait "$pid" 2>/dev/null
  record P5b "evaluate --workers 5000" panic \
    "hung: no error and no result after ${LIMIT} s, ${threads} threads and ${rss} GiB resident and growing (one simulator per worker, no cap); killed"
else
  wait "$pid"
  RC=$? EL=$(secs "$t0" "$(now)")
  expect_error P5b "evaluate --workers 5000" 'workers.* 5000' 5 ""
fi

# collect --resume of an unfinished 16 px collection under a 64 px config.
variant s64e "${C_SEC}s/^static_size = 16/static_size = 64/; s/^episode_frames = 300/episode_frames = 100/"
unfinished p6
run P6 30 "$BIN" collect --config "$CFG/s64e.toml" --out p6 --resume --frames 600 --validation-frames 300
expect_error P6 "collect --resume under a config of another image size" 'collect\.static_size = 16.* 64' 5 \
  "$(unchanged p6 "$FAULT_DIR/p6.snap")"

echo
echo "## Silently wrong"
run S1a 60 "$BIN" evaluate --run runs/tiny --dataset data64 --out s1
expect_error S1a "evaluate: 16 px run on a 64 px dataset" '64 px.*16 px' 5 "$(nothing_in s1)"
run S1b 60 "$BIN" evaluate --run runs/tiny --pairs-from data64 --out s1b
expect_error S1b "evaluate --pairs-from a 64 px dataset (16 px run)" '64 px.*16 px' 5 "$(nothing_in s1b)"

# A deleted dataset.h5 (9 episodes of 100 frames, collected with --frames 600; the config says 300).
for id in S2a S2b S2c; do
  rm -rf "${W:?}/$id"
  cp -r "$W/multi" "$W/$id"
  rm "$W/$id/dataset.h5"
  snapshot "$id" >"$FAULT_DIR/$id.snap"
done
run S2a 60 "$BIN" collect --config "$CFG/ep100.toml" --out S2a --resume
h=$(unchanged S2a "$FAULT_DIR/S2a.snap")
[[ -e $W/S2a/dataset.h5 ]] && h=${h:-"silently wrong|S2a/dataset.h5 rebuilt from config guesses"}
expect_error S2a "deleted dataset.h5, collect --resume (config's frames)" 'collect\.frames = 600.* 300' 5 "$h"
variant s2b "$(dataset_at S2b); s/^episode_frames = 300/episode_frames = 100/"
run S2b 60 "$BIN" calvin-train --config "$CFG/s2b.toml" --out s2runs
h=$(unchanged S2b "$FAULT_DIR/S2b.snap")
[[ -e $W/S2b/dataset.h5 ]] && h=${h:-"silently wrong|S2b/dataset.h5 rebuilt from config guesses"}
expect_error S2b "deleted dataset.h5, calvin-train on it" 'collect\.frames = 600.* 300' 5 "$h"
run S2c 60 "$BIN" collect --config "$CFG/ep100.toml" --out S2c --resume --frames 600 --validation-frames 300
p=$(same_dataset multi S2c)
expect_ok S2c "deleted dataset.h5, collect --resume with the collection's flags" "${p:+silently wrong|$p}" \
  "index rebuilt equal to the deleted one (9 episodes)"

# Skill labels of another run: run B (seed 1), its DTAMP and planner stages removed and its
# skills.bin replaced by run A's (seed 0, same run name, same dataset); --resume must label again
# (the key names B's LMP checkpoint) and end exactly where B ended.
fixture fx-rb "$BIN" calvin-train --config "$TINY" --out rb --seed 1
rm -rf "$W/rb2"
cp -r "$W/rb" "$W/rb2"
rm -rf "$W/rb2/tiny/checkpoints/dtamp" "$W/rb2/tiny/checkpoints/planner" "$W/rb2/tiny/eval"
cp "$W/runs/tiny/skills.bin" "$W/rb2/tiny/skills.bin"
run S3 120 "$BIN" calvin-train --config "$TINY" --out rb2 --seed 1 --resume
p=""
cmp -s "$W/rb/tiny/skills.bin" "$W/rb2/tiny/skills.bin" || p="silently wrong|rb2 kept another run's skills.bin"
[[ -n $p ]] || diff -q <(losses rb/tiny/metrics.jsonl) <(losses rb2/tiny/metrics.jsonl) >/dev/null ||
  p="silently wrong|losses differ from the run's own (trained on other labels?)"
[[ -n $p ]] || diff -q <(rollouts rb/tiny/eval/report.json) <(rollouts rb2/tiny/eval/report.json) >/dev/null ||
  p="silently wrong|evaluation differs from the run's own"
ls "$W"/calvin_data/tiny/skills* >/dev/null 2>&1 && p=${p:-"silently wrong|skill labels in the dataset folder"}
expect_ok S3 "--resume with another run's skill labels (same name, other seed)" "$p" \
  "labelled again; skills.bin, every loss row and the evaluation equal the run's own"

# collect --resume of an unfinished collection with another seed or config.
unfinished S4a
run S4a 30 "$BIN" collect --config "$CFG/ep100.toml" --out S4a --resume --frames 600 --validation-frames 300 --seed 5
expect_error S4a "collect --resume with another seed" 'seed = 0.* 5' 5 "$(unchanged S4a "$FAULT_DIR/S4a.snap")"
unfinished S4b
run S4b 30 "$BIN" collect --config "$TINY" --out S4b --resume --frames 600 --validation-frames 300
expect_error S4b "collect --resume with another collect.episode_frames" 'collect\.episode_frames = 100.* 300' 5 \
  "$(unchanged S4b "$FAULT_DIR/S4b.snap")"
variant s4c 's/^episode_frames = 300/episode_frames = 100/; s/^substeps = 8/substeps = 4/'
unfinished S4c
run S4c 30 "$BIN" collect --config "$CFG/s4c.toml" --out S4c --resume --frames 600 --validation-frames 300
expect_error S4c "collect --resume with another sim.substeps" 'sim\.substeps = 8.* 4' 5 "$(unchanged S4c "$FAULT_DIR/S4c.snap")"

# NaN / Inf in one value of an episode: calvin-train must refuse naming the file, dataset, frame and
# column before it writes anything into the run (no state_normalizer.json with nulls).
if [[ -n $PY ]]; then
  for spec in "S5a robot_obs 5 2 nan NaN" "S5b actions 7 1 inf inf" "S5c scene_obs 9 0 -inf -inf" \
    "S5d exec_actions 3 0 nan NaN"; do
    read -r id col row c val shown <<<"$spec"
    rm -rf "${W:?}/$id"
    cp -r "$W/calvin_data/tiny" "$W/$id"
    h5poke "$W/$id/episode_00000.h5" "$col" "$row" "$c" "$val"
    variant "$id" "$(dataset_at "$id")"
    run "$id" 60 "$BIN" calvin-train --config "$CFG/$id.toml" --out "${id}runs"
    expect_error "$id" "$shown in \`$col\` of an episode, calvin-train" \
      "episode_00000\.h5.*$col\` frame $row column $c is $shown" 5 "$(nothing_in "${id}runs")"
  done
  # The same in an evaluation's data (not refused by `evaluate`, which only reads what it needs):
  # NaN in robot_obs at the first pair's start and goal frames (an image run does not read them)
  # must not change a single rollout.
  rm -rf "$W/S5e"
  cp -r "$W/calvin_data/tiny" "$W/S5e"
  h5poke "$W/S5e/episode_00001.h5" robot_obs 0 0 nan   # frame 300: the first pair's start
  h5poke "$W/S5e/episode_00001.h5" robot_obs 54 0 nan  # frame 354: its goal
  run S5e 60 "$BIN" evaluate --run runs/tiny --dataset S5e --out s5e
  expect_error S5e "NaN in robot_obs of an evaluation pair, evaluate" \
    'episode_00001\.h5: `robot_obs` frame 0 column 0 is NaN' 5 "$(nothing_in s5e)"
  # NaN in the recorded (executed) actions that the replay agent re-executes.
  rm -rf "$W/S5f"
  cp -r "$W/calvin_data/tiny" "$W/S5f"
  h5poke "$W/S5f/episode_00001.h5" exec_actions 10 0 nan
  run S5f 60 "$BIN" evaluate --agent replay --dataset S5f --out s5f
  expect_error S5f "NaN in exec_actions, evaluate --agent replay" \
    'episode_00001\.h5: `exec_actions` frame 10 column 0 is NaN' 5 "$(nothing_in s5f)"
else
  for id in S5a S5b S5c S5d S5e S5f; do not_run "$id" "NaN / Inf in an episode" "no Python with h5py to write one"; done
fi

# [collect] values and counts that make no sense.
variant vfrac 's/^validation_frames = 600/validation_frames = 600\nvalidation_fraction = 1.5/'
run S6a 30 "$BIN" collect --config "$CFG/vfrac.toml" --out s6a
expect_error S6a "collect.validation_fraction = 1.5" 'unknown field `validation_fraction`' 5 "$(nothing_in s6a)"
variant ss7 "${C_SEC}s/^static_size = 16/static_size = 7/"
run S6b 30 "$BIN" collect --config "$CFG/ss7.toml" --out s6b
expect_error S6b "collect.static_size = 7" 'collect\.static_size.* 7' 5 "$(nothing_in s6b)"
run S6c 30 "$BIN" collect --config "$TINY" --frames 0 --out s6c
expect_error S6c "collect --frames 0" '--frames' 5 "$(nothing_in s6c)"
run S6d 30 "$BIN" collect --config "$TINY" --validation-frames 0 --out s6d
expect_error S6d "collect --validation-frames 0" 'validation_frames.* 0' 5 "$(nothing_in s6d)"

run S7 60 "$BIN" calvin-train --config "$TINY" --out s7runs --steps 0
expect_error S7 "calvin-train --steps 0" '--steps 0' 5 "$(nothing_in s7runs)"

mkdir -p "$W/notes"
echo "mine" >"$W/notes/plan.txt"
variant notes "$(dataset_at notes)"
run S8 60 "$BIN" calvin-train --config "$CFG/notes.toml" --out s8runs
h=""
[[ $(files_in "$W/notes") == "./plan.txt" && $(cat "$W/notes/plan.txt") == mine ]] || h="silently wrong|wrote into notes/"
expect_error S8 "train.dataset = a folder of other files" 'notes.*not a dataset folder.*plan\.txt' 5 "$h$(nothing_in s8runs)"

run S9a 30 "$BIN" compare runs/tiny runs/tiny --out s9a
expect_error S9a "compare R R" 'given twice' 5 "$(nothing_in s9a)"
run S9b 30 "$BIN" compare runs/tiny runs/tiny/eval/report.json --out s9b
expect_error S9b "compare R R/eval/report.json (the same report)" 'given twice' 5 "$(nothing_in s9b)"

run S10 30 "$BIN" skills --attempts 0 --config "$TINY"
expect_error S10 "skills --attempts 0" '--attempts' 5 ""
run S11 30 "$BIN" bench sim --steps 0 --config "$TINY"
expect_error S11 "bench sim --steps 0" 'steps 0' 5 ""
run S12 30 "$BIN" bench nn --ddim-steps 0 --skip-paper --updates 1 --control-steps 1
expect_error S12 "bench nn --ddim-steps 0" 'ddim-steps.*0' 5 ""

# bench nn with overridden configs: rows named by the given files, no authors' numbers beside them.
mkdir -p "$W/alt"
cp "$REPO/configs/nn/tiny.toml" "$W/mynet.toml"
cp "$REPO/configs/nn/tiny.toml" "$W/alt/cpu.toml"
cp "$REPO/configs/nn/tiny.toml" "$W/alt/reduced.toml"
bench_labels() { # bench_labels NAME1 NAME2: "" when every row names NAME1 or NAME2 and has no authors' number
  local rows
  rows=$(grep '^| ' "$LOG" | grep -v '^| config' || true)
  [[ -n $rows ]] || { echo "silently wrong|no table rows"; return; }
  echo "$rows" | awk -F' \\| ' -v a="$1" -v b="$2" '
    { sub(/^\| /, "", $1); if ($1 != a && $1 != b) { print "silently wrong|a row is labelled " $1; exit }
      if ($6 != "–" || $7 != "– |") { print "silently wrong|authors'"'"' numbers beside " $1 ": " $6; exit } }'
}
run S13a 120 "$BIN" bench nn --config mynet.toml --reduced-config alt/reduced.toml --skip-paper --updates 1 \
  --control-steps 2 --control-batch 2 --ddim-steps 2 --threads 1
expect_ok S13a "bench nn --config FILE --reduced-config FILE" "$(bench_labels mynet.toml alt/reduced.toml)" \
  "rows labelled mynet.toml / alt/reduced.toml, no authors' numbers or speed-ups beside them"
run S13b 120 "$BIN" bench nn --config alt/cpu.toml --reduced-config alt/reduced.toml --skip-paper --updates 1 \
  --control-steps 2 --control-batch 2 --ddim-steps 2 --threads 1
expect_ok S13b "bench nn with other files named cpu.toml / reduced.toml" "$(bench_labels alt/cpu.toml alt/reduced.toml)" \
  "rows labelled by path, no authors' numbers beside them"

echo
echo "## Work lost"
# A read-only --out (a read-only mount) and an --out that is a file: refused before the rollouts /
# updates, the file left as it was.
if ((RO_OK)); then
  mkdir -p "$W/rodir"
  for spec in "W1a|evaluate --run runs/tiny --out rodir" \
    "W1b|evaluate --run runs/tiny --out rodir/eval" \
    "W1c|dump-milestones --run runs/tiny --out rodir --pairs 1 --tasks 1" \
    "W1d|probe-planner --run runs/tiny --out rodir --steps 50 --sequences 4"; do
    id=${spec%%|*} args=${spec#*|}
    # shellcheck disable=SC2086
    run "$id" 120 "${RO[@]}" rodir "$BIN" $args
    expect_error "$id" "${args%% *} --out ${args#*--out } (read-only)" 'rodir.*Read-only file system' 5 ""
  done
else
  for id in W1a W1b W1c W1d; do not_run "$id" "read-only --out" "no private read-only mount here (unshare -m needs root)"; done
fi
echo "a file, not a folder" >"$W/afile"
for spec in "W1e|evaluate --run runs/tiny --out afile" \
  "W1f|dump-milestones --run runs/tiny --out afile --pairs 1 --tasks 1" \
  "W1g|probe-planner --run runs/tiny --out afile --steps 50 --sequences 4"; do
  id=${spec%%|*} args=${spec#*|}
  # shellcheck disable=SC2086
  run "$id" 120 "$BIN" $args
  h=""
  [[ $(cat "$W/afile") == "a file, not a folder" ]] || h="lost work|afile was overwritten"
  expect_error "$id" "${args%% *} --out FILE" 'afile.*(File exists|Not a directory)' 5 "$h"
done

# Two collectors with different seeds into one folder: the second is refused naming the first, whose
# dataset ends exactly as an undisturbed collection of its seed (kbase).
rm -rf "$W/w2"
(cd "$W" && exec "$BIN" collect --config "$CFG/ep100.toml" --frames 1500 --validation-frames 300 --seed 1 --out w2) \
  >"$LOGS/W2-first.log" 2>&1 &
pid=$!
if wait_for "[[ -e '$W/w2/.lock' ]]" 20; then
  run W2 30 "$BIN" collect --config "$CFG/ep100.toml" --frames 1500 --validation-frames 300 --seed 2 --out w2
  wait "$pid"
  rc1=$?
  h=""
  ((rc1 == 0)) || h="lost work|the first collector failed (exit $rc1)"
  d=$(same_dataset kbase w2)
  [[ -n $h || -z $d ]] || h="lost work|$d"
  grep -q '"seed": 1,' "$W/w2/collect.json" || h=${h:-"lost work|w2/collect.json does not record seed 1"}
  expect_error W2 "two collects with other seeds into one --out" "in use by process $pid \(collect\)" 5 "$h" \
    "the first collection equals an undisturbed one of its seed"
else
  wait "$pid"
  not_run W2 "two collects into one --out" "the first collector never took its lock ($LOGS/W2-first.log)"
fi

# Two trainers on one run folder: the second is refused naming the first, which ends exactly as the
# undisturbed t0 (every loss row once, the same evaluation), and a later --resume of it succeeds.
rm -rf "$W/w3"
(cd "$W" && exec "$BIN" calvin-train --config "$TINY" --out w3 --steps 120) >"$LOGS/W3-first.log" 2>&1 &
pid=$!
if wait_for "[[ -e '$W/w3/tiny/.lock' ]]" 20; then
  run W3 30 "$BIN" calvin-train --config "$TINY" --out w3 --steps 120
  rc2=$RC el2=$EL log2=$LOG
  wait "$pid"
  rc1=$?
  h=""
  ((rc1 == 0)) || h="lost work|the first trainer failed (exit $rc1)"
  [[ -n $h ]] || diff -q <(losses t0/tiny/metrics.jsonl) <(losses w3/tiny/metrics.jsonl) >/dev/null ||
    h="lost work|w3/tiny/metrics.jsonl differs from the undisturbed run's"
  [[ -n $h ]] || diff -q <(rollouts t0/tiny/eval/report.json) <(rollouts w3/tiny/eval/report.json) >/dev/null ||
    h="lost work|w3's evaluation differs from the undisturbed run's"
  if [[ -z $h ]]; then
    run W3-resume 120 "$BIN" calvin-train --config "$TINY" --out w3 --steps 120 --resume
    ((RC == 0)) || h="lost work|--resume of the first trainer's run then fails (exit $RC: $(msg))"
    diff -q <(losses t0/tiny/metrics.jsonl) <(losses w3/tiny/metrics.jsonl) >/dev/null ||
      h=${h:-"lost work|--resume changed metrics.jsonl"}
  fi
  RC=$rc2 EL=$el2 LOG=$log2 LIMIT=30
  expect_error W3 "two calvin-train into one run folder" "in use by process $pid \(calvin-train\)" 5 "$h" \
    "the first run's loss rows and evaluation equal an undisturbed run's, and its --resume succeeds"
else
  wait "$pid"
  not_run W3 "two calvin-train into one run folder" "the first trainer never took its lock ($LOGS/W3-first.log)"
fi

# Two evaluations into one report folder (not among the 175 tries; the same lock).
rm -rf "$W/w4"
(cd "$W" && exec "$BIN" evaluate --run runs/tiny --protocol reference --rollouts 40 --tasks 1 --out w4) \
  >"$LOGS/W4-first.log" 2>&1 &
pid=$!
if wait_for "[[ -e '$W/w4/.lock' ]]" 20; then
  run W4 30 "$BIN" evaluate --run runs/tiny --protocol reference --rollouts 40 --tasks 1 --out w4
  wait "$pid"
  rc1=$?
  h=""
  ((rc1 == 0)) || h="lost work|the first evaluation failed (exit $rc1)"
  [[ -n $h || $(rollouts w4/report.json | wc -l) == 40 ]] || h="lost work|w4/report.json lacks rollouts"
  expect_error W4 "two evaluate into one --out" "in use by process $pid \(evaluate\)" 5 "$h" \
    "the first evaluation wrote its report of 40 rollouts"
else
  wait "$pid"
  not_run W4 "two evaluate into one --out" "the first evaluation never took its lock ($LOGS/W4-first.log)"
fi

# kill -9 in the middle of a collection, then --resume: the dataset of an uninterrupted one (kbase).
rm -rf "$W/k1"
(cd "$W" && exec "$BIN" collect --config "$CFG/ep100.toml" --frames 1500 --validation-frames 300 --seed 1 --out k1) \
  >"$LOGS/K1-killed.log" 2>&1 &
pid=$!
wait_for "(( \$(episodes_in k1) >= 4 ))" 30
kill -9 "$pid" 2>/dev/null
wait "$pid" 2>/dev/null
if [[ -e $W/k1/dataset.h5 ]]; then
  not_run K1 "kill -9 mid-collect, --resume" "the collection finished before the kill"
else
  n=$(episodes_in k1)
  run K1 120 "$BIN" collect --config "$CFG/ep100.toml" --frames 1500 --validation-frames 300 --seed 1 --out k1 --resume
  d=$(same_dataset kbase k1)
  expect_ok K1 "kill -9 mid-collect (after $n of 18 episodes), then --resume" "${d:+silently wrong|$d}" \
    "index and every episode equal the uninterrupted collection's"
fi

# kill -9 in the middle of the DTAMP stage, then --resume: the losses and evaluation of t0.
rm -rf "$W/k2"
(cd "$W" && exec "$BIN" calvin-train --config "$TINY" --out k2 --steps 120) >"$LOGS/K2-killed.log" 2>&1 &
pid=$!
wait_for "grep -q '\"stage\":\"dtamp\",\"step\":4[0-9]' '$W/k2/tiny/metrics.jsonl' 2>/dev/null" 60
kill -9 "$pid" 2>/dev/null
wait "$pid" 2>/dev/null
if [[ -e $W/k2/tiny/eval/report.json ]]; then
  not_run K2 "kill -9 mid-DTAMP, --resume" "the training finished before the kill"
else
  last=$(grep -o '"stage":"[a-z]*","step":[0-9]*' "$W/k2/tiny/metrics.jsonl" 2>/dev/null | tail -n1)
  run K2 120 "$BIN" calvin-train --config "$TINY" --out k2 --steps 120 --resume
  p=""
  diff -q <(losses t0/tiny/metrics.jsonl) <(losses k2/tiny/metrics.jsonl) >/dev/null ||
    p="silently wrong|the resumed run's loss rows differ from the uninterrupted run's"
  [[ -n $p ]] || diff -q <(rollouts t0/tiny/eval/report.json) <(rollouts k2/tiny/eval/report.json) >/dev/null ||
    p="silently wrong|the resumed run's evaluation differs from the uninterrupted run's"
  expect_ok K2 "kill -9 mid-DTAMP stage (last row ${last:-none}), then --resume" "$p" \
    "every loss row and rollout equal the uninterrupted run's"
fi

echo
echo "## Errors that come too late"
# A read-only dataset folder: the labels live with the run, so training needs no write there; the
# run must equal runs/tiny (the same seed on the same data).
if ((RO_OK)); then
  rm -rf "$W/L1data"
  cp -r "$W/calvin_data/tiny" "$W/L1data"
  variant l1 "$(dataset_at L1data)"
  run L1 300 "${RO[@]}" L1data "$BIN" calvin-train --config "$CFG/l1.toml" --out l1runs
  p=""
  diff -q <(losses runs/tiny/metrics.jsonl) <(losses l1runs/tiny/metrics.jsonl) >/dev/null ||
    p="silently wrong|the loss rows differ from the run on a writable copy"
  expect_ok L1 "calvin-train on a read-only dataset folder" "$p" "trained and evaluated; every loss row equals runs/tiny's"
else
  not_run L1 "read-only dataset folder" "no private read-only mount here (unshare -m needs root)"
fi

# An evaluation that would find no pairs: refused after the data loads, before any stage trains.
variant l2a "$(dataset_at small); s/^tasks = \[1\]/tasks = [3]/"
run L2a 120 "$BIN" calvin-train --config "$CFG/l2a.toml" --out l2a
h=""
[[ -e $W/l2a/tiny/checkpoints || -e $W/l2a/tiny/metrics.jsonl ]] && h="lost work|a stage trained before the refusal"
expect_error L2a "eval.tasks = [3] on data with no 3-task pair" 'no pair with exactly 3 tasks' 5 "$h"
variant l2b "$(dataset_at l2bdata); s/^pair_min_dist = 0.1/pair_min_dist = 5.0/"
run L2b 120 "$BIN" calvin-train --config "$CFG/l2b.toml" --out l2b
h=""
[[ -e $W/l2b/tiny/checkpoints || -e $W/l2b/tiny/metrics.jsonl ]] && h="lost work|a stage trained before the refusal"
# It collects the dataset first (the index is made while collecting; it is kept for another run).
expect_error L2b "collect.pair_min_dist = 5 (no window pair), calvin-train" 'no pair with exactly 1 task' 30 "$h"

# Invalid [collect] values that used to fail after every episode was simulated.
variant ss0 "${C_SEC}s/^static_size = 16/static_size = 0/"
run L3a 30 "$BIN" collect --config "$CFG/ss0.toml" --out l3a
expect_error L3a "collect.static_size = 0" 'collect\.static_size.* 0' 3 "$(nothing_in l3a)"
variant d99 's/^deflate = 1/deflate = 99/'
run L3b 30 "$BIN" collect --config "$CFG/d99.toml" --out l3b
expect_error L3b "collect.deflate = 99" 'collect\.deflate.* 99' 3 "$(nothing_in l3b)"
# (L4, the shipped tiny.toml from the command line, is the first fixture above.)

# ---------------------------------------------------------------------------------------------------
# Summary
# ---------------------------------------------------------------------------------------------------
count() { local s n=0; for s in "${R_STATUS[@]}"; do [[ $s == "$1" ]] && n=$((n + 1)); done; echo $n; }
clear=$(count "clear error") rec=$(count recovered) wrong=$(count "silently wrong") panic=$(count panic)
lost=$(count "lost work") unexp=$(count "unexpected error") skipped=$(count "not run")
tried=$((clear + rec + wrong + panic + lost + unexp))
elapsed=$(secs "$T_START" "$(now)")
table="| faults tried | clear error | recovered | silently wrong | panic | lost |
|---|---|---|---|---|---|
| $tried | $clear | $rec | $wrong | $panic | $lost |"
{
  echo "# Fault injection, $(date -u +%Y-%m-%d)"
  echo
  echo "\`tools/fault_injection.sh\` against \`$BIN\` ($("$BIN" --version 2>/dev/null)), in $FAULT_DIR, ${elapsed} s."
  echo
  echo "$table"
  ((unexp == 0)) || echo "
$unexp tries ended in an unexpected error (an error where a result was expected, or one that does not name the fault)."
  ((skipped == 0)) || echo "
$skipped tries were not run (see below)."
  echo
  echo "| try | fault | result | detail |"
  echo "|---|---|---|---|"
  for i in "${!R_ID[@]}"; do
    echo "| ${R_ID[$i]} | ${R_FAULT[$i]//|/\\|} | ${R_STATUS[$i]} | ${R_DETAIL[$i]} |"
  done
} >"$FAULT_DIR/faults.md"

echo
echo "$table"
((unexp == 0)) || echo "unexpected errors: $unexp"
((skipped == 0)) || echo "not run: $skipped"
echo
echo "run time: ${elapsed} s; report: $FAULT_DIR/faults.md; logs: $LOGS"
((wrong + panic + lost + unexp == 0))
