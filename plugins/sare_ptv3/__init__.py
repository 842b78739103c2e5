"""Point Transformer V3 encoder (pure PyTorch, Pointcept parameter layout): encoder ``ptv3``."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register(
        "encoder",
        "ptv3",
        "sare_ptv3.encoder:PTv3Encoder",
        "Point Transformer V3 U-Net on each fragment's dense samples + queries (pure torch, CPU-trainable)",
    )
