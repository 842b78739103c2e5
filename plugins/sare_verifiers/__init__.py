"""Geometric verifiers of predicted contact edges: ``voxel`` (SARe-Refine's check)."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register(
        "verifier",
        "voxel",
        "sare_verifiers.voxel:VoxelVerifier",
        "rejects interpenetrating pairs, keeps pairs whose fracture regions meet; components = subassemblies",
    )
