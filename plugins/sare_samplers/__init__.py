"""Flow samplers: ``euler`` (first pass) and ``refine`` (SARe-Refine second pass)."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register("sampler", "euler", "sare_samplers.samplers:EulerSampler", "Euler steps t=1->0, hard-clamped anchor")
    register("sampler", "refine", "sare_samplers.samplers:RefineSampler", "RePaint-style stable-mask blending (SARe-Refine)")
