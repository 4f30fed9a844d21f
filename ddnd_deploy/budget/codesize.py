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


EM_RISCV = 243
MACHINES = {3: "x86", 40: "ARM", 62: "x86-64", 183: "AArch64", EM_RISCV: "RISC-V"}


def elf_section_table(path: str | Path) -> list[tuple[str, int, int, int]]:
    """(name, address, size, flags) of every named section of a little-endian 32-bit RISC-V ELF
    (the rv32 build, or the GAP8 application).

    The header is checked first (ELF magic, EI_CLASS 1 = 32-bit, EI_DATA 1 = little endian,
    e_machine 243 = RISC-V): a host or 64-bit build says nothing about GAP8 code size.
    """
    data = Path(path).read_bytes()
    if data[:4] != b"\x7fELF":
        raise DDNDError(f"{path} is not an ELF file: give the rv32 build of the emitted C (--elf)")
    if len(data) < 52:
        raise DDNDError(f"{path} is a truncated ELF file ({len(data)} bytes): rebuild it")
    machine, = struct.unpack_from("<H", data, 18)
    if data[4] != 1 or data[5] != 1 or machine != EM_RISCV:
        what = f"{MACHINES.get(machine, f'machine {machine}')} {64 if data[4] == 2 else 32}-bit"
        raise DDNDError(f"{path} is an ELF for {what}, not 32-bit RISC-V: give the rv32 build of "
                        "the emitted C (--elf), not a host build")
    try:
        shoff, = struct.unpack_from("<I", data, 0x20)
        shentsize, shnum, shstrndx = struct.unpack_from("<HHH", data, 0x2E)

        def header(i):
            name, _, flags, addr, off, size = struct.unpack_from("<IIIIII", data, shoff + i * shentsize)
            return name, flags, addr, off, size

        str_off = header(shstrndx)[3]
        table = []
        for i in range(shnum):
            name_off, flags, addr, _, size = header(i)
            end = data.index(b"\0", str_off + name_off)
            name = data[str_off + name_off:end].decode("ascii", "replace")
            if name:
                table.append((name, addr, size, flags))
    except (struct.error, ValueError):
        raise DDNDError(f"{path}: damaged ELF section table; rebuild it") from None
    return table


def elf_sections(path: str | Path) -> dict[str, int]:
    """Section name -> size (elf_section_table)."""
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
