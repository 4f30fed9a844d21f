"""Forged caches, outputs over inputs, special files, damaged ELFs and ONNX, absurd options, and
paths that would reach a shell. Each case asserts the exit code, the one line (an ``error:`` line
for a refused run; for a bad cache, which only costs time, one ``warning:`` line and a run that
still succeeds with the same result), and that nothing was lost: the inputs keep their bytes and
no output or temporary file appears.
"""

from __future__ import annotations

import base64
import errno
import json
import math
import os
import shutil
import signal
import struct
import sys
import zlib
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto as TP
from onnx import helper as h
from onnx import numpy_helper

from tests.bad_input_helpers import fail_replace, leftovers, one_line, snapshot
from tests.conftest import REPO, run_cli
from tests.test_qdq import tiny_depth_model

CALIB = REPO / "calib"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A tiny float ONNX, its QDQ model (nearest rounding, from a fresh cache) and a copy of six
    calibration frames."""
    from ddnd_deploy.cli import cli  # noqa: F401  (the group must import)

    tmp = tmp_path_factory.mktemp("trust")
    onnx.save(tiny_depth_model(), tmp / "m.onnx")
    frames = tmp / "frames"
    frames.mkdir()
    for p in sorted(CALIB.glob("*.png"))[:6]:
        shutil.copyfile(p, frames / p.name)
    mp = pytest.MonkeyPatch()
    mp.setenv("DDND_DEPLOY_CACHE", str(tmp / "cache"))
    r = run_cli("quantize", tmp / "m.onnx", "--calib", frames, "--no-adaround", "-o", tmp / "m.int8.onnx")
    mp.undo()
    assert r.exit_code == 0, r.output
    return tmp


@contextmanager
def deadline(seconds: int):
    """Fail (instead of hanging the suite) when the block takes longer than ``seconds``."""
    def boom(*_):
        raise TimeoutError(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, boom)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def only_warning(r, *words) -> str:
    """A run that succeeded with exactly one ``warning:`` line on stderr, containing ``words``."""
    assert r.exception is None, repr(r.exception)
    assert r.exit_code == 0, r.output
    assert "Traceback" not in r.stderr, r.stderr
    assert not [ln for ln in r.stderr.splitlines() if ln.lower().startswith("error")], r.stderr
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1, r.stderr
    for w in words:
        assert w in warnings[0], (w, warnings[0])
    return warnings[0]


# ============================================================ calibration cache, forged

def _calib_entry(cache: Path) -> Path:
    (path,) = [p for p in sorted((cache / "calib").glob("*.json"))
               if not p.name.startswith(("rounding-", "search-"))]
    return path


def _forge_ranges(path: Path, edit) -> None:
    """Every range edited by ``edit(lo, hi)`` and the checksum recomputed: a whole, consistent
    file whose numbers lie."""
    from ddnd_deploy.quant.calibrate import _content_sha256

    data = json.loads(path.read_text())
    data["ranges"] = {k: list(edit(*v)) for k, v in data["ranges"].items()}
    data["sha256"] = _content_sha256(data)
    path.write_text(json.dumps(data))


@pytest.fixture
def cache(tiny, tmp_path, monkeypatch):
    """A private copy of the tiny model's calibration cache, in use."""
    dst = tmp_path / "cache"
    shutil.copytree(tiny / "cache", dst)
    monkeypatch.setenv("DDND_DEPLOY_CACHE", str(dst))
    return dst


def _quantize(tiny, out, *extra):
    return run_cli("quantize", tiny / "m.onnx", "--calib", tiny / "frames", "--no-adaround", "-o", out, *extra)


@pytest.mark.parametrize("edit, words", [
    (lambda lo, hi: (0.0, 0.0), "frames show"),                                     # every range [0, 0]
    (lambda lo, hi: (lo / 10, hi / 10), "covers"),                                  # clipped to a tenth
    (lambda lo, hi: (lo * 1000 - 1, hi * 1000 + 1), "wider"),                        # a thousand times wider
    (lambda lo, hi: (hi, hi), "frames show"),                                       # collapsed on the top
    (lambda lo, hi: (lo + (hi - lo) / 2, hi + (hi - lo) / 2), "cover"),    # shifted half a span
], ids=["zero", "tenth", "wide", "collapsed", "shifted"])
def test_forged_calibration_ranges_are_checked_against_the_frames(tiny, cache, tmp_path, edit, words):
    path = _calib_entry(cache)
    _forge_ranges(path, edit)
    r = _quantize(tiny, tmp_path / "q.onnx")
    only_warning(r, "calibration cache", str(path), words, "recomputing")
    assert (tmp_path / "q.onnx").read_bytes() == (tiny / "m.int8.onnx").read_bytes()
    again = _quantize(tiny, tmp_path / "q2.onnx")   # the entry was rewritten: believed now
    assert again.exit_code == 0 and "warning" not in again.stderr and "calibration cache" in again.stdout


