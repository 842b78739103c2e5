# Training-time query budget: the quickstart trained and evaluated with M = 128 and M = 256
# queries per object (the M = 128 point is the training quickstart_2400.yaml's recipes share).
#   sare run recipes/ablation_train_queries.yaml
# Measured 2026-12-15 (docs/results/rotation/README.md), paired per object:
#   36 held-out fractures: 41.20 -> 47.73 % (+6.5 [+0.9, +12.5]);
#   72 more (heldout_108's second set): 51.00 -> 50.30 % (-0.7 [-5.6, +4.0]);
#   pooled, 108: 47.73 -> 49.44 % (+1.7 [-2.0, +5.4]): no measurable gain.
# The fracture masks on the registrar's dense samples get sharper (crisp-mask precision on the
# 36: 0.20 -> 0.34), but not enough to move PA. M = 256 trains at 2.7 steps/s against 5.4.
# The test-time budget alone is recipes/testtime_scaling.yaml.
base: quickstart_2400.yaml
run:
  name: ablation_train_queries
sweep:
  data.queries: [128, 256]
