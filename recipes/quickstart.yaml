# CPU quickstart, the paper's task: fragments arrive under random rotations and translations.
# Generates a small fractured dataset (if missing), trains a small SARe-Gen with both structure
# heads on the 2-core CPU, then evaluates on held-out objects: the flow places fragments, the
# `fracture_match` registrar grows the assembly from the anchor, registering each fragment in
# predicted contact against the predicted fracture surface the placed ones leave exposed
# (rotation and translation; regrown from other fragments when too little of it mates), and
# fragments it cannot place keep the flow's pose.
#
# At this budget the flow itself does not learn rotations (docs/results/quickstart/); the heads do the
# learned part of the rotation path: where the fracture surfaces are and which fragments touch.
# The previous upright-only task is recipes/quickstart_upright.yaml.
base: sare_gen.yaml
run:
  name: quickstart
  threads: null            # from the load (sare.threads): 2 on the idle 2-core machine (5.7 step/s against 4.2 with one), 1 when it is loaded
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
  part_rotation: true      # the paper's task: every free fragment arrives randomly rotated
  random_rotation: true    # training augmentation: turn the whole object by a random rotation,
  random_rotation_axis: null   # any axis: the anchor arrives in every orientation, as scrambled pieces do
model:
  encoder: {name: shapevae, width: 64, heads: 4, num_layers: 1, embed_dim: 32, num_freqs: 6, frozen: false, checkpoint: null}
  backbone: {name: dit, width: 96, num_layers: 4, heads: 4, ff_mult: 2, time_dim: 64, fourier_freqs: 6}
  heads:                   # a larger share of the gradient than the paper's 0.01: at CPU scale the heads carry the rotation path
    - {name: fracture, weight: 0.1}
    - {name: contact, weight: 0.1}
    - {name: partner, weight: 0.1}   # which neighbour each query touches: per-pair patches for `assembly: tree`
  # where the fracture surfaces are, on the registrar's dense samples (local geometry; fitted on the
  # training split before the flow trains, ~1 min): the per-query head's masks are 3-5x too wide on thin shells
  surface_head: {name: descriptor_mlp}
  head_layer: 2
  max_parts: 20           # fragment-embedding slots, each trained (train.slots: drawn), so K up to 20 assembles on this checkpoint
  fourier_freqs: 6
  prediction: x0           # the network outputs the clean assembly; the velocity follows from it
train:
  precision: fp32         # width 96: bf16 trains at 0.64x fp32 on this CPU (same PA), so the small models stay fp32
  max_steps: 1200         # PA 81.53 against 79.58 at 2400 steps on the 36 held-out fractures (+1.94 [-2.8, +7.5] paired), in half the time
  batch_size: 8
  lr: 1.0e-3
  min_lr: 1.0e-5
  checkpoint_every: 500
eval:
  precision: fp32
  sampler: {name: euler, steps: 20, rigid_projection: true}
  # assembly: greedy, regrown from up to 4 other fragments when it mates < 80 % of the fracture surface
  # (assembly: {name: greedy, starts: 5, enough: 0.8}; starts: 1 is the plain greedy); `assembly: tree` uses the partner head's per-pair patches;
  # `searches: N` runs N whole searches and keeps the one whose poses mate most (N x the time; docs/registrar.md)
  # a fragment whose crease patches keep < half its predicted fracture band registers on the band (band_fallback: 0.5)
  # then each free fragment alone, and all of them together, is re-registered against the rest, kept when the
  # assembly mates > 5 points more of its fracture area (regroup: 1 pass, regroup_gain: 0.05; regroup: 0 is off)
  registrar: {name: fracture_match}
  # off: this flow places no rotated fragment (flow alone 31.4 % = left in place), so its check
  # sinks right poses: confidence AUROC 0.725 with it, 0.880 without, same poses (36 held-out, 2026-12-22)
  flow_check: false
  # fracture surfaces from how sharply the meshes' faces turn (Breaking Bad's tet-mesh breaks), read
  # where the heads' assembly leaves a free fragment below confidence 0.5; the more confident of the
  # two assemblies is kept: real dev 70.0 % against 43.7 % without, the 36 74.12 % against 76.44 %
  # (docs/results/real, 2026-12-22); `sare assemble --no-facet-prior` or eval.facet_prior=null: off
  facet_prior: {use: fallback}
  structure_time: 1.0      # read the heads on the noise (shape only): the sampled assembly's rotations are wrong at this scale
  batch_size: 8
  workers: 2               # the registrar registers a batch's objects in two processes, one core each (same results)
