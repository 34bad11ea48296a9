"""scripts/bench.py's counts (not its timings, which are measured, not tested): what
the contacts kernel visits, and how fast the bodies use up their half skin."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def bench():
    path = Path(__file__).resolve().parents[1] / "scripts" / "bench.py"
    spec = importlib.util.spec_from_file_location("dembox_bench", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_counts_of_a_short_flow_are_consistent(bench):
    # 64 bricks (one column of the bench lattice) in the channel, after 0.3 s: on the
    # slope, touching one another and the plates
    m = bench.measure(64, 1, 0.3, 0.005, 1, walls=True)
    assert m["touching_per_body"] > 0.5
    # a touching group is never proven apart: every one is listed for evaluation
    assert m["listed_cold_per_body"] + m["listed_hot_per_body"] >= m["touching_per_body"]
    # the blocks not proven apart whole are among the blocks, and hold every listed group
    assert m["open_blocks_per_body"] <= m["blocks_per_body"]
    assert m["open_blocks_per_body"] > 0.0
    # the fastest body's pace bounds the mean one's, and the rebuilds of the replay: a
    # rebuild comes when some body's displacement since the last one, at most the sum of
    # its step bounds, passes half the skin, so over the replay's steps the sum of the
    # largest step bounds (in half skins) is at least the number of rebuilds less one
    assert m["half_skins_per_1000_fastest"] >= m["half_skins_per_1000_mean"] > 0.0
    steps = m["phase_steps"]
    assert m["phase_rebuilds"] >= 1
    assert m["half_skins_per_1000_fastest"] * steps / 1000.0 >= m["phase_rebuilds"] - 1
