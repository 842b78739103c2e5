"""Sweep launchers: ``local`` runs point jobs in this process or in N spawned worker processes;
``submitit`` submits them as Slurm jobs (or local subprocesses) through submitit."""

from sare.hookspecs import hookimpl


@hookimpl
def register_components(register):
    register("launcher", "local", "sare_launchers.local:LocalLauncher", "point jobs in N local worker processes (spawn)")
    register("launcher", "submitit", "sare_launchers.slurm:SubmititLauncher", "point jobs as Slurm jobs through submitit (pip install 'sare[slurm]')")
