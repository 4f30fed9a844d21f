"""Graph strings made safe for the emitted C.

Tensor and node names (and the model's file name) come from the ONNX file: untrusted text.
They never become C identifiers (those are generated from node indices, ``n012_weight``), and
they reach the C only through these two functions:

- ``c_comment(text)``: the text as it may appear inside a ``/* ... */`` comment: printable ASCII
  from a safe subset (no ``*``, so no ``*/`` or nested ``/*``; no ``?``, so no trigraph; no
  backslash, quotes or newlines), every other character one ``_``, and long names shortened.
- ``c_string(text)``: a complete C string literal (quotes included) that spells the UTF-8 bytes
  of text exactly, every byte outside the safe subset as a three-digit octal escape.

Both are pure functions of their input, so emitting stays byte-identical.
"""

from __future__ import annotations

import string

# characters that mean nothing special in a C comment or string literal, nor to the preprocessor
SAFE = frozenset(string.ascii_letters + string.digits + " _.,:;/+-()[]=#@<>%&|~^!{}$")
COMMENT_MAX = 96  # characters of one name kept in a comment


def c_comment(text: object, max_len: int = COMMENT_MAX) -> str:
    """``text`` (any object, via str) reduced to characters safe inside a C block comment."""
    s = "".join(ch if ch in SAFE else "_" for ch in str(text))
    # '/' next to '/' is harmless inside /* */, but keep '//' out so a comment never reads as a
    # line comment once moved; '*' is not in SAFE, so '*/' and '/*' cannot occur at all
    while "//" in s:
        s = s.replace("//", "/_")
    if len(s) > max_len:
        s = s[: max_len - 3] + "..."
    return s


def c_string(text: object) -> str:
    """A C string literal whose bytes are the UTF-8 bytes of ``text``."""
    out = []
    for byte in str(text).encode("utf-8"):
        ch = chr(byte)
        out.append(ch if ch in SAFE and ch != "%" else f"\\{byte:03o}")
    return '"' + "".join(out) + '"'
