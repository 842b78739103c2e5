# Encoder x structural heads (paper Fig. 5a: PTv3 75.32 -> 87.62 % PA without -> with the heads;
# ShapeVAE 88.43 -> 94.81 %), on the paper's task (rotated fragments). On this task the heads act
# through the registrar, so each encoder is trained once with the quickstart's heads and evaluated
# twice on the same held-out objects: the flow alone (eval.registrar=null) and the registrar on
# its predicted heads. The ShapeVAE training is quickstart_2400.yaml's (shared when run.out is).
#   sare run recipes/ablation_encoder.yaml
# Training-side variant (the paper's: retrain without the heads, flow only):
#   sare run recipes/ablation_encoder.yaml -m 'model.heads=[]' 'eval={registrar: null}'
# Paper size: `base: sare_gen.yaml` with the frozen pretrained ShapeVAE node of sare_gen.yaml and
# RPF's PTv3 (enc_depths [2,2,2,6,2], enc_channels [32,64,128,256,512], ...).
base: quickstart_2400.yaml
run:
  name: ablation_encoder
  jobs: 2
  threads: 1
sweep:
  model.encoder:           # the same name merges into quickstart's node; another name replaces it
    - {name: shapevae}
    - {name: ptv3}
  eval:
    - {registrar: null}
    - {registrar_labels: predicted}
eval:
  workers: 1
