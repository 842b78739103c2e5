"""Sweep launchers: ``local`` runs point jobs in this process or in N spawned worker processes."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register("launcher", "local", "sare_launchers.local:LocalLauncher", "point jobs in N local worker processes (spawn)")