def test_a_calibration_entry_for_other_frames_is_not_believed(tiny, cache, tmp_path):
    from ddnd_deploy.quant.calibrate import _content_sha256

    path = _calib_entry(cache)
    data = json.loads(path.read_text())
    data["frames_sha256"] = "0" * 64
    data["sha256"] = _content_sha256(data)
    path.write_text(json.dumps(data))
    only_warning(_quantize(tiny, tmp_path / "q.onnx"), str(path), "sha256")
    assert (tmp_path / "q.onnx").read_bytes() == (tiny / "m.int8.onnx").read_bytes()


@pytest.mark.parametrize("content, words", [
    ("[" * 100_000 + "]" * 100_000, "nested"),
    ('{"ranges": {"a": [Infinity, NaN]}}', "Infinity"),
    ('{"ranges": ', "JSON"),
    (b"\xff\xfe{}", "UTF-8"),
    ("", "JSON"),
], ids=["nested", "infinity", "truncated", "not-utf8", "empty"])
def test_an_unreadable_calibration_entry_is_a_warning_and_a_rewrite(tiny, cache, tmp_path, content, words):
    path = _calib_entry(cache)
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    r = _quantize(tiny, tmp_path / "q.onnx")
    line = only_warning(r, str(path), "recomputing")
    assert words.lower() in line.lower(), line
    assert (tmp_path / "q.onnx").read_bytes() == (tiny / "m.int8.onnx").read_bytes()
    assert json.loads(path.read_text())["sha256"]


def test_a_folder_where_the_calibration_entry_should_be(tiny, cache, tmp_path):
    path = _calib_entry(cache)
    path.unlink()
    path.mkdir()
    (path / "keep").write_text("someone's file\n")
    r = _quantize(tiny, tmp_path / "q.onnx")
    assert r.exit_code == 0, r.output
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]
    assert warnings and all(str(path) in w for w in warnings), r.stderr
    assert (tmp_path / "q.onnx").read_bytes() == (tiny / "m.int8.onnx").read_bytes()
    assert (path / "keep").read_text() == "someone's file\n"


def test_a_calibration_entry_on_a_special_file(tiny, cache, tmp_path):
    path = _calib_entry(cache)
    path.unlink()
    path.symlink_to("/dev/zero")
    with deadline(120):
        r = _quantize(tiny, tmp_path / "q.onnx")
    assert r.exit_code == 0, r.output
    assert any("not a regular file" in ln for ln in r.stderr.splitlines() if ln.startswith("warning:")), r.stderr
    assert (tmp_path / "q.onnx").read_bytes() == (tiny / "m.int8.onnx").read_bytes()


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS], ids=["full", "read-only"])
def test_a_cache_that_cannot_be_written_costs_time_not_the_run(tiny, tmp_path, monkeypatch, code):
    monkeypatch.setenv("DDND_DEPLOY_CACHE", str(tmp_path / "cache"))
    fail_replace(monkeypatch, code, when=lambda dst: f"{os.sep}calib{os.sep}" in dst)
    r = _quantize(tiny, tmp_path / "q.onnx")
    only_warning(r, "calibration cache", "not written", "next run recomputes")
    assert (tmp_path / "q.onnx").read_bytes() == (tiny / "m.int8.onnx").read_bytes()
    assert leftovers(tmp_path) == []


def test_an_unwritable_cache_folder_costs_time_not_the_run(tiny, tmp_path, monkeypatch):
    (tmp_path / "afile").write_text("x")
    monkeypatch.setenv("DDND_DEPLOY_CACHE", str(tmp_path / "afile" / "cache"))   # cannot be made
    r = _quantize(tiny, tmp_path / "q.onnx")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "q.onnx").read_bytes() == (tiny / "m.int8.onnx").read_bytes()
    assert (tmp_path / "afile").read_text() == "x"


