# Head attachment layer (paper Fig. 5b): the fracture + contact heads read the tokens of backbone
# layer 1, 2, 3 or 4. One training per point. CPU-sized: the quickstart backbone has 4 layers;
# 2400 steps per point, the budget its results were measured at (~10 min each on a quiet 2-core machine).
#   sare run recipes/ablation_layer.yaml            # then: sare report runs/ablation_layer
# Paper size (6-layer DiT, M = 5120; the paper finds layer 4 best): set `base: sare_gen.yaml`,
# and sweep `model.head_layer: [1, 2, 3, 4, 5, 6]`.
base: quickstart_2400.yaml
run:
  name: ablation_layer
  jobs: 2
  threads: 1
sweep:
  model.head_layer: [1, 2, 3, 4]
eval:
  workers: 1
