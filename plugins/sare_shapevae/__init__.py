"""Hunyuan3D-2 ShapeVAE point cross-attention encoder (the paper's frozen shape encoder)."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register("encoder", "shapevae", "sare_shapevae.encoder:ShapeVAEEncoder", "Hunyuan3D-2 ShapeVAE encoder, loads public weights")
