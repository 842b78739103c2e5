# SARe-Gen vs SARe-Refine (paper Table 4): one checkpoint, evaluated without and with the
# refine pass. `sare report` adds refine_comparison.md: means over the objects whose first-pass
# PA < 95 % and over all objects. At paper size: `base: sare_gen.yaml`.
base: quickstart_2400.yaml
run:
  name: sare_refine
data:
  # the second pass marks verified fragments known (s_i = 1) without clamping them; training must
  # see that too, or e_known(1) is only ever the clamped anchor's. Half the training objects get a
  # random connected subset marked known (the paper does not give the rate; 0.5 is ours).
  known_prob: 0.5
eval:
  refine_sampler: {name: refine, steps: 20, alpha: 0.5, rigid_projection: true}
  # voxels no finer than the dense-sample spacing (about 0.17 normalised units at M = 128)
  verifier: {name: voxel, threshold: 0.5, top_k: 2, voxel_size: 0.2, tau_overlap: 0.3}
sweep:
  eval.refine: [false, true]