# ============================================================ AdaRound cache, forged

ADA = ("--adaround-iters", "4")


@pytest.fixture(scope="module")
def ada(tiny, tmp_path_factory):
    """(cache folder, the QDQ bytes AdaRound makes) for the tiny model, learned once."""
    cache = tmp_path_factory.mktemp("ada_cache")
    mp = pytest.MonkeyPatch()
    mp.setenv("DDND_DEPLOY_CACHE", str(cache))
    out = cache.parent / "ada.int8.onnx"
    r = run_cli("quantize", tiny / "m.onnx", "--calib", tiny / "frames", *ADA, "-o", out)
    mp.undo()
    assert r.exit_code == 0, r.output
    assert list((cache / "calib").glob("rounding-*.json")), "AdaRound wrote no cache entry"
    return cache, out.read_bytes()


def _ada_run(tiny, cache_dir, out, monkeypatch):
    monkeypatch.setenv("DDND_DEPLOY_CACHE", str(cache_dir))
    return run_cli("quantize", tiny / "m.onnx", "--calib", tiny / "frames", *ADA, "-o", out)


def _forge_rounding(path: Path, edit) -> None:
    from ddnd_deploy.quant.calibrate import _content_sha256

    data = json.loads(path.read_text())
    for entry in data["weights"].values():
        q = np.frombuffer(base64.b64decode(entry["int8"]), np.int8).astype(np.int16)
        entry["int8"] = base64.b64encode(np.clip(edit(q), -127, 127).astype(np.int8).tobytes()).decode()
    data["sha256"] = _content_sha256(data)
    path.write_text(json.dumps(data, sort_keys=True))


@pytest.mark.parametrize("edit, words", [
    (lambda q: q + np.where(q < 0, 1, -1) * 2, "neither the floor nor the ceiling"),   # two steps off
    (lambda q: q + 1, "off the float model"),                      # a step: some still floor/ceil, the model worse
    (lambda q: q * 0, "floor nor the ceiling"),                    # a zeroed entry
    (lambda q: -q, "floor nor the ceiling"),                       # signs flipped
], ids=["two-steps", "one-step", "zeroed", "negated"])
def test_forged_adaround_weights_are_checked_and_relearned(tiny, ada, tmp_path, monkeypatch, edit, words):
    cache = tmp_path / "cache"
    shutil.copytree(ada[0], cache)
    (path,) = sorted((cache / "calib").glob("rounding-*.json"))
    _forge_rounding(path, edit)
    r = _ada_run(tiny, cache, tmp_path / "q.onnx", monkeypatch)
    line = only_warning(r, "AdaRound cache", str(path), "learning the rounding again")
    assert words in line or "floor nor the ceiling" in line or "off the float model" in line, line
    assert (tmp_path / "q.onnx").read_bytes() == ada[1]


@pytest.mark.parametrize("content", ["[" * 100_000, "folder"], ids=["nested", "folder"])
def test_an_unreadable_adaround_entry_is_relearned(tiny, ada, tmp_path, monkeypatch, content):
    cache = tmp_path / "cache"
    shutil.copytree(ada[0], cache)
    (path,) = sorted((cache / "calib").glob("rounding-*.json"))
    if content == "folder":
        path.unlink()
        path.mkdir()
    else:
        path.write_text(content)
    r = _ada_run(tiny, cache, tmp_path / "q.onnx", monkeypatch)
    assert r.exit_code == 0, r.output
    warnings = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]
    assert warnings and all("AdaRound cache" in w and str(path) in w for w in warnings), r.stderr
    assert (tmp_path / "q.onnx").read_bytes() == ada[1]


# ============================================================ an output over an input

def test_quantize_onto_a_calibration_frame_is_refused(tiny, tmp_path):
    frames = tmp_path / "cal"
    shutil.copytree(tiny / "frames", frames)
    victim = sorted(frames.glob("*.png"))[0]
    before = snapshot(frames)
    line = one_line(run_cli("quantize", tiny / "m.onnx", "--calib", frames, "--no-adaround", "-o", victim), 2)
    assert victim.name in line and "input" in line
    assert snapshot(frames) == before


