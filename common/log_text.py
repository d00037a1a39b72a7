"""What a log line may show of text that came over the wire: short, one line, no control characters.

A situation ID, a word or an error message that quotes a payload is chosen by whoever publishes.
Copied raw, a 1 MB ID fills the log, a NUL or a newline forges or cuts lines, and right-to-left
overrides (U+202E, ...) make a terminal show a line other than the one written. :func:`shown`
makes such text safe to print; :class:`EscapingFilter` applies it to every string argument of a
log record, so a service's ``log.info("situation %s ...", sit)`` is safe without thinking of it.
"""

from __future__ import annotations

import logging
import unicodedata

#: Characters of a single value kept in a log line; the rest is summarized by its length.
MAX_SHOWN = 400

#: Unicode categories escaped: controls, format characters (bidi overrides, zero-width joiners),
#: surrogates, private use, unassigned, and line/paragraph separators.
_ESCAPED_CATEGORIES = frozenset({"Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"})


def _escape(ch: str) -> str:
    if unicodedata.category(ch) not in _ESCAPED_CATEGORIES:
        return ch
    o = ord(ch)
    return f"\\x{o:02x}" if o < 0x100 else (f"\\u{o:04x}" if o < 0x10000 else f"\\U{o:08x}")


def shown(text: object, limit: int = MAX_SHOWN) -> str:
    """``text`` as a log line may show it: escaped control and bidi characters, at most ``limit``
    characters of it followed by ``…(+N chars)`` when longer.

    >>> shown("sim\\x00\\u202eevil")
    'sim\\\\x00\\\\u202eevil'
    """
    s = text if isinstance(text, str) else str(text)
    extra = len(s) - limit
    head = s[:limit] if extra > 0 else s
    out = "".join(_escape(c) for c in head) if not head.isprintable() else head
    return f"{out}…(+{extra} chars)" if extra > 0 else out


class EscapingFilter(logging.Filter):
    """A handler filter that passes every record, with its string-like arguments made :func:`shown`.

    Numbers are left alone (``%d`` and ``%.1f`` still apply); strings, exceptions and other
    objects are converted with ``str`` first, so ``%s`` prints what it would have, made safe.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args
        if isinstance(args, tuple) and args:
            record.args = tuple(a if isinstance(a, (int, float)) or a is None else shown(a) for a in args)
        elif isinstance(args, dict) and args:
            record.args = {k: (v if isinstance(v, (int, float)) or v is None else shown(v)) for k, v in args.items()}
        return True
