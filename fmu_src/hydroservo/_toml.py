"""A reader for the TOML subset of the rig files, for Python 3.10 (no tomllib).

Only used when :mod:`tomllib` (Python >= 3.11) is missing, i.e. when an FMU
runs in a host's Python 3.10.  Supports what ``nominal.toml`` and rig files
use: comments, ``[table]`` and ``[a.b]`` headers, ``key = value`` with
integers, floats (exponents, underscores, inf/nan), booleans, basic and
literal strings and flat arrays of those.  Anything else raises
:class:`TOMLDecodeError` naming the line.
"""
import re

__all__ = ["loads", "TOMLDecodeError"]


class TOMLDecodeError(ValueError):
    """A line this reader cannot parse."""


_KEY = re.compile(r"^([A-Za-z0-9_-]+)\s*=\s*(.+)$")
_INT = re.compile(r"^[+-]?(0|[1-9](_?\d)*)$")
_FLOAT = re.compile(r"^[+-]?(\d(_?\d)*)(\.\d(_?\d)*)?([eE][+-]?\d(_?\d)*)?$")


def _strip_comment(text):
    out, quote = [], None
    for ch in text:
        if quote:
            if ch == quote:
                quote = None
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            break
        out.append(ch)
    return "".join(out).strip()


def _value(text, lineno):
    if text.startswith('"') and text.endswith('"') and len(text) >= 2:
        return bytes(text[1:-1], "utf-8").decode("unicode_escape")
    if text.startswith("'") and text.endswith("'") and len(text) >= 2:
        return text[1:-1]
    if text in ("true", "false"):
        return text == "true"
    if text.startswith("[") and text.endswith("]"):
        inner = text[1:-1].strip().rstrip(",")
        return [_value(p.strip(), lineno) for p in inner.split(",")] if inner else []
    if _INT.match(text):
        return int(text.replace("_", ""))
    if _FLOAT.match(text) and any(c in text for c in ".eE"):
        return float(text.replace("_", ""))
    if text.lstrip("+-") in ("inf", "nan"):
        return float(text)
    raise TOMLDecodeError(f"unsupported value {text!r} (line {lineno})")


def loads(text: str) -> dict:
    """Parse the TOML subset of a rig file.

    Parameters
    ----------
    text : str
        The file's text.
    """
    root = {}
    table = root
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = _strip_comment(raw)
        if not line:
            continue
        if line.startswith("[") and line.endswith("]") and not line.startswith("[["):
            table = root
            for part in line[1:-1].strip().split("."):
                part = part.strip()
                if not re.match(r"^[A-Za-z0-9_-]+$", part):
                    raise TOMLDecodeError(f"bad table name {line!r} (line {lineno})")
                table = table.setdefault(part, {})
            continue
        m = _KEY.match(line)
        if not m:
            raise TOMLDecodeError(f"expected 'key = value', got {raw.strip()!r} (line {lineno})")
        key, val = m.group(1), m.group(2).strip()
        if key in table:
            raise TOMLDecodeError(f"duplicate key {key!r} (line {lineno})")
        table[key] = _value(val, lineno)
    return root