def test_quantize_onto_a_frame_a_list_names_is_refused(tiny, tmp_path):
    frames = tmp_path / "cal"
    shutil.copytree(tiny / "frames", frames)
    names = sorted(p.name for p in frames.glob("*.png"))
    (frames / "list.txt").write_text("".join(f"{n}\n" for n in names))
    victim = frames / names[-1]
    before = snapshot(frames)
    line = one_line(run_cli("quantize", tiny / "m.onnx", "--calib", frames / "list.txt", "--no-adaround",
                            "-o", victim), 2)
    assert victim.name in line
    assert snapshot(frames) == before


def test_quantize_onto_a_hard_link_of_its_model_is_refused(tiny, tmp_path):
    model = tmp_path / "m.onnx"
    shutil.copyfile(tiny / "m.onnx", model)
    os.link(model, tmp_path / "alias.onnx")
    before = snapshot(tmp_path)
    one_line(run_cli("quantize", model, "--calib", tiny / "frames", "--no-adaround", "-o", tmp_path / "alias.onnx"), 2)
    assert snapshot(tmp_path) == before


def test_export_onto_a_frame_it_checks_parity_on_is_refused(tmp_path):
    frames = tmp_path / "cal"
    frames.mkdir()
    for p in sorted(CALIB.glob("*.png"))[:2]:
        shutil.copyfile(p, frames / p.name)
    victim = sorted(frames.glob("*.png"))[0]
    before = snapshot(frames)
    one_line(run_cli("export", "--preset", "ddnd", "--height", "32", "--width", "32", "--frames", frames,
                     "-o", victim), 2)
    assert snapshot(frames) == before


@pytest.mark.parametrize("verb", ["emit", "frames"])
@pytest.mark.parametrize("where", [".", ".."], ids=["cwd", "parent"])
def test_an_output_folder_that_is_or_holds_the_current_folder(tiny, tmp_path, monkeypatch, verb, where):
    work = tmp_path / "work" / "here"
    work.mkdir(parents=True)
    (work / "notes.txt").write_text("mine\n")
    monkeypatch.chdir(work)
    before = snapshot(tmp_path / "work")
    src = tiny / "m.int8.onnx" if verb == "emit" else tiny / "frames"
    line = one_line(run_cli(verb, src, "-o", where, *(("--no-link",) if verb == "emit" else ())), 2)
    assert "current folder" in line
    assert snapshot(tmp_path / "work") == before


def test_frames_whose_outputs_would_share_a_name_are_all_written(tmp_path):
    """``scene.png`` and ``scene.bmp`` both become frames, under distinct names: none is lost."""
    src = tmp_path / "shots"
    src.mkdir()
    png = sorted(CALIB.glob("*.png"))[0]
    shutil.copyfile(png, src / "scene.png")
    from PIL import Image

    Image.open(png).save(src / "scene.bmp")
    shutil.copyfile(sorted(CALIB.glob("*.png"))[1], src / "SCENE.jpg")
    shutil.copyfile(sorted(CALIB.glob("*.png"))[2], src / "other.png")
    before = snapshot(src)
    r = run_cli("frames", src, "-o", tmp_path / "out", "--holdout-every", "0")
    assert r.exit_code == 0, r.output
    assert "wrote 4 calibration frames" in r.stdout
    written = sorted(p.name.lower() for p in (tmp_path / "out").rglob("*.png"))
    assert len(written) == 4 and len(set(written)) == 4, written
    assert snapshot(src) == before


# ============================================================ unbounded reads, special files

def _budget(tiny, tmp_path, *extra):
    return run_cli("budget", tiny / "m.int8.onnx", "-o", tmp_path / "r", *extra)


@pytest.mark.parametrize("option", ["--elf", "--measured"])
def test_budget_refuses_a_device_as_a_file(tiny, tmp_path, option):
    with deadline(60):
        line = one_line(_budget(tiny, tmp_path, option, "/dev/zero"), 2)
    assert "/dev/zero" in line and "not a regular file" in line
    assert not (tmp_path / "r").exists()


