"""Registrars: rigid poses from registering predicted mating fracture surfaces (``fracture_match``),
and the assemblies that chain its registrations into poses (kind ``assembly``)."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register(
        "registrar",
        "fracture_match",
        "sare_registrars.fracture_match:FractureMatch",
        "pairwise registration of predicted fracture patches of predicted contacts, chained into poses by its assembly",
    )
    register(
        "assembly",
        "greedy",
        "sare_registrars.greedy:Greedy",
        "grows the assembly from the anchor, each fragment registered against the fracture surface left exposed",
    )
    register(
        "assembly",
        "tree",
        "sare_registrars.tree:Tree",
        "registers every predicted contact pair, chains the best along a maximum-score spanning tree",
    )
