"""Code size: .text/.data/.bss of an rv32 ELF build when there is one, else an estimate."""

from __future__ import annotations

import struct
from pathlib import Path

from ddnd_deploy.budget.layers import LayerGraph
from ddnd_deploy.errors import DDNDError

# estimate until a build exists: runtime + per distinct kernel + per layer call  [EST]
RUNTIME_BYTES = 24_576        # PMSIS runtime, drivers, port layer, control code
KERNEL_BYTES = 2_048          # one integer kernel with its parallel split and tile loop
CALL_BYTES = 96               # one layer's call site: pointers into the arena, params, tile dims


def elf_section_table(path: str | Path) -> list[tuple[str, int, int, int]]:
    """(name, address, size, flags) of every named section of a little-endian ELF32/ELF64 file."""
    data = Path(path).read_bytes()
    if data[:4] != b"\x7fELF":
        raise DDNDError(f"{path} is not an ELF file: give the rv32 build of the emitted C (--elf)")
    is64 = data[4] == 2
    if is64:
        shoff, = struct.unpack_from("<Q", data, 0x28)
        shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x3A)
    else:
        shoff, = struct.unpack_from("<I", data, 0x20)
        shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x2E)

    def header(i):
        base = shoff + i * shentsize
        if is64:
            name, _, flags, addr, off, size = struct.unpack_from("<IIQQQQ", data, base)
        else:
            name, _, flags, addr, off, size = struct.unpack_from("<IIIIII", data, base)
        return name, flags, addr, off, size

    str_off = header(shstrndx)[3]
    table = []
    for i in range(shnum):
        name_off, flags, addr, _, size = header(i)
        end = data.index(b"\0", str_off + name_off)
        name = data[str_off + name_off:end].decode("ascii", "replace")
        if name:
            table.append((name, addr, size, flags))
    return table


def elf_sections(path: str | Path) -> dict[str, int]:
    """Section name -> size of a little-endian ELF32 or ELF64 file."""
    return {name: size for name, _, size, _ in elf_section_table(path)}


def memory_use(path: str | Path, base: int, size: int, exclude: tuple[str, ...] = ()) -> int:
    """Bytes the ELF's allocated sections take in [base, base + size) (e.g. the GAP8's L2)."""
    shf_alloc = 0x2
    return sum(sz for name, addr, sz, flags in elf_section_table(path)
               if flags & shf_alloc and base <= addr < base + size and name not in exclude)


def code_size_from_elf(path: str | Path) -> dict:
    """{"text", "data", "bss", "source": path, "estimated": False} summed over the usual sections."""
    secs = elf_sections(path)
    pick = lambda prefixes: sum(s for n, s in secs.items() if n.startswith(prefixes))  # noqa: E731
    return {"text": pick((".text", ".init", ".fini")), "rodata": pick((".rodata", ".srodata")),
            "data": pick((".data", ".sdata")), "bss": pick((".bss", ".sbss")),
            "source": str(path), "estimated": False}


def code_size_estimate(g: LayerGraph) -> dict:
    """Estimated code bytes (marked as such): runtime + distinct kernels + layer calls."""
    kernels = {l.op for l in g.layers if not l.is_alias}
    calls = sum(1 for l in g.layers if not l.is_alias)
    text = RUNTIME_BYTES + KERNEL_BYTES * len(kernels) + CALL_BYTES * calls
    return {"text": text, "rodata": 0, "data": 0, "bss": 0,
            "source": f"estimate: {RUNTIME_BYTES} runtime + {len(kernels)} kernels x {KERNEL_BYTES} + {calls} calls x {CALL_BYTES}",
            "estimated": True}
