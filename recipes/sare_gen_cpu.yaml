# SARe-Gen alone on the paper's task at CPU scale: how far the rectified flow itself places randomly
# rotated fragments (flow only, the paper's protocol: no registrar), and how fast that grows with
# training, for reading the slope before a GPU run (docs/results/sare_gen_cpu/).
#
# Against the quickstart: 16x the training objects (the generator makes them cheaply; 3200
# train / 800 val, one fracture each), every fragment in its own principal-axes frame, 10x the
# steps. Measured levers (5000 steps, 800 training objects, the quickstart's 36 held-out fractures):
# principal-axes frames 36.8 % [30.6, 43.6] against 32.8 % [28.4, 37.7] with arbitrary frames (flow
# loss 0.063 against 0.083), and the model reaches 55 % on its training objects against 37 % held
# out, so data, not capacity, limited it there. This recipe: 41.34 % [35.1, 47.2] at 12000 steps (left in
# place 31.39 %), the median free rotation error still 89° (docs/results/sare_gen_cpu/).
base: quickstart.yaml
run:
  name: sare_gen_cpu
data:
  root: data/sare_gen_cpu
  generate: {objects: 4000, pieces: "2-5", fractures: 1, seed: 100, subset: everyday, fracturer: {name: voronoi}}
  max_eval_objects: 40
  # each fragment (the anchor too) in its own principal-axes frame: the inputs no longer depend on
  # how a fragment arrives turned, so the flow learns one map from shapes to poses instead of also
  # having to undo an arbitrary rotation (paper: raw input frames; a documented departure)
  canonical: pca
model:
  surface_head: null       # no registrar reads it here
train:
  max_steps: 12000         # about 70 min on one thread of the 2-core machine (~2.9 step/s with another job beside it)
  checkpoint_every: 2000
eval:
  registrar: null          # the flow alone; eval.registrar={name: fracture_match} adds the registrar on the query heads
  facet_prior: null
