#!/usr/bin/env bash
# The user's path on held-out objects: scramble every validation fracture with random rotations
# (`sare data scramble`), reassemble each with a checkpoint (`sare assemble`), score them all
# (`sare score`). Usage:
#   bash benchmarks/heldout_user_path.sh DATA_ROOT CHECKPOINT OUT [assemble flags...]
# e.g. bash benchmarks/heldout_user_path.sh data/quickstart runs/quickstart/default/model.safetensors /tmp/heldout
set -euo pipefail
root=$1; ckpt=$2; out=$3; shift 3
mkdir -p "$out/instances" "$out/pred"
seed=100
while read -r obj; do
  for frac in "$root/$obj"/fractured_*; do
    name="$(echo "$obj" | tr '/' '_')_$(basename "$frac")"
    seed=$((seed + 1))
    [ -f "$out/instances/$name/gt_poses.json" ] || sare data scramble "$frac" --out "$out/instances/$name" --seed "$seed" > /dev/null
    [ -f "$out/pred/$name/poses.json" ] || sare assemble "$out/instances/$name" --checkpoint "$ckpt" --out "$out/pred/$name" "$@" > /dev/null 2>&1
  done
done < <(cat "$root"/data_split/*.val.txt)
sare score --fragments "$out/instances" --pred "$out/pred" --json > "$out/scores.jsonl"
sare score --fragments "$out/instances" --pred "$out/pred"
