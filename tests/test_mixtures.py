"""Fills of several shapes and sizes: the fractions asked, the size law drawn (a
Kolmogorov-Smirnov test, with a control that it can reject), the exact mass properties of
every body at its own size, the placement without overlaps, and the refusals."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import kstest

from conftest import BRICK, add_pair, base_scenario, scenario
from dembox import fills, shapes
from dembox.model import build_model
from dembox.scenario import ScenarioError
from dembox.scenario.sizes import SizeLaw

LAW = dict(kn=1.0e5, en2=0.5, kt_kn=0.4, mu=0.5)
CUBE = [0.012, 0.012, 0.012]


def doc_with(fill: dict, size=(0.3, 0.2, 0.12)) -> dict:
    doc = base_scenario()
    doc["shapes"]["cube"] = {"type": "box", "size": CUBE, "radius": 0.001}
    doc["supports"] = [{"name": "box", "type": "box", "material": "forex", "size": list(size),
                        "walls": ["gate", "back", "left", "right", "base", "lid"], "wall_thickness": 0.005,
                        "radius": 0.001, "position": [0.0, 0.5, 0.0], "orientation_deg": [0.0, 0.0, 0.0]}]
    add_pair(doc, "brick", "forex", LAW)
    add_pair(doc, "brick", "brick", LAW)
    del doc["bodies"]
    f = {"name": "mix", "type": "random", "container": "box", "shape": ["brick", "cube"], "material": "brick",
         "count": 400}
    f.update(fill)
    doc["fills"] = [f]
    return doc


def bodies_and_shapes(sc):
    pl = fills.place_fills(sc)
    return pl.bodies, fills.body_shapes_of(sc, pl.bodies, pl.shapes)


def test_count_fractions_are_met_within_one_body():
    sc = scenario(doc_with({"fractions": [0.7, 0.3]}))
    bodies, _ = bodies_and_shapes(sc)
    names = [b.shape for b in bodies]
    assert names.count("brick") == 280 and names.count("cube") == 120
    # the order is drawn: not all bricks first
    assert names[:280] != ["brick"] * 280


def test_volume_fractions_without_sizes_are_met_within_one_body():
    sc = scenario(doc_with({"fractions": [0.5, 0.5], "fractions_by": "volume", "count": 300}))
    bodies, shp_ = bodies_and_shapes(sc)
    vol = np.array([s.volume for s in shp_])
    brick = np.array([b.shape == "brick" for b in bodies])
    got = vol[brick].sum() / vol.sum()
    # rounding the counts to whole bodies moves the fraction by at most one body's volume
    assert abs(got - 0.5) <= vol.max() / vol.sum()


LOGNORMAL = {"law": "lognormal", "median": 0.013, "sigma": 0.25, "max": 0.025}


def test_sizes_follow_the_law_kolmogorov_smirnov():
    sc = scenario(doc_with({"sizes": LOGNORMAL, "count": 600}, size=(0.5, 0.3, 0.2)))
    _, shp_ = bodies_and_shapes(sc)
    d = np.array([(6.0 * s.volume / math.pi) ** (1.0 / 3.0) for s in shp_])   # from the built bodies
    law = sc.fills[0].sizes
    assert kstest(d, law.cdf).pvalue > 0.01
    # the test has power: a law 8 % larger is rejected at the same level with these 600 bodies
    wrong = SizeLaw("lognormal", median=0.013 * 1.08, sigma=0.25, max=0.025 * 1.08)
    assert kstest(d, wrong.cdf).pvalue < 0.01
    assert d.max() <= 0.025 * (1 + 1e-12)


def test_grading_table_by_mass_gives_the_mass_fractions():
    table = {"law": "table", "diameters": [0.008, 0.012, 0.02], "passing": [0.0, 0.4, 1.0], "by": "mass"}
    sc = scenario(doc_with({"sizes": table, "count": 1500, "shape": "cube"}, size=(0.6, 0.4, 0.3)))
    _, shp_ = bodies_and_shapes(sc)
    m = np.array([s.volume for s in shp_])
    d = (6.0 * m / math.pi) ** (1.0 / 3.0)
    x = (d <= 0.012).astype(float)
    got = float(np.sum(m * x) / np.sum(m))
    # standard error of a ratio estimate (delta method), from the sample itself
    se = float(np.sqrt(np.mean((m * (x - got)) ** 2) / len(m)) / np.mean(m))
    assert abs(got - 0.4) < 4 * se, (got, se)


def test_every_body_has_the_exact_mass_properties_of_its_size():
    sc = scenario(doc_with({"sizes": LOGNORMAL, "count": 60}))
    model = build_model(sc)
    g = model.geometry
    rho = 1700.0
    for b, body in enumerate(model.bodies):
        s = body.scale
        base = BRICK if body.shape == "brick" else CUBE
        ref = shapes.box_shape("ref", [x * s for x in base], 0.001 * s)   # the box built at that size
        assert g.mass[b] == pytest.approx(rho * ref.volume, rel=1e-12)
        assert np.allclose(g.inertia[b], rho * ref.inertia_unit, rtol=1e-12, atol=0)
        assert g.radius[b] == pytest.approx(0.001 * s, rel=1e-15)


def test_a_random_mixture_starts_without_overlaps():
    from dembox.run import start_overlaps
    sc = scenario(doc_with({"sizes": LOGNORMAL, "count": 40, "spacing": 0.02}))
    model = build_model(sc)
    rep = start_overlaps(sc, model)
    assert not rep.intersecting and rep.shallow_count == 0


def test_an_ordered_mixture_keeps_its_bodies_in_their_cells():
    sc = scenario(doc_with({"type": "ordered", "count": 50, "sizes": LOGNORMAL}))
    bodies, shp_ = bodies_and_shapes(sc)
    lo_all, hi_all = [], []
    for b, s in zip(bodies, shp_):
        R = shapes.quat_to_matrix(shapes.quat_multiply(b.orientation, s.frame_rotation))
        w = np.asarray(b.position) + s.vertices @ R.T
        lo_all.append(w.min(axis=0) - s.radius)
        hi_all.append(w.max(axis=0) + s.radius)
    lo, hi = np.array(lo_all), np.array(hi_all)
    # axis-aligned bodies: their outer boxes are exact and must not intersect
    for i in range(len(bodies)):
        sep = np.any((hi[i] <= lo[i + 1:] + 1e-12) | (hi[i + 1:] <= lo[i] + 1e-12), axis=1)
        assert np.all(sep), i
    inner_lo = np.array([-0.15, 0.4, -0.06])
    inner_hi = np.array([0.15, 0.6, 0.06])
    assert np.all(lo >= inner_lo - 1e-12) and np.all(hi <= inner_hi + 1e-12)


@pytest.mark.parametrize("fill, key", [
    ({"fractions": [0.5]}, "fills[0].fractions"),
    ({"fractions": [0.5, -0.1]}, "fills[0].fractions"),
    ({"fractions_by": "mass"}, "fills[0].fractions_by"),
    ({"shape": ["brick", "pebble"]}, "fills[0].shape[1]"),
    ({"shape": ["brick", "brick"]}, "fills[0].shape[1]"),
    ({"shape": []}, "fills[0].shape"),
    ({"sizes": {"law": "gamma"}}, "fills[0].sizes.law"),
    ({"sizes": {"law": "lognormal", "median": 0.01}}, "fills[0].sizes.sigma"),
    ({"sizes": {"law": "uniform", "min": 0.02, "max": 0.01}}, "fills[0].sizes.max"),
    ({"sizes": {"law": "table", "diameters": [0.02, 0.01], "passing": [0, 1]}}, "fills[0].sizes.diameters"),
    ({"sizes": {"law": "table", "diameters": [0.01, 0.02], "passing": [0, 0.9]}}, "fills[0].sizes.passing"),
    ({"sizes": {"law": "table", "diameters": [0.01, 0.02], "passing": [0, 1], "by": "volume"}}, "fills[0].sizes.by"),
    ({"type": "ordered", "count": None, "bulk_volume": 0.001, "sizes": LOGNORMAL}, "fills[0].bulk_density"),
])
def test_bad_mixtures_are_refused_with_their_key(fill, key):
    doc = doc_with({k: v for k, v in fill.items() if v is not None})
    for k, v in fill.items():
        if v is None:
            del doc["fills"][0][k]
    with pytest.raises(ScenarioError) as e:
        scenario(doc)
    assert e.value.key == key, str(e.value)
