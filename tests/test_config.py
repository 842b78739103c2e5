"""Recipes: inheritance, overrides, typed fixed sections, sweep expansion (recipe ``sweep:`` == ``-m``)."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_train import data_root  # noqa: F401 (a fixture)

from sare.config import load_recipe
from sare.errors import ConfigError
from sare.sweep_points import expand, point_label


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_base_chain_own_keys_win_and_lists_replace(tmp_path):
    child = write(tmp_path / "child.yaml", "base: quickstart.yaml\nrun: {name: child}\nmodel: {heads: [contact, fracture]}\ntrain: {lr: 0.5}\n")
    r = load_recipe(child)
    assert r.run.name == "child"
    assert r.train.lr == 0.5  # own key
    assert r.data.queries == 128  # from quickstart.yaml
    assert r.train.epochs == 200  # from sare_gen.yaml, quickstart's base
    assert list(r.model.heads) == ["contact", "fracture"]  # lists replace, they do not merge
    assert r.model.encoder.width == 64  # component node inherited as a whole


def test_base_resolved_next_to_the_recipe_first(tmp_path):
    write(tmp_path / "mine.yaml", "run: {name: mine, seed: 7}\n")
    r = load_recipe(write(tmp_path / "child.yaml", "base: mine.yaml\nrun: {out: elsewhere}\n"))
    assert (r.run.name, r.run.seed, r.run.out) == ("mine", 7, "elsewhere")


def test_circular_base_is_a_config_error(tmp_path):
    write(tmp_path / "a.yaml", "base: b.yaml\n")
    write(tmp_path / "b.yaml", "base: a.yaml\n")
    with pytest.raises(ConfigError, match="circular"):
        load_recipe(tmp_path / "a.yaml")


def test_unknown_key_in_a_fixed_section_names_key_and_close_match(tmp_path):
    with pytest.raises(ConfigError) as exc:
        load_recipe("recipes/quickstart.yaml", ["train.lrr=1"])
    msg = str(exc.value)
    assert "train.lrr" in msg and "'lr'" in msg and "\n" not in msg
    with pytest.raises(ConfigError, match=r"train\.lrr.*'lr'"):
        load_recipe(write(tmp_path / "bad.yaml", "base: quickstart.yaml\ntrain: {lrr: 1}\n"))


def test_wrong_type_is_a_config_error():
    with pytest.raises(ConfigError, match="train.max_steps"):
        load_recipe("recipes/quickstart.yaml", ["train.max_steps=many"])


def test_overrides_parse_yaml_values():
    r = load_recipe("recipes/quickstart.yaml", ["model.heads=[]", "eval.registrar=null", "eval.queries=256", "data.frac_tau=null", "model.encoder.name=ptv3"])
    assert list(r.model.heads) == [] and r.eval.queries == 256 and r.data.frac_tau is None
    assert dict(r.model.encoder) == {"name": "ptv3"}  # another name replaces the node (tests/test_seams.py: the merge rule)


def test_recipe_sweep_and_multi_give_the_same_points(tmp_path):
    swept = write(tmp_path / "s.yaml", "base: quickstart.yaml\neval: {registrar: null}\nsweep:\n  model.head_layer: [1, 3]\n  model.heads: [[], [fracture, contact]]\n")
    a = expand(load_recipe(swept))
    b = expand(load_recipe("recipes/quickstart.yaml", ["eval.registrar=null"]), ["model.head_layer=1,3", "model.heads=[],[fracture,contact]"])
    assert [p.overrides for p in a] == [p.overrides for p in b]
    assert [p.label for p in a] == ["head_layer=1,heads=none", "head_layer=1,heads=fracture+contact",
                                    "head_layer=3,heads=none", "head_layer=3,heads=fracture+contact"]
    assert [p.recipe.model.head_layer for p in a] == [1, 1, 3, 3]
    assert list(a[1].recipe.model.heads) == ["fracture", "contact"] and list(a[0].recipe.model.heads) == []
    assert all(not p.recipe.sweep for p in a)  # a point is a plain recipe


def test_sweeping_a_component_node_replaces_it_whole():
    points = expand(load_recipe("recipes/ablation_encoder.yaml"))
    encoders = [dict(p.recipe.model.encoder) for p in points]
    assert encoders[2] == {"name": "ptv3"}  # no shapevae keys leak into the ptv3 node
    assert encoders[0]["width"] == 64
    assert [p.label for p in points][2:] == ["encoder=ptv3,eval=registrar=None", "encoder=ptv3,eval=registrar_labels=predicted"]


def test_multi_on_an_unknown_key_fails():
    with pytest.raises(ConfigError, match=r"model\.head_layr.*'head_layer'"):
        expand(load_recipe("recipes/quickstart.yaml"), ["model.head_layr=1,2"])


def test_point_label_of_no_overrides():
    assert point_label({}) == "default"
    assert len(expand(load_recipe("recipes/quickstart.yaml"))) == 1


def test_a_registrar_reading_heads_the_model_lacks_fails_at_load():
    with pytest.raises(ConfigError, match=r"registrar_labels 'predicted' reads the contact head.*eval\.registrar=null"):
        load_recipe("recipes/quickstart.yaml", ["model.heads=[fracture]"])
    with pytest.raises(ConfigError, match=r"'predicted_fracture' reads the fracture or partner head"):
        load_recipe("recipes/quickstart.yaml", ["model.heads=[contact]", "eval.registrar_labels=predicted_fracture"])
    for fine in (["model.heads=[contact]", "eval.registrar_labels=predicted_contact"], ["model.heads=[]", "eval.registrar_labels=none"],
                 ["model.heads=[partner, contact]"]):
        load_recipe("recipes/quickstart.yaml", fine)


RECIPES = Path(__file__).resolve().parents[1] / "recipes"


@pytest.mark.parametrize("recipe", sorted(p.name for p in RECIPES.glob("*.yaml")))
def test_every_shipped_recipe_plans_its_points(recipe, data_root, tmp_path, capsys):  # noqa: F811
    """Each recipe in recipes/ loads, expands and resolves every component it names (a dry run:
    train keys computed, nothing trained). A recipe that reads existing data (no data.generate)
    is pointed at a small generated set."""
    from sare.cli.main import main

    data = [] if load_recipe(RECIPES / recipe).data.generate else [f"data.root={data_root}"]
    assert main(["run", str(RECIPES / recipe), f"run.out={tmp_path}", *data, "--dry-run"]) in (0, None)
    assert "train key" in capsys.readouterr().out
