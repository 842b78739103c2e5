# Test-time query budget (paper Table 5): ONE checkpoint trained with M = data.queries = 128,
# evaluated with M = 64, 128, 256 (time per object is in the table). The paper trains with
# M = 5120 and evaluates M = 2560 / 5120 / 10240 (0.79 / 1.03 / 3.13 s per object, PA 93.06 /
# 94.81 / 95.19 %); at paper size: `base: sare_gen.yaml` and `eval.queries: [2560, 5120, 10240]`.
#   sare run recipes/testtime_scaling.yaml
base: quickstart_2400.yaml
run:
  name: testtime_scaling
sweep:
  eval.queries: [64, 128, 256]
