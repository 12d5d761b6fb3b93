"""The errors of bag writing and reading: one hierarchy under :class:`BagError`, each
message naming the file (``"PATH: what"``), so a CLI can print it as one line."""

from __future__ import annotations

import os
from pathlib import Path


class BagError(Exception):
    """A bag cannot be written or read as asked. The message names the file.

    :param path: the file or directory concerned.
    :param what: the problem, for the message after ``"PATH: "``.
    """

    def __init__(self, path: str | os.PathLike[str], what: str) -> None:
        self.path = Path(path)
        self.what = what
        super().__init__(f"{self.path}: {what}")


class BagNotFoundError(BagError):
    """The bag directory, or an MCAP file it lists, does not exist."""


class MetadataError(BagError):
    """``metadata.yaml`` is missing, not YAML, or not rosbag2 metadata this reader knows."""


class CorruptBagError(BagError):
    """The MCAP data is not valid: bad magic, a malformed record, a checksum mismatch,
    or a payload that does not deserialise."""


class TruncatedBagError(CorruptBagError):
    """The MCAP file ends early (a killed recording or a cut copy): only whole chunks are read."""


class MissingTopicsError(BagError):
    """Topics asked for are not in the bag."""


class TypeMismatchError(BagError):
    """A topic's message type is not the one expected (or metadata and MCAP disagree)."""


class DefinitionNotFoundError(BagError):
    """No ``.msg``/``.idl`` definition (or no Python class) is installed for a message type."""
