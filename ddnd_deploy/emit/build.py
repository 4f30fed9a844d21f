"""Compile and run the emitted C: host gcc (plain and ASan/UBSan) and rv32imc under qemu.

Host: ``gcc -std=c99 -Wall -Wextra -Werror -pedantic -O2 -ffp-contract=off`` (sanitized builds add
``-fsanitize=address,undefined -fno-sanitize-recover=all``).

rv32: Debian's ``riscv64-unknown-elf-gcc -march=rv32imc -mabi=ilp32`` with picolibc
(``--specs=picolibc.specs``) for its string functions and snprintf, but with our own start-up
and Linux system calls (``ddnd_port_rv32.c``) instead of picolibc's crt0 and semihosting:
qemu-riscv32 in user mode (Debian's qemu 7.2) offers no semihosting, and picolibc's linker
script puts the stack and .data where qemu's Linux loader does not map them. So the program
links with ld's default elf32lriscv script (text at 0x10000, written next to the program on
first use), ``-nostartfiles -static``, and runs as a Linux executable under qemu-riscv32.

Instruction counts: a tiny qemu TCG plugin (``templates/test/ddnd_qemu_insn_count.c``, built
with host gcc) adds each translation block's instruction count on every execution; the count
is exact for user-mode code (system calls run in qemu and count as one ecall each).
"""

from __future__ import annotations

import functools
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ddnd_deploy.errors import DDNDError

TEMPLATES = Path(__file__).resolve().parent / "templates"

HOST_CC = os.environ.get("DDND_HOST_CC", "gcc")
RV32_CC = "riscv64-unknown-elf-gcc"
RV32_LD = "riscv64-unknown-elf-ld"
RV32_SIZE = "riscv64-unknown-elf-size"
QEMU_RV32 = "qemu-riscv32"

HOST_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-ffp-contract=off")
SANITIZE_FLAGS = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g",
                  "-fno-omit-frame-pointer")
RV32_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-O2", "-ffp-contract=off",
              "-march=rv32imc", "-mabi=ilp32", "--specs=picolibc.specs", "-nostartfiles",
              "-static", "-ffunction-sections", "-fdata-sections", "-Wl,--gc-sections",
              "-Wl,--no-warn-rwx-segments")


@dataclass
class RunResult:
    """What a compiled program did: exit status, output, and (qemu) instructions executed."""

    returncode: int
    stdout: str
    stderr: str
    instructions: int | None = None


@functools.lru_cache(maxsize=1)
def rv32_missing() -> str | None:
    """Why the rv32 toolchain cannot be used here (None when it can); probed once."""
    for tool in (RV32_CC, RV32_LD, RV32_SIZE, QEMU_RV32):
        if shutil.which(tool) is None:
            return (f"{tool} not found (install gcc-riscv64-unknown-elf, "
                    "picolibc-riscv64-unknown-elf, qemu-user)")
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "probe.c"
        src.write_text("#include <string.h>\nint probe(char *d, const char *s) "
                       "{ return (int)strlen(strcpy(d, s)); }\n")
        proc = subprocess.run([RV32_CC, "--specs=picolibc.specs", "-march=rv32imc",
                               "-mabi=ilp32", "-c", str(src), "-o", str(Path(tmp) / "p.o")],
                              capture_output=True, text=True)
    if proc.returncode != 0:
        return "picolibc for riscv64-unknown-elf not usable (install picolibc-riscv64-unknown-elf)"
    return None


def _compile(cmd: list[str], what: str) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        lines = proc.stderr.strip().splitlines() or ["(no output)"]
        first = next((ln for ln in lines if "error" in ln), lines[0])
        raise DDNDError(f"{what} failed: {first.strip()} ({len(lines)} lines of compiler output)")


def _sources(src_dir: Path, sources: Sequence[str | os.PathLike] | None) -> list[str]:
    if sources is None:
        found = sorted(str(p) for p in src_dir.glob("*.c"))
    else:
        found = [str(Path(s) if Path(s).is_absolute() else src_dir / s) for s in sources]
    if not found:
        raise DDNDError(f"no C sources to build in {src_dir}")
    for s in found:
        if not Path(s).is_file():
            raise DDNDError(f"C source {s} not found")
    return found


def _includes(src_dir: Path, include_dirs: Sequence[str | os.PathLike]) -> list[str]:
    return [f"-I{d}" for d in [src_dir, *include_dirs]]


def build_host(src_dir: str | os.PathLike, out: str | os.PathLike, sources=None,
               include_dirs: Sequence[str | os.PathLike] = (), sanitize: bool = False,
               defines: Sequence[str] = (), shared: bool = False) -> Path:
    """Compile C sources (default: every .c in src_dir) into a host program (or .so)."""
    src_dir, out = Path(src_dir), Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = [HOST_CC, *HOST_FLAGS, *(SANITIZE_FLAGS if sanitize else ()),
           *(("-shared", "-fPIC") if shared else ()),
           *(f"-D{d}" for d in defines), *_includes(src_dir, include_dirs),
           *_sources(src_dir, sources), "-o", str(out)]
    _compile(cmd, "host build" + (" (ASan/UBSan)" if sanitize else ""))
    return out


