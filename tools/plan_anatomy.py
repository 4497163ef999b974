#!/usr/bin/env python3
"""How a state-space planner's plans treat the blocks: reads `evaluate --record-plans`'s plans.jsonl
beside the pair's recorded frames (every 16 steps) and prints, per task family of the one-task pairs,
the success rate, how close the planned and the recorded hand come to the block the task moves (m),
how far the planned block moves before the planned hand is within 6 cm of it, and the mean planned
hand error against the recorded hand row by row.

    python3 tools/plan_anatomy.py RUN EVAL_DIR [DATASET]      # needs numpy and h5py
"""
import collections
import json
import sys

import h5py
import numpy as np

run, ev = sys.argv[1], sys.argv[2]
data = sys.argv[3] if len(sys.argv) > 3 else json.load(open(f"{run}/run.json"))["dataset"]
norm = json.load(open(f"{run}/state_normalizer.json"))
lo, hi = np.array(norm["min"]), np.array(norm["max"])
episodes = h5py.File(f"{data}/dataset.h5")["episodes"][:]  # id, first frame, last frame, validation
cache = {}


def frame(f):
    e = next(e for e in episodes if e[1] <= f <= e[2])
    path = f"{data}/episode_{e[0]:05d}.h5"
    if path not in cache:
        h = h5py.File(path)
        cache[path] = (h["robot_obs"][:], h["scene_obs"][:])
    robot, scene = cache[path]
    return robot[f - e[1]], scene[f - e[1]]


def family(task):
    return next((k for k in ("lift", "rotate", "push", "stack", "unstack", "place") if task.startswith(k)), "other")


BLOCK = {"red": 0, "blue": 1, "pink": 2}
rows = collections.defaultdict(list)
for line in open(f"{ev}/plans.jsonl"):
    p = json.loads(line)
    if p["n_tasks"] != 1:
        continue
    plan = (np.asarray(p["rows"]) + 1) / 2 * (hi - lo) + lo  # the normaliser's inverse
    h = len(plan)
    rec = [frame(min(p["start"] + 16 * k, p["end"])) for k in range(h)]
    hand = np.array([r[:3] for r, _ in rec])
    blocks = np.array([[s[6 + 6 * b : 9 + 6 * b] for b in range(3)] for _, s in rec])
    task = p["tasks"][0]
    named = [i for c, i in BLOCK.items() if c in task]
    b = named[0] if named else int(np.linalg.norm(blocks[-1] - blocks[0], axis=1).argmax())
    start = blocks[0, b]
    planned_block = plan[:, 24 + 9 * b : 27 + 9 * b]  # features: robot 18, doors and lights 6, 9 per block
    near = np.linalg.norm(plan[:, :3] - planned_block, axis=1) < 0.06
    k = int(np.argmax(near)) if near.any() else h - 1
    rows[family(task)].append(
        (
            p["success"],
            np.linalg.norm(hand - start, axis=1).min(),
            np.linalg.norm(plan[:, :3] - start, axis=1).min(),
            np.linalg.norm(planned_block[k] - start),
            np.linalg.norm(plan[:, :3] - hand, axis=1).mean(),
        )
    )
print("| family | pairs | success | recorded hand to block | planned hand to block | planned block moved first | hand error |")
print("|---|---|---|---|---|---|---|")
for f, v in sorted(rows.items()):
    a = np.array(v, dtype=float)
    m = np.median(a, axis=0)
    print(f"| {f} | {len(a)} | {a[:, 0].mean():.2f} | {m[1]:.3f} | {m[2]:.3f} | {m[3]:.3f} | {m[4]:.3f} |")
