# Upright CPU quickstart (the previous quickstart, kept for comparison): generate a small fractured dataset (if missing), train a small SARe-Gen,
# evaluate on held-out objects and print the metrics table. About 13 minutes on 2 cores.
#
# The task is CPU-sized: fragments arrive in their true orientation (data.part_rotation: false),
# only displaced, so the model learns where each fragment goes, not how it is turned. With
# random fragment rotations this model stays at the leave-in-place baseline within a CPU budget
# (docs/results/quickstart/); the paper's full task is recipes/sare_gen.yaml (GPU scale).
# The settings it shares with recipes/quickstart.yaml are explained there.
base: sare_gen.yaml
run:
  name: quickstart_upright
  threads: 1               # tiny models on 2 cores: one thread avoids oversubscription stalls
data:
  root: data/quickstart
  generate: {objects: 60, pieces: "2-5", fractures: 3, seed: 0, subset: everyday, fracturer: {name: voronoi}}
  reader: {name: breaking_bad, subset: everyday, min_parts: 2, max_parts: 5}
  queries: 128
  dense_per_query: 4
  allocator: {name: area, min_per_part: 16}
  max_parts: 5
  max_eval_objects: 40
  canonical: none
  part_rotation: false     # fragments keep their orientation; only their positions are unknown
  random_rotation: true
  random_rotation_axis: z
model:
  encoder: {name: shapevae, width: 64, heads: 4, num_layers: 1, embed_dim: 32, num_freqs: 6, frozen: false, checkpoint: null}
  backbone: {name: dit, width: 96, num_layers: 4, heads: 4, ff_mult: 2, time_dim: 64, fourier_freqs: 6}
  head_layer: 2
  max_parts: 8
  fourier_freqs: 6
  prediction: x0
train:
  precision: fp32
  max_steps: 2400
  batch_size: 8
  lr: 1.0e-3
  min_lr: 1.0e-5
  checkpoint_every: 500
eval:
  precision: fp32
  sampler: {name: euler, steps: 20, rigid_projection: true}
  batch_size: 8
