"""The one exception the terrain readers and writers raise for bad input.

It names no scenario key of its own: dembox.scenario.schema turns it into a ScenarioError
whose key is the support's key plus `key` (``supports[2].file``, ``supports[2].material_file``,
``supports[2].materials.7``).  `found` always names the file and where in it (line,
face, vertex, cell row/col), so the message stands on its own outside a scenario too
(read_raster on a result file).
"""
from __future__ import annotations

from ..errors import PartError


class TerrainError(PartError):
    """A terrain or raster file that cannot be used.

    key:      the support key it is about, relative to the support ("file", "material_file",
              "materials", 'materials.7', "scale" ...)
    expected: what a valid input looks like
    found:    what the file holds instead, with the file name and the place in it
    """


def read_bytes(path, key: str = "file") -> bytes:
    """The bytes of `path`, or a TerrainError saying why they cannot be read."""
    import os

    p = os.fspath(path)
    try:
        with open(p, "rb") as fh:
            return fh.read()
    except FileNotFoundError:
        raise TerrainError("an existing, readable file", f"{p}: no such file", key) from None
    except IsADirectoryError:
        raise TerrainError("an existing, readable file", f"{p}: a directory", key) from None
    except OSError as e:
        raise TerrainError("an existing, readable file", f"{p}: {e.strerror or type(e).__name__}",
                           key) from None


def is_float(s: str) -> bool:
    """Whether the text s reads as a number (the parsers' token test)."""
    try:
        float(s)
    except ValueError:
        return False
    return True
