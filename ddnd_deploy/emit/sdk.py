"""The GAP SDK (GVSoC kit) as a subprocess: its environment captured once per board from its
``env.sh``, and ``make`` run in an application folder with argument lists (no shell string is
ever built from a path).

The kit is found through ``DDND_GAP_SDK`` (default ``~/.cache/ddnd-gap-sdk``). Boards:
``gapuino_v3`` (GAP8 rev C, the kit's default) and ``ai_deck`` (GAP8 rev B, the AI-deck).

The SDK's make rules paste folder paths into shell recipes unquoted, so a folder whose path
holds a space or a shell character would break the build or run a command: such a path is
refused in one line before any work (``check_make_path``); callers build in a folder of their
own naming instead (emit's link check, the GVSoC flows).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

from ddnd_deploy.errors import DDNDError

BOARDS = ("gapuino_v3", "ai_deck")
INSTALL = ("install the GAP SDK kit (GVSoC) and set DDND_GAP_SDK to its prefix, default ~/.cache/ddnd-gap-sdk; "
           "docs/kits.md says how")
SAFE_PATH = re.compile(r"^[A-Za-z0-9_./+,=@%-]+$")
_ENVIRONS: dict[tuple[str, str], dict[str, str]] = {}


def sdk_root() -> Path:
    return Path(os.environ.get("DDND_GAP_SDK", Path.home() / ".cache" / "ddnd-gap-sdk"))


def sdk_env_script() -> Path:
    return sdk_root() / "env.sh"


def sdk_missing() -> str | None:
    """Why the GAP SDK cannot be used here (None when it can)."""
    if not sdk_env_script().is_file():
        return f"no GAP SDK ({sdk_env_script()} missing: {INSTALL})"
    return None


def check_make_path(path: str | os.PathLike, what: str) -> Path:
    """The resolved path, or DDNDError (exit 2) when the SDK's make rules cannot take it."""
    p = Path(path).resolve()
    if not SAFE_PATH.match(str(p)):
        raise DDNDError(f"{what} {str(p)!r} cannot be built with the GAP SDK: its make rules need a path "
                       "of letters, digits and ._-+,=@%/ only (no spaces or shell characters)")
    return p


def sdk_environ(board: str = "gapuino_v3") -> dict[str, str]:
    """The environment env.sh sets up for board (captured once: bash sources it, env -0 prints it)."""
    if board not in BOARDS:
        raise DDNDError(f"unknown GAP8 board {board!r}; the boards are {', '.join(BOARDS)}")
    reason = sdk_missing()
    if reason:
        raise DDNDError(reason)
    script = str(sdk_env_script())
    key = (script, board)
    if key not in _ENVIRONS:
        env = dict(os.environ)
        env["DDND_GAP_BOARD"] = board
        proc = subprocess.run(["bash", "-c", 'source "$1" >/dev/null 2>&1 && env -0', "_", script],
                              capture_output=True, env=env, timeout=120)
        if proc.returncode != 0:
            raise DDNDError(f"sourcing {script} failed (exit {proc.returncode}): {INSTALL}")
        out = {}
        for item in proc.stdout.split(b"\0"):
            name, sep, value = item.decode(errors="replace").partition("=")
            if sep and name:
                out[name] = value
        if "GAP_SDK_HOME" not in out:
            raise DDNDError(f"{script} did not set GAP_SDK_HOME: {INSTALL}")
        _ENVIRONS[key] = out
    return dict(_ENVIRONS[key])


def build_dir(c_dir: Path, env: dict[str, str], ext: str = "") -> Path:
    """BUILD/<chip>/GCC_RISCV_FREERTOS<ext> of an application folder (the SDK's pmsis_defs.mk)."""
    chip = env.get("TARGET_CHIP", "GAP8_V3")
    return c_dir / "BUILD" / chip / f"GCC_RISCV_FREERTOS{ext}"


def make_jobs() -> int:
    """Parallel compile jobs for the SDK's build: the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:      # no sched_getaffinity (not Linux)
        return max(1, os.cpu_count() or 1)


def run_make(c_dir: Path, targets: list[str], variables: dict[str, str] | None = None,
             board: str = "gapuino_v3", timeout: float = 900.0) -> subprocess.CompletedProcess:
    """make TARGETS VAR=VALUE... in c_dir with the SDK's environment for board; its output as
    latin-1 text (every byte kept: GVSoC's UART model writes the bytes the app sends there).

    The ELF (the SDK's ``build`` target: objects, then the link) is made first with one compile
    job per CPU (``make_jobs``) where the targets need it (after a ``clean`` before it); the other
    targets then run one after another
    (the SDK's ``image``, ``flash_fs`` and ``run`` depend on the ELF only, so a parallel make could
    start GVSoC before gapy wrote the flash image). A failed build is returned as it is."""
    c_dir = check_make_path(c_dir, "the GAP8 application folder")
    env = sdk_environ(board)
    assigns = [f"{k}={v}" for k, v in (variables or {}).items()]
    jobs = f"-j{make_jobs()}"
    first = next((i for i, t in enumerate(targets) if t in ("build", "all")), None)
    if first is None:
        steps = [["make", *targets, *assigns]]
    else:       # what comes before the ELF (clean), the ELF in parallel, then the rest in order
        rest = [t for t in targets[first:] if t != "build"]
        steps = ([["make", *targets[:first], *assigns]] if first else []) + [["make", jobs, "build", *assigns]] \
            + ([["make", *rest, *assigns]] if rest else [])
    out = err = ""
    deadline = time.monotonic() + timeout
    for args in steps:
        proc = _make(args, c_dir, env, max(1.0, deadline - time.monotonic()), targets, timeout)
        out, err = out + proc.stdout, err + proc.stderr
        if proc.returncode != 0:
            break
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


_LIVE: set[subprocess.Popen] = set()
_LIVE_LOCK = threading.Lock()


def _make(args, c_dir, env, timeout, targets, whole) -> subprocess.CompletedProcess:
    """One make in a session of its own: on a timeout, or when the caller is interrupted, the
    whole process group goes (make, gapy and GVSoC under it), not make alone."""
    proc = subprocess.Popen(args, cwd=c_dir, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, encoding="latin-1", start_new_session=True)
    with _LIVE_LOCK:
        _LIVE.add(proc)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        _kill(proc)
        raise DDNDError(f"make {' '.join(targets)} in {c_dir} took longer than {whole:.0f} s") from exc
    except BaseException:
        _kill(proc)
        raise
    finally:
        with _LIVE_LOCK:
            _LIVE.discard(proc)
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


def _killpg(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def _kill(proc: subprocess.Popen) -> None:
    _killpg(proc)
    proc.communicate()


def kill_running_makes() -> None:
    """Stop every make this process started that is still running (and what runs under it):
    for a caller that gives up on a make running in another thread."""
    with _LIVE_LOCK:
        live = list(_LIVE)
    for proc in live:
        _killpg(proc)