def rv32_linker_script(dest_dir: str | os.PathLike) -> Path:
    """ld's built-in elf32lriscv script, written to dest_dir (replaces picolibc.ld)."""
    dest = Path(dest_dir) / "ddnd_rv32_linux.ld"
    if dest.is_file():
        return dest
    proc = subprocess.run([RV32_LD, "-m", "elf32lriscv", "--verbose"], capture_output=True,
                          text=True, check=True)
    parts = proc.stdout.split("==================================================")
    if len(parts) < 3:
        raise DDNDError(f"could not read the default linker script from {RV32_LD} --verbose")
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(parts[1].strip() + "\n")
    return dest


def build_rv32(src_dir: str | os.PathLike, out: str | os.PathLike, sources=None,
               include_dirs: Sequence[str | os.PathLike] = (), defines: Sequence[str] = ()) -> Path:
    """Cross-compile C sources for rv32imc/ilp32 as a static program for qemu-riscv32.

    The sources must include ``ddnd_port_rv32.c`` (start-up and system calls).
    """
    reason = rv32_missing()
    if reason:
        raise DDNDError(f"cannot build for rv32: {reason}")
    src_dir, out = Path(src_dir), Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    script = rv32_linker_script(out.parent)
    cmd = [RV32_CC, *RV32_FLAGS, f"-T{script}", *(f"-D{d}" for d in defines),
           *_includes(src_dir, include_dirs), *_sources(src_dir, sources), "-o", str(out)]
    _compile(cmd, "rv32 build")
    return out


def insn_plugin(dest_dir: str | os.PathLike) -> Path:
    """Build (once) the qemu instruction-counting plugin into dest_dir."""
    dest = Path(dest_dir) / "libddnd_insn.so"
    if not dest.is_file():
        src = TEMPLATES / "test" / "ddnd_qemu_insn_count.c"
        _compile([HOST_CC, "-O2", "-shared", "-fPIC", "-fvisibility=hidden", str(src),
                  "-o", str(dest)], "qemu plugin build")
    return dest


def run(exe: str | os.PathLike, args: Sequence[str | os.PathLike] = (), rv32: bool = False,
        count_instructions: bool = False, cwd: str | os.PathLike | None = None,
        timeout: float = 300.0) -> RunResult:
    """Run a host program, or an rv32 program under qemu-riscv32 (optionally counting insns)."""
    exe = Path(exe).resolve()
    argv = [str(exe), *map(str, args)]
    log = None
    if rv32:
        prefix = [QEMU_RV32]
        if count_instructions:
            log = exe.parent / f".{exe.name}.{os.getpid()}.insns.log"
            prefix += ["-plugin", str(insn_plugin(exe.parent)), "-d", "plugin", "-D", str(log)]
        argv = prefix + argv
    elif count_instructions:
        raise DDNDError("instruction counts need an rv32 program (rv32=True)")
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=0:abort_on_error=0",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, cwd=cwd, timeout=timeout,
                              env=env)
    except subprocess.TimeoutExpired as exc:
        raise DDNDError(f"{exe.name} ran longer than {timeout:.0f} s") from exc
    insns = None
    if log is not None:
        text = log.read_text() if log.is_file() else ""
        log.unlink(missing_ok=True)
        match = re.search(r"ddnd_insns (\d+)", text)
        if match is None:
            raise DDNDError(f"qemu instruction-count plugin printed nothing for {exe.name}")
        insns = int(match.group(1))
    return RunResult(proc.returncode, proc.stdout, proc.stderr, insns)


def sizes(elf: str | os.PathLike) -> dict[str, int]:
    """.text/.data/.bss bytes of an rv32 ELF (riscv64-unknown-elf-size, Berkeley format)."""
    proc = subprocess.run([RV32_SIZE, str(elf)], capture_output=True, text=True)
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or len(lines) < 2:
        raise DDNDError(f"cannot read section sizes of {elf}: {proc.stderr.strip()}")
    text, data, bss = (int(v) for v in lines[1].split()[:3])
    return {"text_bytes": text, "data_bytes": data, "bss_bytes": bss}


def stage_sources(dest_dir: str | os.PathLike, groups: Sequence[str]) -> Path:
    """Copy template folders (e.g. "common", "control") flat into dest_dir for a build."""
    dest = Path(dest_dir)
    dest.mkdir(parents=True, exist_ok=True)
    for group in groups:
        for src in sorted((TEMPLATES / group).iterdir()):
            if src.suffix in (".c", ".h"):
                shutil.copyfile(src, dest / src.name)
    return dest
