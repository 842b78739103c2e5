"""Fracture generators: ``voronoi`` (smoothly warped Voronoi cells), ``rough`` (multi-scale ridged facets), ``planar``,
``modes`` (fracture modes of a tet mesh broken by an impact, as Breaking Bad was made)."""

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
    register(
        "fracturer",
        "modes",
        "sare_fracture.modes:ModesFracturer",
        "fracture modes of a tet mesh broken by a random impact (after Sellan et al. 2022, as Breaking Bad): tet-facet surfaces, debris",
    )
    register("fracturer", "planar", "sare_fracture.voronoi:PlanarFracturer", "plain Voronoi cells: planar fracture surfaces")
