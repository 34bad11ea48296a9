"""dembox: discrete element simulation of rock avalanches with spheropolyhedral blocks."""
__version__ = "0.1.0"
