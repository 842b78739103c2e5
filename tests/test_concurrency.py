"""Two processes on the same folders: the data root and the training directory are locked, so
concurrent runs finish with what one run writes (same weights, no orphan temporaries, no
duplicated metrics rows)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
from safetensors.torch import load_file

ROOT = Path(__file__).resolve().parents[1]
TINY = """base: {quickstart}
run: {{name: tiny, threads: 1, device: cpu}}
data:
  root: {root}
  generate: {{objects: 4, pieces: 2-3, fractures: 1, seed: 0, subset: everyday, fracturer: {{name: planar}}}}
  queries: 48
  allocator: {{name: area, min_per_part: 8}}
  max_eval_objects: 1
model:
  encoder: {{name: shapevae, width: 32, heads: 2, num_layers: 1, embed_dim: 16, num_freqs: 4, frozen: false, checkpoint: null}}
  backbone: {{name: dit, width: 32, num_layers: 2, heads: 2, ff_mult: 2, time_dim: 32, fourier_freqs: 4}}
  head_layer: 1
  surface_head: {{name: descriptor_mlp, points: 200, steps: 10}}
train: {{max_steps: 6, batch_size: 2, log_every: 1, checkpoint_every: 2}}
eval:
  sampler: {{name: euler, steps: 2, rigid_projection: true}}
  registrar: null
"""


def sare(*args: str) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "sare.cli.main", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def finish(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        _, err = p.communicate(timeout=600)
        assert p.returncode == 0, err


def temporaries(root: Path) -> list[Path]:
    return [p for p in root.rglob(".*") if ".tmp" in p.name or p.name.endswith(".old")]


def tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.mark.slow
def test_two_data_generate_runs_on_one_root_write_what_one_writes(tmp_path):
    args = ["--objects", "4", "--pieces", "2-3", "--fractures", "1", "--fracturer", "planar", "--quiet"]
    finish([sare("data", "generate", "--out", str(tmp_path / "both"), *args) for _ in range(2)])
    finish([sare("data", "generate", "--out", str(tmp_path / "one"), *args)])
    assert tree(tmp_path / "both") == tree(tmp_path / "one") and not temporaries(tmp_path)
    for rel in sorted(tree(tmp_path / "one")):
        if rel.endswith(".obj"):
            assert (tmp_path / "both" / rel).read_bytes() == (tmp_path / "one" / rel).read_bytes(), rel


@pytest.mark.slow
def test_two_concurrent_runs_of_one_recipe_finish_like_one_run(tmp_path):
    recipe = tmp_path / "tiny.yaml"
    recipe.write_text(TINY.format(quickstart=ROOT / "recipes" / "quickstart.yaml", root=tmp_path / "data"))
    finish([sare("run", str(recipe), f"run.out={tmp_path / 'both'}") for _ in range(2)])
    finish([sare("run", str(recipe), f"run.out={tmp_path / 'one'}")])

    both, one = tmp_path / "both", tmp_path / "one"
    assert tree(both) == tree(one), tree(both) ^ tree(one)
    assert not temporaries(tmp_path)
    (train_dir,) = [d for d in (both / "_train").iterdir() if d.is_dir()]
    a = load_file(str(train_dir / "model.safetensors"))
    b = load_file(str(one / "_train" / train_dir.name / "model.safetensors"))
    assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a)
    with (train_dir / "metrics.csv").open() as fh:
        steps = [row["step"] for row in csv.DictReader(fh)]
    assert steps == [str(s) for s in range(1, 7)]


def test_linking_one_checkpoint_into_a_point_from_concurrent_runs_never_fails(tmp_path):
    """Two runs finishing the same point link the checkpoint into it at once: a link made between
    the other's unlink and link must not fail (it did: the copy fallback met the same file)."""
    from concurrent.futures import ThreadPoolExecutor

    from sare.stages import _link

    src = tmp_path / "model.safetensors"
    src.write_bytes(bytes(range(256)) * 64)
    dst = tmp_path / "point" / "model.safetensors"
    dst.parent.mkdir()
    with ThreadPoolExecutor(4) as pool:
        for job in [pool.submit(_link, src, dst) for _ in range(400)]:
            job.result()
    assert dst.read_bytes() == src.read_bytes()
    assert not temporaries(tmp_path)
