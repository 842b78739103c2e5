# Structural heads (paper Fig. 5a, ShapeVAE): no heads, fracture only, contact only, both
# (paper PA 88.43 / 90.24 / 93.16 / 94.81 %). One training per point, CPU-sized like ablation_layer.
#   sare run recipes/ablation_heads.yaml
# Paper size: `base: sare_gen.yaml`.
base: quickstart.yaml
run:
  name: ablation_heads
  jobs: 2
sweep:
  model.heads: [[], [fracture], [contact], [fracture, contact]]