def test_budget_refuses_a_measured_file_too_large_to_be_one(tiny, tmp_path):
    big = tmp_path / "huge.json"
    with open(big, "wb") as f:
        f.truncate(1 << 30)   # sparse: a gigabyte of zeros, no disk used
    with deadline(60):
        line = one_line(_budget(tiny, tmp_path, "--measured", big), 2)
    assert "bytes" in line and "more than" in line
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("where", ["direct", "in-folder", "in-list"])
def test_frames_refuses_a_fifo_instead_of_hanging(tmp_path, where):
    src = tmp_path / "src"
    src.mkdir()
    shutil.copyfile(sorted(CALIB.glob("*.png"))[0], src / "a.png")
    fifo = src / "pipe.png"
    os.mkfifo(fifo)
    given = {"direct": fifo, "in-folder": src, "in-list": src / "list.txt"}[where]
    if where == "in-list":
        (src / "list.txt").write_text("a.png\npipe.png\n")
    with deadline(60):
        line = one_line(run_cli("frames", given, "-o", tmp_path / "out"), 2)
    assert "pipe.png" in line and ("FIFO" in line or "regular file" in line)
    assert not (tmp_path / "out").exists()


def test_a_frame_list_naming_a_device(tmp_path):
    lst = tmp_path / "list.txt"
    lst.write_text("/dev/zero\n")
    with deadline(60):
        line = one_line(run_cli("frames", lst, "-o", tmp_path / "out"), 2)
    assert "/dev/zero" in line
    assert not (tmp_path / "out").exists()


def test_a_frame_list_that_is_not_utf8(tmp_path):
    shutil.copyfile(sorted(CALIB.glob("*.png"))[0], tmp_path / "a.png")
    lst = tmp_path / "list.txt"
    lst.write_bytes(b"a.png\n\xff\xfe\xfd.png\n")
    line = one_line(run_cli("frames", lst, "-o", tmp_path / "out"), 2)
    assert "UTF-8" in line and "list.txt" in line
    assert lst.read_bytes() == b"a.png\n\xff\xfe\xfd.png\n" and not (tmp_path / "out").exists()


def test_a_frame_list_too_large_to_be_one(tmp_path):
    lst = tmp_path / "list.txt"
    with open(lst, "wb") as f:
        f.truncate(1 << 30)
    with deadline(60):
        line = one_line(run_cli("frames", lst, "-o", tmp_path / "out"), 2)
    assert "more than" in line
    assert not (tmp_path / "out").exists()


def _png(width: int, height: int, body: bytes = b"") -> bytes:
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(body)) + chunk(b"IEND", b"")


@pytest.mark.parametrize("w, h", [(100_000, 100_000), (2**31 - 1, 1), (0, 10)], ids=["10G-pixels", "wide", "zero"])
def test_a_png_whose_header_claims_an_absurd_size(tmp_path, w, h):
    src = tmp_path / "src"
    src.mkdir()
    (src / "bomb.png").write_bytes(_png(w, h, b"\0" * 64))
    before = snapshot(src)
    with deadline(60):
        line = one_line(run_cli("frames", src, "-o", tmp_path / "out"), 2)
    assert "bomb.png" in line
    assert snapshot(src) == before and not (tmp_path / "out").exists()


# ============================================================ damaged ELF

def _rv32_elf(sections: list[tuple[str, int, int, int, int]]) -> bytearray:
    """A minimal little-endian 32-bit RISC-V ELF: (name, type, flags, address, size) sections."""
    names = b"\0" + b"".join(n.encode() + b"\0" for n, *_ in sections) + b".shstrtab\0"
    body = bytearray(52)
    offsets = []
    for _, kind, _, _, size in sections:
        offsets.append(len(body))
        if kind != 8:
            body += b"\0" * size
    str_off = len(body)
    body += names
    shoff = len(body)
    shdrs = [struct.pack("<10I", *[0] * 10)]
    pos = 1
    for (name, kind, flags, addr, size), off in zip(sections, offsets):
        shdrs.append(struct.pack("<10I", pos, kind, flags, addr, off, size, 0, 0, 4, 0))
        pos += len(name) + 1
    shdrs.append(struct.pack("<10I", pos, 3, 0, 0, str_off, len(names), 0, 0, 1, 0))
    body += b"".join(shdrs)
    hdr = b"\x7fELF" + bytes([1, 1, 1, 0]) + b"\0" * 8
    hdr += struct.pack("<HHIIIIIHHHHHH", 2, 243, 1, 0, 0, shoff, 0, 52, 0, 0, 40, len(shdrs), len(shdrs) - 1)
    body[:52] = hdr
    return body


GOOD_SECTIONS = [(".text", 1, 6, 0x1C000000, 4096), (".data", 1, 3, 0x1C001000, 256), (".bss", 8, 3, 0x1C001100, 512)]


