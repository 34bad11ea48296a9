"""`dembox check` and `dembox info` through click's CliRunner."""
from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from dembox.cli import main
from dembox.fills import fill_report
from dembox.scenario import load_scenario
from dembox.stages import stage_report

REPO = Path(__file__).resolve().parents[1]


def test_check_prints_the_fill_and_stage_reports():
    path = REPO / "scenarios" / "small_ordered_bevel.toml"
    r = CliRunner().invoke(main, ["check", str(path)])
    assert r.exit_code == 0, r.output
    sc = load_scenario(path)
    for line in fill_report(sc) + stage_report(sc):
        assert line in r.output.splitlines()
    assert "bulk density as placed" in r.output and "stages: " in r.output
    # the bodies of a fill are summarised; --all-bodies lists them all
    n = sc.fills[0].count
    assert f"and {n - 3} more bodies of fill '{sc.fills[0].name}'" in r.output
    assert f"[{n - 1}] {sc.fills[0].name}[{n - 1}]" not in r.output
    r = CliRunner().invoke(main, ["check", str(path), "--all-bodies"])
    assert r.exit_code == 0 and f"[{n - 1}] {sc.fills[0].name}[{n - 1}]" in r.output
    assert "more bodies of fill" not in r.output


def test_check_without_fills_or_stages_prints_no_report():
    r = CliRunner().invoke(main, ["check", str(REPO / "scenarios" / "brick_drop.toml")])
    assert r.exit_code == 0, r.output
    assert "fill '" not in r.output and "stages: " not in r.output
    assert "critical time step" in r.output
