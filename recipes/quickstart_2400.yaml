# The CPU quickstart at 2400 training steps: the base of the recipes whose results were measured
# at that budget (the ablations, SARe-Refine, the RPF baseline, transfer; docs/results/), so that
# rerunning one reproduces its table. They share this one training through run.out (same train
# key). The quickstart itself trains 1200 steps, which measured as good on its held-out objects in
# half the time (recipes/quickstart.yaml, train.max_steps).
#
# Sweeps on this base that run two points at once on the 2-core machine set run.jobs: 2,
# run.threads: 1 and eval.workers: 1: one thread and one registrar process per point.
base: quickstart.yaml
run:
  name: quickstart_2400
train:
  max_steps: 2400
eval:
  facet_prior: null        # its tables were measured without the quickstart's facet-prior fallback