def test_the_minimal_elf_of_these_tests_is_read(tiny, tmp_path):
    """The sound ELF the damaged cases start from: budget counts its 4096 B of code."""
    elf = tmp_path / "app.elf"
    elf.write_bytes(_rv32_elf(GOOD_SECTIONS))
    from ddnd_deploy.targets.elf import elf_sections

    assert elf_sections(elf) == {".text": 4096, ".data": 256, ".bss": 512, ".shstrtab": elf_sections(elf)[".shstrtab"]}
    r = _budget(tiny, tmp_path, "--elf", elf, "--json")
    assert r.exit_code == 0, r.output


def _damage(kind: str) -> bytes:
    b = _rv32_elf(GOOD_SECTIONS)
    shoff = struct.unpack_from("<I", b, 0x20)[0]
    if kind == "garbage-table":
        b[shoff:] = bytes((i * 37 + 11) % 256 for i in range(len(b) - shoff))
    elif kind == "table-past-end":
        struct.pack_into("<I", b, 0x20, len(b) + 1000)
    elif kind == "name-index":
        struct.pack_into("<H", b, 0x32, 200)
    elif kind == "section-past-end":
        struct.pack_into("<I", b, shoff + 40 + 20, 1 << 30)   # .text's size
    elif kind == "no-text":
        return bytes(_rv32_elf(GOOD_SECTIONS[1:]))
    elif kind == "truncated":
        return bytes(b[:40])
    elif kind == "entry-size":
        struct.pack_into("<H", b, 0x2E, 32)
    return bytes(b)


@pytest.mark.parametrize("kind", ["garbage-table", "table-past-end", "name-index", "section-past-end", "no-text",
                                  "truncated", "entry-size"])
def test_a_damaged_elf_is_refused_not_read_as_no_code(tiny, tmp_path, kind):
    elf = tmp_path / "app.elf"
    elf.write_bytes(_damage(kind))
    before = elf.read_bytes()
    line = one_line(_budget(tiny, tmp_path, "--elf", elf), 2)
    assert "app.elf" in line and ("damaged" in line or "truncated" in line)
    assert elf.read_bytes() == before and not (tmp_path / "r").exists()


# ============================================================ damaged ONNX

def _unused_input(m):
    m.graph.input.append(h.make_tensor_value_info("extra", TP.FLOAT, [1, 1, 4, 4]))


def _cycle(m):
    first, last = m.graph.node[0], m.graph.node[-1]
    nodes = list(m.graph.node)
    del m.graph.node[:]
    m.graph.node.extend([nodes[-1], *nodes[:-1]])   # the output node first: it reads what is not made yet
    assert first is not last


def _lying_dims(m):
    init = max(m.graph.initializer, key=lambda i: len(i.raw_data) or len(i.float_data))
    init.dims[0] = init.dims[0] * 4


@pytest.mark.parametrize("damage, words", [(_unused_input, "read by no node"), (_cycle, "before any node makes it"),
                                           (_lying_dims, "dims")], ids=["unused-input", "cycle", "lying-dims"])
@pytest.mark.parametrize("verb", ["budget", "emit", "quantize"])
def test_a_damaged_onnx_graph_is_one_line(tiny, tmp_path, damage, words, verb):
    src = tiny / ("m.onnx" if verb == "quantize" else "m.int8.onnx")
    m = onnx.load(str(src))
    damage(m)
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(m.SerializeToString())
    before = snapshot(tmp_path)
    args = {"budget": ("-o", tmp_path / "r"), "emit": ("-o", tmp_path / "c", "--no-link"),
            "quantize": ("--calib", tiny / "frames", "--no-adaround", "-o", tmp_path / "q.onnx")}[verb]
    line = one_line(run_cli(verb, bad, *args), 2)
    assert words in line, line
    assert snapshot(tmp_path) == before


# ============================================================ QDQ scales

