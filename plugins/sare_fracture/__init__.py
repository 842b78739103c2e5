"""Fracture generators: ``voronoi`` (smoothly warped Voronoi cells), ``rough`` (multi-scale ridged facets), ``planar``."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register(
        "fracturer",
        "voronoi",
        "sare_fracture.voronoi:VoronoiFracturer",
        "Voronoi cells bent by a smooth invertible warp: watertight pieces, rough mating fracture surfaces",
    )
    register(
        "fracturer",
        "rough",
        "sare_fracture.voronoi:RoughFracturer",
        "Voronoi cells warped by multi-scale ridged waves: faceted, jagged mating surfaces (watertight pieces)",
    )
    register("fracturer", "planar", "sare_fracture.voronoi:PlanarFracturer", "plain Voronoi cells: planar fracture surfaces")
