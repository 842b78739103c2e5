"""Structural heads on intermediate flow tokens (fracture region, contact graph, partner) and a
surface head on dense samples (fracture probability from local geometry)."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register("head", "fracture", "sare_heads.heads:FractureHead", "token MLP -> per-query fracture-region probability")
    register("head", "contact", "sare_heads.heads:ContactHead", "fragment pooling + pair scorer -> symmetric KxK contacts")
    register("head", "partner", "sare_heads.heads:PartnerHead", "query x fragment scorer -> which neighbour each query touches (K + none)")
    register("surface_head", "descriptor_mlp", "sare_heads.surface:DescriptorMLP", "local-geometry MLP -> per-sample fracture probability on dense samples")
