"""The CLI's error boundary: expected failures become one line and an exit code.

- ``DDNDError`` (and subclasses): its message, exit 2 (bad input), 3 (does not fit), 4 (check
  failed).
- ``OSError`` (a read-only or full disk, a missing folder, permission denied): one line naming
  the path, the reason and what to do, exit 2 (``os_error``).
- Known exceptions of libraries that mean "this input file is malformed" (a protobuf that does
  not parse, an invalid ONNX graph): one line, exit 2 (``library_error``).
- Anything else is a bug: one line asking for ``--verbose``; with ``--verbose`` the traceback.

``quiet_third_party(verbose)`` keeps the warnings of OpenCV, FFmpeg, torch, onnx and ONNX
Runtime off stderr unless ``--verbose`` is given.
"""

from __future__ import annotations

import errno
import logging
import os
import sys
import warnings

from ddnd_deploy.errors import DDNDError

ADVICE = {
    errno.ENOSPC: "free some disk space or write elsewhere",
    errno.EDQUOT: "free some disk space or write elsewhere",
    errno.EROFS: "the file system is read-only; choose a writable output folder",
    errno.EACCES: "check the permissions, or choose another path",
    errno.EPERM: "check the permissions, or choose another path",
    errno.ENOENT: "check that the path exists",
    errno.ENOTDIR: "a part of the path is a file, not a folder; choose another path",
    errno.EISDIR: "the path is a folder; give a file name",
    errno.ENOTEMPTY: "the folder is not empty; choose another path",
    errno.EXDEV: "the output and its temporary file are on different file systems",
    errno.ENAMETOOLONG: "use a shorter path",
    errno.EMFILE: "too many open files; raise the limit (ulimit -n)",
}


def os_error(exc: OSError) -> DDNDError:
    """One DDNDError line for an OSError: what failed, on which path, and what to do."""
    where = exc.filename if exc.filename is not None else "a file"
    if getattr(exc, "filename2", None):
        where = f"{exc.filename} -> {exc.filename2}"
    reason = exc.strerror or str(exc) or type(exc).__name__
    code = errno.errorcode.get(exc.errno, "") if exc.errno else ""
    advice = ADVICE.get(exc.errno, "check the path and try again")
    return DDNDError(f"cannot access {where}: {reason}{f' [{code}]' if code else ''}; {advice}")


def library_error(exc: BaseException) -> DDNDError | None:
    """One line for the library exceptions that mean a malformed input file, else None."""
    name = type(exc).__name__
    module = type(exc).__module__ or ""
    if name == "DecodeError" and module.startswith("google.protobuf"):
        return DDNDError(f"cannot parse an input file as ONNX (protobuf: {str(exc)[:120]}); "
                         "give an .onnx file written by ddnd-deploy export or quantize")
    if name == "ValidationError" and module.startswith("onnx"):
        return DDNDError(f"the ONNX model is invalid: {str(exc).splitlines()[0][:160]}")
    if name == "TOMLDecodeError":
        return DDNDError(f"cannot parse a TOML file: {exc}")
    return None


def bug_line(exc: BaseException) -> str:
    first = str(exc).splitlines()[0][:200] if str(exc) else ""
    return (f"internal error: {type(exc).__name__}: {first} (a bug in ddnd-deploy; rerun with "
            "--verbose for the traceback and report it)")


_quiet_state = {"verbose": False}


def is_verbose() -> bool:
    return _quiet_state["verbose"]


def quiet_third_party(verbose: bool) -> None:
    """Keep third-party warnings and logs off stderr (unless verbose). Called before any verb
    imports OpenCV, torch or ONNX Runtime, so the environment variables take effect."""
    _quiet_state["verbose"] = verbose
    if verbose:
        return
    warnings.filterwarnings("ignore")
    os.environ.setdefault("OPENCV_LOG_LEVEL", "SILENT")
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET
    os.environ.setdefault("OPENCV_VIDEOIO_DEBUG", "0")
    os.environ.setdefault("TORCH_CPP_LOG_LEVEL", "ERROR")
    for name in ("onnx", "onnxruntime", "torch", "matplotlib", "PIL"):
        logging.getLogger(name).setLevel(logging.ERROR)
    if "cv2" in sys.modules:  # already imported: set its level directly
        try:
            sys.modules["cv2"].setLogLevel(0)
        except Exception:  # noqa: BLE001 - an OpenCV build without the call stays as it is
            pass


def quiet_onnxruntime() -> None:
    """ONNX Runtime's default logger to ERROR (sessions opened outside ortsession, e.g. by its
    quantizer, log warnings otherwise)."""
    if is_verbose():
        return
    try:
        import onnxruntime as ort  # only the verbs that run ORT pay for loading it
    except ImportError:
        return
    ort.set_default_logger_severity(3)
