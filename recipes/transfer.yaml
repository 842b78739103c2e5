# Transfer to real objects (issue 13): train only on generated data, evaluate on meshes the
# generator did not make. Four training-data variants, one held-out real-object set:
#   today's 8 families, smooth fractures | rough fractures | 18 families (+ stretch, random up axes) | both
# The held-out set: the sample meshes the pymeshlab wheel ships (bunny, cow, airplane, bone, ...),
# fractured by `sare data generate --mesh` (pymeshlab is never imported):
#   python benchmarks/transfer_meshes.py --out data/transfer_real
#   sare run recipes/transfer.yaml          # the set elsewhere: edit eval.root below
# 4 trainings, 8 evaluations: each checkpoint on the real-object set and (eval.root: null) on its
# own generated held-out objects (the issue's "no more than 2 PA points lost there").
base: quickstart_2400.yaml
run:
  name: transfer
data:
  root: data/transfer/${data.generate.fracturer.name}_${data.generate.shapes.families}
  generate:
    shapes: {families: classic}
sweep:
  data.generate.fracturer: [{name: voronoi}, {name: rough}]
  data.generate.shapes: [{families: classic}, {families: all, stretch: 0.3, random_up: true}]
  eval.root: [data/transfer_real, null]
