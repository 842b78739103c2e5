"""``submitit`` launcher: each job of a sweep is one Slurm job (extra ``sare[slurm]``).

Jobs are submitted as one array (``executor.batch()``), at most ``jobs`` running at once
(``slurm_array_parallelism``), and awaited, with a line of done/failed/running/waiting counts
every ``progress_seconds`` (``train.progress_seconds``, the pace of training and evaluation
lines) on this process's stdout, which has no other sign of life while they run. A job that trains with DDP spawns its workers
itself (``run.train_processes``), so one Slurm task per job asks for all the node's GPUs the
workers use (``gpus_per_node``). ``cluster: local`` runs the same submission path as
subprocesses on this machine, without Slurm.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from sare.errors import ConfigError, SareError
from sare.interfaces import Launcher
from sare.progress import PROGRESS_SECONDS
from sare_launchers.watch import wait_for

R = TypeVar("R")
CLUSTERS = ("slurm", "local", "debug")


class SubmititLauncher(Launcher):
    """``folder``: where submitit keeps pickles and each job's stdout/stderr (``%j`` is the job
    id; default ``<run.out>/_submitit/%j``, beside the runs, never the working directory; ``out``
    is run.out, given by the sweep); ``cluster``: ``slurm``, ``local`` or ``debug`` (in this process), None: Slurm when
    ``sbatch`` is on the PATH, else local. ``setup``: shell lines run before each job (e.g.
    ``source .venv/bin/activate``); ``slurm``: further sbatch options (``{account: x, qos: y}``);
    ``progress_seconds`` comes from the sweep (``train.progress_seconds``)."""

    own_output = True
    REQUIRES = "submitit"
    TEST_CONFIG = {"cluster": "debug"}  # the conformance tests run the submission path in this process

    def __init__(self, jobs: int = 1, folder: str | None = None, cluster: str | None = None, partition: str | None = None,
                 timeout_min: int = 1440, gpus_per_node: int = 0, cpus_per_task: int | None = None, mem_gb: float | None = None,
                 setup: tuple[str, ...] = (), slurm: dict[str, Any] = {}, out: str = "runs",  # noqa: B006 (recipe schema; the registry copies the default)
                 progress_seconds: float = PROGRESS_SECONDS):
        if jobs < 1:
            raise ValueError(f"jobs must be >= 1, got {jobs}")
        if cluster is not None and cluster not in CLUSTERS:
            raise ConfigError(f"run.launcher.cluster: '{cluster}' is not one of {', '.join(CLUSTERS)} (or null: Slurm when available)")
        self.progress_seconds = progress_seconds
        self.jobs, self.folder, self.cluster = jobs, folder if folder is not None else str(Path(out) / "_submitit" / "%j"), cluster
        self.parameters: dict[str, Any] = {
            "timeout_min": timeout_min, "gpus_per_node": gpus_per_node, "cpus_per_task": cpus_per_task, "mem_gb": mem_gb,
            "nodes": 1, "tasks_per_node": 1, "name": "sare", "slurm_partition": partition, "slurm_array_parallelism": jobs,
            "slurm_setup": list(setup) or None, "slurm_additional_parameters": dict(slurm) or None,
        }

    def executor(self) -> Any:
        """The configured ``submitit.AutoExecutor``."""
        try:
            import submitit
        except ImportError:
            raise SareError("run.launcher: 'submitit' needs the submitit package: pip install 'sare[slurm]'") from None
        executor = submitit.AutoExecutor(folder=self.folder, cluster=self.cluster)
        executor.update_parameters(**self.parameters)
        return executor

    def launch(self, jobs: Sequence[Callable[[], R]]) -> list[R]:
        if not jobs:
            return []
        import submitit

        executor = self.executor()
        with executor.batch():
            submitted = [executor.submit(job) for job in jobs]
        wait_for(submitted, seconds=self.progress_seconds)
        results = []
        for job in submitted:
            try:
                results.append(job.result())
            except (submitit.core.utils.FailedJobError, submitit.core.utils.UncompletedJobError) as exc:
                first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise SareError(f"submitit job {job.job_id} did not finish ({first}); its log: {job.paths.stderr}; rerun the same command to resume the unfinished points") from None
        return results
