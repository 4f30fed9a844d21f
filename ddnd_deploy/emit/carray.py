"""C spellings of integer arrays and element types, shared by the writers and the test drivers."""

from __future__ import annotations

import numpy as np

from ddnd_deploy.intops.spec import C_DTYPE as DTYPE_CODES, c_int  # noqa: F401  (the op specs' spellings)

CTYPES = {"int8": "int8_t", "uint8": "uint8_t", "int16": "int16_t", "int32": "int32_t",
          "int64": "int64_t"}


def c_values(arr, per_line: int = 16, indent: str = "    ") -> str:
    """The values of an integer array as the inside of a C initializer, ``per_line`` a line."""
    flat = [c_int(v) for v in np.asarray(arr).reshape(-1).tolist()]
    if not flat:
        return indent + "0"
    lines = [", ".join(flat[i:i + per_line]) for i in range(0, len(flat), per_line)]
    return ",\n".join(indent + line for line in lines)


def c_array(name: str, arr, dtype: str | None = None, qualifiers: str = "static const",
            attributes: str = "") -> str:
    """A complete C array definition ``qualifiers ctype name[n] attributes = {...};``."""
    arr = np.asarray(arr)
    dtype = dtype or arr.dtype.name
    n = max(arr.size, 1)
    attr = f" {attributes}" if attributes else ""
    return (f"{qualifiers} {CTYPES[dtype]} {name}[{n}]{attr} = {{\n"
            f"{c_values(arr.astype(np.int64))}\n}};\n")
