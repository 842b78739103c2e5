"""sare: Structure-Aware Reassembly, a plugin framework for learned 3D fragment reassembly."""

__version__ = "0.1.0"
