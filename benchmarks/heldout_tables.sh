#!/usr/bin/env bash
# The ablations' contrasts on 108 held-out fractures: the quickstart's 36 plus 72 of a second
# generated held-out set (seed 1), pooled per row by benchmarks/rotation_table.py (DIR+DIR).
#
#   sare data generate --out data/heldout_s1 --objects 24 --pieces 2-5 --fractures 3 --seed 1 --val-fraction 0
#   X="eval.root=data/heldout_s1 eval.split=train data.max_eval_objects=null"
#   sare run recipes/ablation_heads.yaml $X run.name=big_heads 'sweep.eval=[{registrar: null},{registrar_labels: predicted},{registrar_labels: none}]'
#   sare run recipes/ablation_layer.yaml $X run.name=big_layer 'sweep={model.head_layer: [3, 4]}'     # and [1] as big_layer1
#   sare run recipes/testtime_scaling.yaml $X run.name=big_m256 'sweep={}' eval.queries=256        # and 64 as big_m64
#   sare run recipes/ablation_allocation.yaml $X run.name=big_uniform 'sweep={}' 'eval.allocator={name: uniform}'
#   sare run recipes/sare_refine.yaml $X run.name=big_refine 'sweep={}' eval.refine=true
#   sare run recipes/ablation_encoder.yaml $X run.name=big_ptv3 'sweep.model\.encoder=[{name: ptv3}]'
#   sare run recipes/rpf_baseline.yaml $X run.name=big_rpf
#   sare run recipes/quickstart_2400.yaml $X run.name=big_oracle eval.registrar_labels=oracle
#   sare run recipes/ablation_train_queries.yaml $X run.name=big_train_queries
#   bash benchmarks/heldout_tables.sh runs > docs/results/heldout_108/table.md
#
# The 36-fracture rows are the sweeps' own points (sare run recipes/<sweep>.yaml, same run.out; the
# ground-truth row: sare run recipes/quickstart_2400.yaml run.name=oracle eval.registrar_labels=oracle);
# every run shares the 2400-step trainings (recipes/quickstart_2400.yaml, the budget these tables were measured at) through run.out.
set -euo pipefail
R=${1:-runs}
T="python $(dirname "$0")/rotation_table.py"
flow="$R/ablation_heads/eval=registrar=None+$R/big_heads/eval=registrar=None"
both="$R/ablation_heads/eval=registrar_labels=predicted+$R/big_heads/eval=registrar_labels=predicted"
section() { printf '\n## %s\n\n' "$1"; }
section "Structural heads (ablation_heads)"
$T "flow only" "$flow" "registrar, no learned structure" "$R/ablation_heads/eval=registrar_labels=none+$R/big_heads/eval=registrar_labels=none" \
   "registrar, both heads (quickstart)" "$both" "registrar, ground-truth partners" "$R/oracle/default+$R/big_oracle/default"
section "Heads against no learned structure, paired"
$T "registrar, no learned structure" "$R/ablation_heads/eval=registrar_labels=none+$R/big_heads/eval=registrar_labels=none" "registrar, both heads (quickstart)" "$both"
section "Head layer (ablation_layer)"
$T "layer 2 (quickstart)" "$both" "layer 1" "$R/ablation_layer/head_layer=1+$R/big_layer1/head_layer=1" \
   "layer 3" "$R/ablation_layer/head_layer=3+$R/big_layer/head_layer=3" "layer 4" "$R/ablation_layer/head_layer=4+$R/big_layer/head_layer=4"
section "Query allocation at test time (ablation_allocation)"
$T "area (quickstart)" "$both" "uniform" "$R/ablation_allocation/allocator=uniform+$R/big_uniform/default"
section "Test-time M (testtime_scaling)"
$T "M = 128 (trained)" "$both" "M = 64" "$R/testtime_scaling/queries=64+$R/big_m64/default" "M = 256" "$R/testtime_scaling/queries=256+$R/big_m256/default"
section "Training-time M (ablation_train_queries)"
$T "M = 128 (quickstart)" "$R/ablation_train_queries/queries=128+$R/big_train_queries/queries=128" "M = 256" "$R/ablation_train_queries/queries=256+$R/big_train_queries/queries=256"
section "SARe-Refine, all objects (sare_refine)"
$T "SARe-Gen + registrar (quickstart)" "$both" "SARe-Refine + registrar" "$R/sare_refine/refine=True+$R/big_refine/default"
section "SARe-Refine, hard cases (first pass PA < 95 %)"
$T --hard 0.95 "SARe-Gen + registrar (quickstart)" "$both" "SARe-Refine + registrar" "$R/sare_refine/refine=True+$R/big_refine/default"
section "Encoder (ablation_encoder)"
$T "ShapeVAE, flow only" "$flow" "PTv3, flow only" "$R/ablation_encoder/encoder=ptv3,eval=registrar=None+$R/big_ptv3/encoder=ptv3,eval=registrar=None"
echo
$T "ShapeVAE, registrar" "$both" "PTv3, registrar" "$R/ablation_encoder/encoder=ptv3,eval=registrar_labels=predicted+$R/big_ptv3/encoder=ptv3,eval=registrar_labels=predicted"
section "RPF-style flow (rpf_baseline)"
$T "quickstart's flow alone" "$flow" "RPF-style flow (no heads, u-shaped t)" "$R/rpf_baseline/default+$R/big_rpf/default"
