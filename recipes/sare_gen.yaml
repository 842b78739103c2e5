# SARe-Gen at paper size (for GPUs): ShapeVAE (frozen, Hunyuan3D-2 weights), RPF-size DiT,
# fracture + contact heads at layer 4, M = 5120 area-adaptive queries, 200 epochs, batch 32.
run:
  name: sare_gen
  out: runs
  seed: 0
  device: auto
  stages: [data, train, eval]
data:
  root: data/breaking_bad
  generate: null            # point data.root at a Breaking Bad folder (or set data.generate)
  reader: {name: breaking_bad, subset: everyday, min_parts: 2, max_parts: 50}
  queries: 5120
  dense_per_query: 20       # Hunyuan3D trained with 20 surface samples per latent query
  allocator: {name: area, min_per_part: 20}
  max_parts: 50
  random_rotation: true
model:
  encoder:
    name: shapevae
    width: 1024
    heads: 16
    num_layers: 8
    embed_dim: 64
    frozen: true
    checkpoint: weights/hunyuan3d-vae-v2-0-withencoder/model.fp16.safetensors
    frame: box             # each fragment in its own [-1, 1] box, as Hunyuan3D-2 trained (object-normalised coordinates are off its range)
  backbone: {name: dit, width: 512, num_layers: 6, heads: 8, ff_mult: 4}
  heads:
    - {name: fracture, weight: 0.01}
    - {name: contact, weight: 0.01}
  head_layer: 4
  max_parts: 64
train:
  epochs: 200
  batch_size: 32
  lr: 1.0e-4
  min_lr: 1.0e-5
  constant_fraction: 0.5
  grad_clip: 1.0
  checkpoint_every: 1000
  precision: bf16         # AMX / tensor cores: 2.1-2.6x faster training at this width on CPU, PA kept (benchmarks/README.md)
eval:
  split: val
  precision: bf16         # sampling 3.2-3.4x faster; the field differs from fp32 by 3.3e-3
  sampler: {name: euler, steps: 50}
  protocol: garf
  buckets: [[2, 20], [21, 50]]
  # The rotation path from the structure heads plus geometry (off here: the paper's setting).
  # Switch it on with `eval.registrar={name: fracture_match}` (it grows the assembly against the
  # fracture surface the placed fragments leave exposed); add `model.surface_head={name:
  # descriptor_mlp}` so it finds the fracture surfaces on its dense samples, and
  # `eval.structure_time=1.0` to read the heads on the noise rather than on the sampled assembly.
  # `{name: partner}` in model.heads gives per-pair patches to `{name: fracture_match, assembly:
  # tree}` (docs/registrar.md). `eval.flow_check=true` lets the flow check the registrar's
  # assembly: each placed fragment's confidence is scaled by how little the denoiser moves it.
  registrar: null
