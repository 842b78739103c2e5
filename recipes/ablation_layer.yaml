# Head attachment layer (paper Fig. 5b): the fracture + contact heads read the tokens of backbone
# layer 1, 2, 3 or 4. One training per point. CPU-sized: the quickstart backbone has 4 layers;
# 1500 steps per point, two points at a time (one torch thread each): ~25-35 min on 2 cores.
#   sare run recipes/ablation_layer.yaml            # then: sare report runs/ablation_layer
# Paper size (6-layer DiT, M = 5120; the paper finds layer 4 best): set `base: sare_gen.yaml`,
# delete the train.max_steps line and sweep `model.head_layer: [1, 2, 3, 4, 5, 6]`.
base: quickstart.yaml
run:
  name: ablation_layer
  jobs: 2
train:
  max_steps: 1500
sweep:
  model.head_layer: [1, 2, 3, 4]
