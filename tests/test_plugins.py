"""Plugin discovery: entry points, misspelled hooks, duplicates, --plugins-dir, autoload switch,
and the out-of-tree example plugin installed with pip."""

from __future__ import annotations

import importlib.metadata as md
import json
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import tomllib

from sare.errors import DuplicateComponentError, SareError, UnknownComponentError
from sare.hookspecs import hookimpl
from sare.plugins import SELF_DIST, canonical_name, load_plugins

ROOT = Path(__file__).resolve().parents[1]


class GoodPlugin:
    __name__ = "good_plugin"

    @hookimpl
    def register_components(self, register):
        register("encoder", "test_enc", "sare_toy_encoder.encoder:ToyMLPEncoder", "in-process test")


class MisspelledPlugin:
    __name__ = "misspelled"

    @hookimpl
    def register_componentz(self, register):  # typo: no such hook
        register("encoder", "never", "x:y")


class DuplicatePlugin:
    __name__ = "duplicate"

    @hookimpl
    def register_components(self, register):
        register("allocator", "area", "sare_allocators.allocators:UniformAllocator")


def test_builtins_come_from_entry_points_of_the_sare_distribution():
    dist = md.distribution(SELF_DIST)
    groups = {ep.name for ep in dist.entry_points if ep.group == "sare"}
    assert {"allocators", "shapevae", "dit", "heads", "samplers", "verifiers", "fracture", "readers"} <= groups
    plugins = load_plugins(autoload=False)
    entry = plugins.registry.get("allocator", "area")
    assert entry.provider == "allocators" and entry.version.startswith(f"{SELF_DIST} ")


def test_the_example_plugin_depends_on_the_frameworks_own_distribution():
    """"sare" on the package index is another project: a plugin naming it would pull that in."""
    root = Path(__file__).resolve().parent.parent
    ours = tomllib.loads((root / "pyproject.toml").read_text())["project"]["name"]
    needs = tomllib.loads((root / "plugins" / "sare-toy-encoder" / "pyproject.toml").read_text())["project"]["dependencies"]
    assert canonical_name(ours) == SELF_DIST != "sare"
    assert SELF_DIST in [canonical_name(re.split(r"[<>=!~;\[ ]", d)[0]) for d in needs]


def test_in_process_plugin_registers_through_the_hook():
    reg = load_plugins(extra=(GoodPlugin(),)).registry
    assert reg.get("encoder", "test_enc").provider == "good_plugin"


def test_misspelled_hook_fails_loudly():
    with pytest.raises(SareError, match="register_componentz"):
        load_plugins(extra=(MisspelledPlugin(),))


def test_duplicate_names_are_an_error_naming_both_providers():
    with pytest.raises(DuplicateComponentError, match="allocators.*duplicate"):
        load_plugins(extra=(DuplicatePlugin(),))


def test_unknown_name_lists_available_and_close_match(registry):
    with pytest.raises(UnknownComponentError) as info:
        registry.build("encoder", {"name": "shapevea"}, key="model.encoder")
    msg = str(info.value)
    assert "Did you mean 'shapevae'" in msg and "shapevae" in msg.split("Available")[1] and "\n" not in msg


def test_unknown_key_reports_full_key_and_close_match(registry):
    with pytest.raises(SareError, match=r"model\.encoder\.widht'\. Did you mean 'width'"):
        registry.build("encoder", {"name": "shapevae", "widht": 3}, key="model.encoder")


def test_plugins_dir_registers_unpackaged_files(tmp_path):
    (tmp_path / "my_alloc.py").write_text(textwrap.dedent('''
        from sare.hookspecs import hookimpl
        from sare_allocators.allocators import UniformAllocator

        class Half(UniformAllocator):
            pass

        @hookimpl
        def register_components(register):
            register("allocator", "half", Half, "from a plugins dir")
    '''))
    reg = load_plugins(plugins_dir=tmp_path).registry
    assert reg.build("allocator", {"name": "half"}, key="data.allocator").allocate([1, 1], 4) == [2, 2]


def _run(args, **kw):
    return subprocess.run([sys.executable, "-m", "sare.cli.main", *args], capture_output=True, text=True, **kw)


def test_example_plugin_installed_via_pip_is_discovered(tmp_path):
    """pip-install plugins/sare-toy-encoder into a throwaway target and load it as an entry point."""
    target = tmp_path / "site"
    source = shutil.copytree(ROOT / "plugins" / "sare-toy-encoder", tmp_path / "src")  # pip builds in place
    pip = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--target", str(target), str(source)],
        capture_output=True, text=True,
    )
    assert pip.returncode == 0, pip.stderr[-2000:]
    env = {"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"}
    listed = _run(["plugins", "--json"], env=env)
    assert listed.returncode == 0, listed.stderr
    rows = json.loads(listed.stdout)
    assert {"kind": "encoder", "name": "toy_mlp", "provider": "toy_encoder", "version": "sare-toy-encoder 0.1.0"}.items() <= next(r for r in rows if r["name"] == "toy_mlp").items()
    assert {"kind", "name", "provider", "version"} <= set(rows[0])
    disabled = _run(["plugins", "--json"], env={**env, "SARE_DISABLE_PLUGIN_AUTOLOAD": "1"})
    assert "toy_mlp" not in disabled.stdout and "shapevae" in disabled.stdout
    built = _run(["config", str(ROOT / "recipes" / "quickstart.yaml"), "model.encoder={name: toy_mlp, latent_dim: 16}"], env=env)
    assert built.returncode == 0, built.stderr
    code = (
        "from sare.plugins import load_plugins; from sare.model.build import build_model; from sare.config import load_recipe;"
        f"r = load_recipe('{ROOT / 'recipes' / 'quickstart.yaml'}', ['model.encoder={{name: toy_mlp, latent_dim: 16}}']);"
        "m = build_model(r.model, load_plugins().registry); print(type(m.encoder).__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.stdout.strip() == "ToyMLPEncoder", out.stderr[-2000:]


def test_plugins_table_fits_80_columns_without_breaking_names(monkeypatch, capsys):
    from sare.cli.main import main

    monkeypatch.setenv("COLUMNS", "80")
    assert main(["plugins"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert max(len(line) for line in lines) <= 80
    cells = [line.split() for line in lines]
    for entry in load_plugins().registry:  # every name whole, on its own row, the kind once per group
        assert any(entry.name in row[:2] for row in cells), entry.name
    assert sum(row[:1] == ["encoder"] for row in cells) == 1
    assert "(from sare-toy-encoder 0.1.0)" in " ".join(out.split()) and f"built-in: {SELF_DIST} 0.1.0" in out
