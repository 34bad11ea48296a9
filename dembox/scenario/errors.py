"""The single exception type raised for every problem found in a scenario."""

from __future__ import annotations


class ScenarioError(Exception):
    """A scenario file that cannot be run.

    Attributes
    ----------
    key:
        Key path of the offending value, written the way a user finds it in
        the file: ``simulation.dt``, ``interactions[1].en2``,
        ``shapes.brick.size``, ``bodies[0].orientation``.  For a file that is
        not valid TOML (or cannot be read) the key is the source name.
    expected:
        What a valid value looks like.
    found:
        What the file holds instead.
    source:
        File name (or ``"<string>"``) the scenario came from; not part of
        ``str(e)``.

    ``str(e) == f"{key}: expected {expected}, found {found}"``.
    """

    def __init__(self, key: str, expected: str, found: str, source: str = "<string>"):
        self.key = str(key)
        self.expected = str(expected)
        self.found = str(found)
        self.source = str(source)
        super().__init__(f"{self.key}: expected {self.expected}, found {self.found}")

    def __reduce__(self):  # keep pickling (multiprocessing) working
        return (type(self), (self.key, self.expected, self.found, self.source))
