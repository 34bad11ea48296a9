"""The base of the errors a part of the input raises (a terrain or shape file, a joint set):
what was expected, what was found, and the key at fault relative to the table that names
the part.  dembox.scenario.schema turns each into a ScenarioError with the table's key
prefixed; `found` names the file and the place in it where there is one, so the message
stands on its own outside a scenario too."""
from __future__ import annotations


class PartError(ValueError):
    """An input part that cannot be used: `expected`, `found`, `key` (relative to its table).

    str(e) is "expected ..., found ..." (subclasses with KEY_IN_MESSAGE: "key: expected ...")."""

    KEY_IN_MESSAGE = False

    def __init__(self, expected: str, found: str, key: str = "file"):
        self.key = str(key)
        self.expected = str(expected)
        self.found = str(found)
        message = f"expected {self.expected}, found {self.found}"
        super().__init__(f"{self.key}: {message}" if self.KEY_IN_MESSAGE else message)

    def __reduce__(self):  # keep pickling (multiprocessing) working
        return (type(self), (self.expected, self.found, self.key))
