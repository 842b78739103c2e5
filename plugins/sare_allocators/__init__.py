"""Query-budget allocators: ``area`` (paper, area-adaptive) and ``uniform`` (ablation)."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register("allocator", "area", "sare_allocators.allocators:AreaAllocator", "M_i ∝ surface area, minimum per fragment")
    register("allocator", "uniform", "sare_allocators.allocators:UniformAllocator", "M/K per fragment")
