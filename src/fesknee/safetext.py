"""Text from files made safe to show: no control sequence from a subject or scenario reaches a terminal.

A subject's ``description`` or ``sources``, a scenario's ``description``, a file name: text a user
(or someone else) wrote. Shown raw, an escape sequence in it is obeyed by the terminal -- it can
move the cursor and overwrite the line that shows a raised current limit, or hide it -- and a
Unicode direction override can reverse what is read. :func:`printable` shows every such character
as a visible escape instead (``\\x1b``, ``\\u202e``); :func:`rich_text` also escapes ``rich``'s
markup (``[red]``), for text printed through a ``rich`` table. Pages escape HTML on top of it.

This module imports nothing else from fesknee, so every layer may use it.

Examples
--------
>>> printable("max_current 126\\x1b[1A\\x1b[2K100")
'max_current 126\\\\x1b[1A\\\\x1b[2K100'
>>> printable("abc\\u202edef"), printable("tab\\tand\\nline")
('abc\\\\u202edef', 'tab\\tand\\nline')
"""

from __future__ import annotations

import unicodedata

__all__ = ["printable", "rich_text"]

_KEEP = {"\n", "\t"}


def _escape(ch: str) -> str:
    code = ord(ch)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"


def printable(text: object, keep_newlines: bool = True) -> str:
    """``text`` with every control, format (bidi overrides, zero-width) and line-separator character
    shown as a visible escape; newlines and tabs kept unless ``keep_newlines`` is False."""
    s = str(text)
    keep = _KEEP if keep_newlines else set()
    if s.isprintable() and not any(c in s for c in "\u2028\u2029"):
        return s
    return "".join(
        c if c in keep or unicodedata.category(c) not in ("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp") else _escape(c)
        for c in s
    )


def rich_text(text: object) -> str:
    """:func:`printable` text with ``rich``'s markup escaped too (for a ``rich`` table or console)."""
    from rich.markup import escape

    return escape(printable(text))
