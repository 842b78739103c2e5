# RPF-style baseline: the same flow model without structural heads, with RPF's u-shaped
# time-step sampling, evaluated as RPF is: the flow alone, no registrar (it has no heads to read).
# RPF itself uses a PTv3 encoder (pretrained on overlap prediction); for that variant add
# `model.encoder={name: ptv3}` (CPU defaults) or RPF's PTv3 configuration at paper size.
#   sare run recipes/rpf_baseline.yaml
#   sare run recipes/rpf_baseline.yaml 'model.encoder={name: ptv3}' run.name=rpf_baseline_ptv3
# Paper size: `base: sare_gen.yaml`.
base: quickstart_2400.yaml
run:
  name: rpf_baseline
model:
  heads: []
train:
  timestep: u_shaped
eval:
  registrar: null
