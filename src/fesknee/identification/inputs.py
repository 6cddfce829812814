"""What the identification reads, checked first: the input error, the regular-file rule, printable text.

Every reader of :mod:`fesknee.identification` (recordings, tables, C3D, subject files) calls
:func:`check_input_file` before it opens a file, so a device (``/dev/zero``), a pipe or a folder is
refused at once instead of read forever, and a file larger than its cap is refused before it is read.

Examples
--------
>>> printable("KNEE\\udca8")
'KNEE\\ufffd'
"""

from __future__ import annotations

from .. import files

__all__ = ["InputError", "check_input_file", "printable"]


class InputError(ValueError):
    """A recording cannot be used; the message says why and what to do."""


def check_input_file(path, max_bytes: int, what: str = "input") -> int:
    """Size [bytes] of ``path`` if it is a regular file of at most ``max_bytes``; else an ``InputError``
    (:func:`fesknee.files.check_input_file`, the one rule)."""
    return files.check_input_file(path, max_bytes, what, InputError)


def printable(text) -> str:
    """``text`` that encodes as UTF-8: undecodable bytes of file names (lone surrogates) become U+FFFD."""
    return "".join("\ufffd" if 0xD800 <= ord(ch) <= 0xDFFF else ch for ch in str(text))
