"""Shared builders for scenario-driven tests."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import tomli_w

from dembox.scenario import parse_scenario

BRICK = [0.031, 0.015, 0.008]   # m, the paper's brick (outer size)
BRICK_SUPPORT = dict(kn=1.0e5, en2=0.53, kt_kn=0.42, mu=0.46)   # Table 1, brick/support
BRICK_BRICK = dict(kn=1.0e5, en2=0.13, kt_kn=0.27, mu=0.86)     # Table 1, brick/brick


def base_scenario(**simulation) -> dict:
    sim = {"dt": "auto", "duration": 0.1, "gravity": [0.0, -9.81, 0.0], "seed": 1}
    sim.update(simulation)
    return {
        "format": 1,
        "title": "test",
        "simulation": sim,
        "output": {"file": "test.h5", "snapshot_every": 1.0e-3, "checkpoint_every": 0.05},
        "materials": {"brick": {"density": 1700.0}, "forex": {"density": 1400.0}},
        "interactions": [],
        "shapes": {"brick": {"type": "box", "size": list(BRICK), "radius": 0.001}},
        "bodies": [],
        "supports": [],
    }


def add_pair(doc: dict, a: str, b: str, law: dict) -> dict:
    doc["interactions"].append({"pair": [a, b], **law})
    return doc


def floor(doc: dict, material: str = "forex", size: float = 2.0, radius: float = 0.001) -> dict:
    doc["supports"].append({"name": "floor", "type": "rectangle", "material": material,
                            "origin": [-size / 2, 0.0, -size / 2], "u": [size, 0.0, 0.0],
                            "v": [0.0, 0.0, size], "radius": radius})
    return doc


def scenario(doc: dict):
    return parse_scenario(tomli_w.dumps(copy.deepcopy(doc)), source="<test>")


def write_scenario(doc: dict, path) -> str:
    path.write_text(tomli_w.dumps(doc))
    return str(path)


# reference rotation matrices about the world axes (independent of dembox.shapes)
def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def two_sliding_bricks_doc(duration: float = 0.05, checkpoint_every: float = 0.05) -> dict:
    """Two bricks sliding flat on a forex floor (explicit bodies, Table 1 laws, no fill): a
    deposit in a few hundred steps, for the many-run tests (sweeps, studies)."""
    doc = base_scenario(duration=duration)
    doc["output"].update(snapshot_every=0.01, checkpoint_every=checkpoint_every)
    doc["interactions"] = [{"pair": ["brick", "forex"], **BRICK_SUPPORT},
                           {"pair": ["brick", "brick"], **BRICK_BRICK}]
    h = BRICK[2] / 2 + 1e-3
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.0, h, 0.0],
                      "orientation_deg": [90.0, 0.0, 0.0], "velocity": [0.4, 0.0, 0.0]},
                     {"shape": "brick", "material": "brick", "position": [0.05, h, 0.0],
                      "orientation_deg": [90.0, 0.0, 0.0], "velocity": [0.3, 0.0, 0.1]}]
    doc["supports"] = [{"name": "floor", "type": "rectangle", "material": "forex", "origin": [-1.0, -0.001, -1.0],
                        "u": [2.0, 0.0, 0.0], "v": [0.0, 0.0, 2.0], "radius": 0.001}]
    doc["analysis"] = {"moving_speed": 10.0}
    return doc
