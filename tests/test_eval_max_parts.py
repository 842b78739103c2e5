"""``eval.max_parts``: an evaluation reads objects with more fragments than training did, up to
what the checkpoint takes, and is refused in one line beyond it."""

from __future__ import annotations

import pytest

from sare.cli.main import main
from sare.config import RECIPES_DIR, load_recipe
from sare.errors import ConfigError, SareError
from sare.stages import _evaluate, make_dataset


@pytest.fixture(scope="module")
def six_pieces(tmp_path_factory):
    root = tmp_path_factory.mktemp("k6") / "data"
    assert main(["data", "generate", "--out", str(root), "--objects", "2", "--pieces", "6-6", "--fractures", "1", "--seed", "3",
                 "--val-fraction", "0", "--quiet"]) == 0
    return root


def test_eval_max_parts_reads_objects_beyond_data_max_parts(registry, six_pieces):
    """The quickstart trains on K <= 5, so its reader skips six-piece objects (an empty split);
    with eval.max_parts 8 the same recipe's evaluation reads them, all six fragments of each."""
    recipe = load_recipe(RECIPES_DIR / "quickstart.yaml", [f"data.root={six_pieces}"])
    with pytest.warns(UserWarning, match="skipped 2 fracture"), pytest.raises(SareError, match="split is empty"):
        make_dataset(recipe, registry, "train", train=False)
    dataset = make_dataset(recipe, registry, "train", train=False, max_parts=8)
    assert len(dataset) == 2
    assert [len(dataset.get(i).names) for i in range(len(dataset))] == [6, 6]


def test_eval_max_parts_beyond_the_checkpoint_is_refused_in_one_line(registry, six_pieces, tmp_path):
    from test_part_slots import _checkpoint

    from sare.plugins import load_plugins

    _checkpoint(registry, tmp_path / "narrow.safetensors", 8)
    recipe = load_recipe(RECIPES_DIR / "quickstart.yaml", [f"data.root={six_pieces}", "eval.max_parts=12"])
    with pytest.raises(ConfigError) as err:
        _evaluate(recipe, tmp_path / "eval", tmp_path / "narrow.safetensors", load_plugins(), progress=False)
    message = str(err.value)
    assert "\n" not in message and "eval.max_parts: 12" in message and "supports at most 8" in message and "model.max_parts >= 12" in message
