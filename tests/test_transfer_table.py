"""benchmarks/transfer_table.py: variants read from resolved recipes; paired differences on the real
and on the shared generated set, against hand counts."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from omegaconf import OmegaConf

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "transfer_table.py"


def _module():
    spec = importlib.util.spec_from_file_location("transfer_table", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _point(path: Path, fracturer: str, families: str, root: str | None, pas: list[float]) -> None:
    path.mkdir(parents=True)
    recipe = {"data": {"generate": {"fracturer": {"name": fracturer}, "shapes": {"families": families}}}, "eval": {"root": root}}
    OmegaConf.save(OmegaConf.create({"recipe": recipe}), path / "resolved.yaml")
    (path / "eval_done.json").write_text("{}")
    rows = [{"name": f"everyday/Cow/cow/fractured_{i}", "K": 2, "PA": pa, "baseline_PA": 0.5} for i, pa in enumerate(pas)]
    (path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_real_generated_and_common_columns(tmp_path):
    _point(tmp_path / "smooth" / "real", "voronoi", "classic", "data/real", [1.0, 0.5])
    _point(tmp_path / "smooth" / "gen", "voronoi", "classic", None, [0.5, 0.5, 0.5])
    _point(tmp_path / "rough" / "real", "rough", "classic", "data/real", [0.5, 0.5])
    _point(tmp_path / "qs" / "smooth", "voronoi", "classic", "data/quickstart", [1.0, 0.0, 0.5])
    _point(tmp_path / "qs" / "rough", "rough", "classic", "data/quickstart", [1.0, 0.5, 0.5])
    module = _module()
    doc = module.build([tmp_path / "smooth", tmp_path / "rough"], [tmp_path / "qs"])
    smooth, rough, smooth_all, _ = doc["variants"]
    assert smooth["real"]["PA"] == 0.75 and smooth["generated"]["PA"] == 0.5 and smooth["common"]["PA"] == 0.5
    assert "generated" not in rough and "real" not in smooth_all
    assert rough["real_minus_first"]["mean"] == -0.25            # (0 - .5) / 2
    assert abs(rough["common_minus_first"]["mean"] - 0.5 / 3) < 1e-12  # (0 + .5 + 0) / 3
    text = module.markdown(doc)
    assert "| 8 classic families, rough fractures | 66.7 [" in text and "+16.7 [" in text
