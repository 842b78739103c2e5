# Structural heads on the paper's task (rotated fragments): what the structure predictions are
# worth to the rotation path. One training of the quickstart (fracture + contact + partner heads),
# five evaluations of it on the same held-out objects:
#   flow only (no registrar) | registrar on the predicted heads: fracture/partner and contact,
#   fracture/partner only (all pairs), contact only (all points) | no learned structure
#   sare run recipes/ablation_heads.yaml
# The paper's Fig. 5a trains without heads / with one / with both (PA 88.43 / 90.24 / 93.16 /
# 94.81 %); its training-side variant is `-m 'model.heads=[],[fracture],[contact],[fracture,contact]'`
# with `eval.registrar=null` (the registrar needs the heads). Paper size: `base: sare_gen.yaml`.
base: quickstart_2400.yaml
run:
  name: ablation_heads
  jobs: 2
  threads: 1
sweep:
  eval:
    - {registrar: null}
    - {registrar_labels: predicted}
    - {registrar_labels: predicted_fracture}
    - {registrar_labels: predicted_contact}
    - {registrar_labels: none}
eval:
  workers: 1
