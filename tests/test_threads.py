"""``run.threads``: a number is used as given; unset, the count follows the cores and the load."""

from __future__ import annotations

import torch

from sare import stages
from sare.threads import choose


def test_unset_threads_follow_the_load():
    assert choose(None, available=2, load=0.1) == (2, "run.threads unset: 2 cores, 1-min load 0.1")
    assert choose(None, available=2, load=3.5)[0] == 1  # a loaded 2-core machine: one thread
    assert choose(None, available=16, load=4.2)[0] == 12
    assert choose(None, available=4, load=0.0)[0] == 4
    assert choose(3, available=2, load=9.0) == (3, "run.threads")


def test_the_stage_says_how_many_threads_it_uses(capsys):
    before = torch.get_num_threads()
    try:
        stages.set_threads(1)
        assert torch.get_num_threads() == 1 and capsys.readouterr().out == "threads: 1 (run.threads)\n"
        stages.set_threads(None)
        out = capsys.readouterr().out
        assert out.startswith(f"threads: {torch.get_num_threads()} (run.threads unset: ") and "load" in out
    finally:
        torch.set_num_threads(before)
