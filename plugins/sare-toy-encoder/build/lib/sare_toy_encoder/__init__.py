"""An example third-party sare plugin: registers the ``toy_mlp`` encoder."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register("encoder", "toy_mlp", "sare_toy_encoder.encoder:ToyMLPEncoder", "per-query MLP on xyz + normal + fragment mean (example plugin)")
