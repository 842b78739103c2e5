"""Views of assemblies for people: GLB scenes, preview images, fracture and contact views, galleries."""

from sare.viz.views import query_views, write_views

__all__ = ["query_views", "write_views"]
