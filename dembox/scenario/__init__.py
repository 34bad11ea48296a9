"""Scenario files (TOML, format 1): loading, validation, typed records.

See docs/scenario.md for the format and docs/specs/interfaces.md for the API.
"""

from .errors import ScenarioError
from .model import (
    WALL_FACES,
    WALL_NAMES,
    AnalysisSpec,
    BodySpec,
    ContainerSpec,
    FillSpec,
    Interaction,
    Material,
    Output,
    Scenario,
    ShapeSpec,
    Simulation,
    StageSpec,
    SupportSpec,
)
from .schema import FORMAT, canonical_hash, load_scenario, parse_scenario, quat_from_euler_deg

__all__ = [
    "FORMAT",
    "WALL_FACES",
    "WALL_NAMES",
    "AnalysisSpec",
    "BodySpec",
    "ContainerSpec",
    "FillSpec",
    "StageSpec",
    "Interaction",
    "Material",
    "Output",
    "Scenario",
    "ScenarioError",
    "ShapeSpec",
    "Simulation",
    "SupportSpec",
    "canonical_hash",
    "load_scenario",
    "parse_scenario",
    "quat_from_euler_deg",
]