@pytest.mark.parametrize("value", [0.0, -0.05, float("nan"), float("inf")], ids=["zero", "negative", "nan", "inf"])
@pytest.mark.parametrize("verb", ["budget", "emit"])
def test_a_qdq_scale_that_is_not_finite_and_positive(tiny, tmp_path, value, verb):
    m = onnx.load(str(tiny / "m.int8.onnx"))
    dq = next(n for n in m.graph.node if n.op_type == "DequantizeLinear")
    init = next(i for i in m.graph.initializer if i.name == dq.input[1])
    arr = numpy_helper.to_array(init).copy()
    arr.reshape(-1)[0] = value
    init.CopyFrom(numpy_helper.from_array(arr.astype(np.float32), init.name))
    bad = tmp_path / "bad.int8.onnx"
    bad.write_bytes(m.SerializeToString())
    before = snapshot(tmp_path)
    args = ("-o", tmp_path / "r") if verb == "budget" else ("-o", tmp_path / "c", "--no-link")
    line = one_line(run_cli(verb, bad, *args), 2)
    assert "scale" in line and "finite and positive" in line
    assert snapshot(tmp_path) == before


# ============================================================ budget --measured, target TOML

@pytest.mark.parametrize("content, words", [
    ('{"conv": Infinity}', "Infinity"),
    ('{"conv": NaN}', "NaN"),
    ('{"conv": -Infinity}', "Infinity"),
    ('{"conv": "1000"}', "cycles"),
    ('{"conv": [1000]}', "cycles"),
    ('{"conv": true}', "cycles"),
    ('{"conv": -5}', "cycles"),
    ('{"conv": 1e300}', "cycles"),
    ('[1, 2, 3]', "expected"),
    ('{}', "expected"),
    ('{"executors": {"c_gvsoc": {"layers": [1, 2]}}}', "name, cycles"),
], ids=["inf", "nan", "minus-inf", "string", "list", "bool", "negative", "huge", "array", "empty", "verify-layers"])
def test_measured_cycles_that_are_not_cycle_counts(tiny, tmp_path, content, words):
    meas = tmp_path / "measured.json"
    meas.write_text(content)
    line = one_line(_budget(tiny, tmp_path, "--measured", meas), 2)
    assert words in line, line
    assert meas.read_text() == content and not (tmp_path / "r").exists()


@pytest.mark.parametrize("old, new, key", [
    ("conv = 19.48 ", "conv = 1e-300 ", "compute.mac_per_cycle.conv"),
    ("l2_l1_bytes_per_cycle = ", "l2_l1_bytes_per_cycle = 1e-300 #", "bandwidth.l2_l1_bytes_per_cycle"),
    ("l3_l2_bytes_per_s = 100_000_000.0", "l3_l2_bytes_per_s = 1e-9", "bandwidth.l3_l2_bytes_per_s"),
    ("cluster_hz = ", "cluster_hz = 1e300 #", "clocks.cluster_hz"),
], ids=["mac-rate", "l1-bandwidth", "l3-bandwidth", "clock"])
def test_a_target_toml_with_absurd_rates(tiny, tmp_path, old, new, key):
    from ddnd_deploy.targets.profile import TARGETS_DIR

    text = (TARGETS_DIR / "gap8.toml").read_text()
    assert old in text, old
    toml = tmp_path / "mine.toml"
    toml.write_text(text.replace(old, new, 1))
    line = one_line(_budget(tiny, tmp_path, "--target", toml), 2)
    assert key in line and "out of range" in line
    assert not (tmp_path / "r").exists()


# ============================================================ options out of range

@pytest.mark.parametrize("args, words", [
    (("--hfov", "1e-300"), "--hfov"),
    (("--hfov", "180"), "--hfov"),
    (("--hfov", "nan"), "--hfov"),
    (("--blockers", "1000000"), "--blockers"),
    (("--scenes", "1000000000"), "--scenes"),
    (("--steps", "1000000000"), "--steps"),
], ids=["hfov-tiny", "hfov-180", "hfov-nan", "blockers", "scenes", "steps"])
def test_simulate_numbers_are_checked_before_any_work(tmp_path, args, words):
    line = one_line(run_cli("simulate", "--preset", "ddnd", "-o", tmp_path / "r",
                            *args), 2)
    assert words in line
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("seed", [str(2**70), "-1"], ids=["2**70", "negative"])
def test_quantize_seed_out_of_range(tiny, tmp_path, seed):
    line = one_line(_quantize(tiny, tmp_path / "q.onnx", "--seed", seed), 2)
    assert "--seed" in line
    assert not (tmp_path / "q.onnx").exists()


