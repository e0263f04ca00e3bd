"""USD's own diagnostics at the usdbtf boundary.

USD reports composition problems (a missing sublayer or reference), bad primvar indices and the
like as TF_WARN / TF_ERROR messages that its default delegate prints to stderr as multi-line
"Warning: in _ReportErrors at line N of stage.cpp -- ..." text. usdbtf promises one clear line per
problem, so every call into USD that reads or writes user files runs inside `usd_diagnostics()`:
warnings come back as short strings (the caller logs them as 'usdbtf: warning: ...'), errors
that USD posted without raising become an InputError, and nothing reaches stderr directly.
"""

from __future__ import annotations

import re
from contextlib import contextmanager
from typing import Iterator

from pxr import Tf

from usdbtf.errors import InputError

_MAX_CHARS = 300
# USD appends where a composition error was found; the file is already named in the message.
_NOISE = re.compile(r"\s*\(instantiating stage on stage @[^@]*@ <0x[0-9a-fA-F]+>\)")


def diagnostic_text(text: str) -> str:
    """One line of at most _MAX_CHARS characters from a USD diagnostic's commentary."""
    text = " ".join(_NOISE.sub("", str(text)).split())
    return text if len(text) <= _MAX_CHARS else text[: _MAX_CHARS - 3] + "..."


def tf_message(exc: Exception) -> str:
    """The first (most specific) message of a Tf.ErrorException, as one line."""
    for err in getattr(exc, "args", ()):
        commentary = getattr(err, "commentary", None)
        if commentary and commentary.strip():
            return diagnostic_text(commentary)
    return diagnostic_text(str(exc))


@contextmanager
def usd_diagnostics() -> Iterator[list[str]]:
    """Trap USD diagnostics posted in the block; yields the list their warnings are added to.

    On an exception leaving the block the trapped diagnostics are dropped: the exception is the
    one line the user sees. Errors USD posted but did not raise (rare) fail the block.
    """
    warnings: list[str] = []
    trap_type = getattr(Tf, "DiagnosticTrap", None)
    if trap_type is None:  # usd-core older than 25.x: USD prints its own diagnostics
        yield warnings
        return
    with trap_type() as trap:
        try:
            yield warnings
        except BaseException:
            trap.Clear()
            raise
        errors = [diagnostic_text(e.commentary) for e in trap.GetErrors()]
        warnings.extend(diagnostic_text(w.commentary) for w in trap.GetWarnings())
        trap.Clear()  # statuses are informational; nothing is reposted to stderr
    if errors:
        raise InputError(f"USD: {errors[0]}")
