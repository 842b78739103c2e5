# Encoder x structural heads (paper Fig. 5a): ShapeVAE vs PTv3, each without and with the
# fracture + contact heads (paper, PTv3: 75.32 -> 87.62 % PA; ShapeVAE: 88.43 -> 94.81 %).
# Four trainings; the small ShapeVAE is the quickstart's, PTv3 uses the ptv3 plugin's CPU defaults.
#   sare run recipes/ablation_encoder.yaml
# Paper size: `base: sare_gen.yaml` and use the frozen pretrained ShapeVAE
# node of sare_gen.yaml and RPF's PTv3 (enc_depths [2,2,2,6,2], enc_channels [32,64,128,256,512], ...).
base: quickstart.yaml
run:
  name: ablation_encoder
  jobs: 2
sweep:
  model.encoder:           # the same name merges into quickstart's node; another name replaces it
    - {name: shapevae}
    - {name: ptv3}
  model.heads: [[], [fracture, contact]]
