"""Registrars: rigid poses from registering predicted mating fracture surfaces (``fracture_match``)."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register(
        "registrar",
        "fracture_match",
        "sare_registrars.fracture_match:FractureMatch",
        "pairwise registration of predicted fracture patches of predicted contacts, then a spanning tree from the anchor",
    )
