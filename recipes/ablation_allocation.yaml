# Query allocation (paper Table 5, last row): ONE checkpoint trained with area-adaptive allocation,
# evaluated with area-adaptive and with uniform allocation at the same budget M (no retraining).
#   sare run recipes/ablation_allocation.yaml
# A trained variant (uniform allocation during training too) is a second axis that retrains:
#   sare run recipes/ablation_allocation.yaml -m 'data.allocator={name: area, min_per_part: 16},{name: uniform}'
# Paper size (M = 5120, paper PA 94.81 % area vs 79.69 % uniform): `base: sare_gen.yaml`.
base: quickstart_2400.yaml
run:
  name: ablation_allocation
sweep:
  eval.allocator:
    - {name: area, min_per_part: 16}
    - {name: uniform}