@pytest.mark.parametrize("size", [("16", "16"), ("16", "32"), ("32", "16")], ids=["16x16", "16x32", "32x16"])
def test_info_names_the_smallest_valid_size(size):
    line = one_line(run_cli("info", "--preset", "ddnd", "--height", size[0], "--width", size[1]), 2)
    assert "smallest is 32x32" in line and f"{size[0]}x{size[1]}" in line
    assert run_cli("info", "--preset", "ddnd", "--height", "32", "--width", "32").exit_code == 0


def test_train_resume_on_a_plain_checkpoint(tmp_path):
    import torch

    from ddnd_deploy.nn.checkpoint import save_checkpoint
    from ddnd_deploy.nn.depthnet import build_model
    from ddnd_deploy.nn.presets import get_preset

    cfg = get_preset("ddnd", height=32, width=32)
    torch.manual_seed(0)
    plain = tmp_path / "plain.pt"
    save_checkpoint(plain, cfg, build_model(cfg).state_dict())
    before = snapshot(tmp_path)
    line = one_line(run_cli("train", "-o", tmp_path / "new.pt", "--steps", "1", "--resume", plain), 2)
    assert "plain.pt" in line and "resume" in line
    assert snapshot(tmp_path) == before


def test_train_resume_on_garbage(tmp_path):
    bad = tmp_path / "x.resume"
    bad.write_bytes(b"PK\x03\x04 not a torch file")
    before = snapshot(tmp_path)
    line = one_line(run_cli("train", "-o", tmp_path / "new.pt", "--steps", "1", "--resume", bad), 2)
    assert "x.resume" in line
    assert snapshot(tmp_path) == before


# ============================================================ no path reaches a shell

HOSTILE = ["semi;touch PWNED;colon", "dollar $(touch PWNED) sub", "back`touch PWNED`tick", "with space"]


@pytest.mark.parametrize("name", HOSTILE, ids=["semicolon", "dollar-paren", "backtick", "space"])
def test_host_builds_and_runs_take_paths_as_arguments(tmp_path, monkeypatch, name):
    """The host C build and run (emit --check, verify's c_host, simulate's compiled network) pass
    every path as one argument: a folder named like a shell command runs nothing."""
    from ddnd_deploy.emit import build

    if shutil.which(build.HOST_CC) is None:
        pytest.skip(f"no host C compiler ({build.HOST_CC})")
    monkeypatch.chdir(tmp_path)
    d = tmp_path / name / name
    d.mkdir(parents=True)
    (d / "p.c").write_text('#include <stdio.h>\nint main(int c, char **v) { printf("%d %s\\n", c, v[1]); return 0; }\n')
    exe = build.build_host(d, d / "p")
    r = build.run(exe, [d / "arg"], cwd=d)
    assert r.returncode == 0 and r.stdout == f"2 {d / 'arg'}\n"
    assert not list(tmp_path.rglob("PWNED")) and not (Path.cwd() / "PWNED").exists()


def test_emit_check_host_under_hostile_folder_names(tiny, tmp_path, monkeypatch):
    from ddnd_deploy.emit import build

    if shutil.which(build.HOST_CC) is None:
        pytest.skip(f"no host C compiler ({build.HOST_CC})")
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "a;touch PWNED;b" / "c $(touch PWNED) d" / "e`touch PWNED`f"
    r = run_cli("emit", tiny / "m.int8.onnx", "-o", out, "--no-link", "--check", "host", "--frames", tiny / "frames")
    assert r.exit_code == 0, r.output
    assert (out / "ddnd_network.c").is_file()
    assert not list(tmp_path.rglob("PWNED"))


def test_no_shell_strings_in_the_package_or_bench():
    """No subprocess call takes a shell (shell=True, os.system, os.popen) anywhere, and outside
    the GAP SDK's make and simulator steps none runs ``bash -c``."""
    import re

    sdk_steps = {"ddnd_deploy/emit/sdk.py"}   # sources the SDK's env.sh once, its path an argument
    bad = []
    for root in ("ddnd_deploy", "bench"):
        for p in sorted((REPO / root).rglob("*.py")):
            rel = p.relative_to(REPO).as_posix()
            text = p.read_text()
            for pat in (r"shell\s*=\s*True", r"os\.system\(", r"os\.popen\(", r"\"(ba)?sh\",\s*\"-c\""):
                if re.search(pat, text) and not (rel in sdk_steps and "sh" in pat):
                    bad.append((rel, pat))
    assert bad == []
