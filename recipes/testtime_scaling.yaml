# Test-time query budget (paper Table 5): ONE checkpoint trained with M = data.queries = 128,
# evaluated with M = 64, 128, 256 (time per object is in the table). The paper trains with
# M = 5120 and evaluates M = 2560 / 5120 / 10240 (0.79 / 1.03 / 3.13 s per object, PA 93.06 /
# 94.81 / 95.19 %); at paper size: `base: sare_gen.yaml` and `eval.queries: [2560, 5120, 10240]`.
#   sare run recipes/testtime_scaling.yaml
base: quickstart.yaml
run:
  name: testtime_scaling
train:
  max_steps: 2400         # the budget its results were measured at (the quickstart trains 1200 since session 15)
sweep:
  eval.queries: [64, 128, 256]
