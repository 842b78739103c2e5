"""RPF-style point-cloud DiT backbone."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register("backbone", "dit", "sare_dit.dit:PointDiT", "part-wise + global attention, GEGLU, adaLN(t), qk RMS-norm")
