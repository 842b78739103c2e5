# The quickstart with twice the queries per object (M = 256 in training and evaluation).
# Measured on the 36 held-out fractures (docs/results/rotation/README.md, session 7):
# PA 47.73 % [38.5, 57.0] against 41.20 % for M = 128 (paired +6.5 [+0.8, +12.6]).
# The fracture head's masks on the registrar's dense samples get sharper: crisp-mask precision
# 0.20 -> 0.34. Training runs at 2.7 steps/s against 5.4, so about 20 minutes on 2 cores.
#   sare run recipes/quickstart_m256.yaml
base: quickstart.yaml
run:
  name: quickstart_m256
data:
  queries: 256
