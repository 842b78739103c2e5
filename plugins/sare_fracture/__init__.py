"""Fracture generators: ``voronoi`` (warped Voronoi cells, rough mating surfaces), ``planar``."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register(
        "fracturer",
        "voronoi",
        "sare_fracture.voronoi:VoronoiFracturer",
        "Voronoi cells bent by a smooth invertible warp: watertight pieces, rough mating fracture surfaces",
    )
    register("fracturer", "planar", "sare_fracture.voronoi:PlanarFracturer", "plain Voronoi cells: planar fracture surfaces")
