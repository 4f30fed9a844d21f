"""Helpers of the bad-input tests: the one-line error check, folder snapshots, a simulated full
or read-only disk, and small fixtures (a tiny QDQ model, a folder of photos)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

H, W = 32, 48


def one_line(r, code: int) -> str:
    """Assert exit ``code`` and an error of ONE line, the last on stderr, with no traceback (the
    progress lines a verb printed before failing may precede it); that line."""
    assert r.exception is None, repr(r.exception)
    assert r.exit_code == code, r.output
    assert "Traceback" not in r.stderr, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if "error" in ln.lower()]
    assert len(errors) == 1 and lines[-1] == errors[0], r.stderr
    assert errors[0].startswith("error: ")
    return errors[0]


def snapshot(path: Path) -> dict:
    """{relative path: bytes} of every file under path (hidden ones too), or of path itself."""
    path = Path(path)
    if path.is_file():
        return {".": path.read_bytes()}
    if not path.exists():
        return {}
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def leftovers(root: Path) -> list[Path]:
    return [p for p in Path(root).rglob("*") if ".ddnd-tmp-" in p.name or ".ddnd-old-" in p.name]


def fail_replace(monkeypatch, code: int, when=lambda dst: True):
    """Make os.replace raise OSError(code) when it would put new data (a temporary file or
    folder) at a destination where ``when`` holds, as a full or read-only disk does."""
    real = os.replace

    def fake(src, dst, *a, **k):
        if ".ddnd-tmp-" in str(src) and when(str(dst)):
            raise OSError(code, os.strerror(code), str(dst))
        return real(src, dst, *a, **k)

    monkeypatch.setattr(os, "replace", fake)


@pytest.fixture(scope="module")
def models(tmp_path_factory, oakd_dir):
    """(float ONNX, QDQ ONNX) of a seeded random DDND student at 32 x 48."""
    from tests.conftest import tiny_student

    onnx_path, qdq, _ = tiny_student(tmp_path_factory.mktemp("bad_inputs_model"), oakd_dir, H, W)
    return onnx_path, qdq


@pytest.fixture
def photos(tmp_path, oakd_dir):
    """A folder of 6 real frames (a user's photos)."""
    src = tmp_path / "photos"
    src.mkdir()
    for p in sorted(oakd_dir.glob("*.png"))[:6]:
        (src / p.name).write_bytes(p.read_bytes())
    return src
