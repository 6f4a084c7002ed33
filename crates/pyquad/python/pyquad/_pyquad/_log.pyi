"""MCAP flight logs read by ``flight::log_reader`` (``pyquad.log`` wraps these)."""

import os
from typing import Any, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

__all__ = ["read", "metadata", "info", "load", "messages", "LogFormatError"]

_Path = Union[str, os.PathLike[str]]

class LogFormatError(ValueError):
    """A file that is not a readable MCAP log; the message names the file and the problem."""

def read(path: _Path, topics: Optional[Sequence[str]] = None) -> dict[str, dict[str, npt.NDArray[Any]]]:
    """topic -> field -> array (rows, *shape): float64, int64, bool, or object (str)."""

def metadata(path: _Path) -> dict[str, dict[str, str]]:
    """Metadata records: name -> key -> text."""

def info(path: _Path) -> dict[str, Any]:
    """path, bytes, messages, complete, truncation, channels (per topic: schema, encoding,
    metadata, messages, first_time, last_time)."""

def load(path: _Path, topics: Optional[Sequence[str]] = None) -> dict[str, Any]:
    """dict(tables=read(...), metadata=metadata(...), info=info(...)) from one pass."""

def messages(
    path: _Path, topics: Optional[Sequence[str]] = None, limit: Optional[int] = None
) -> list[tuple[str, int, int, int, Any]]:
    """(topic, log_time_ns, publish_time_ns, sequence, decoded JSON) in file order."""
