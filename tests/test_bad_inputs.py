"""Careless and hostile inputs: each ends in exit 2 (bad input), 3 or 4 with ONE line on stderr
(no traceback), and nothing is lost: the inputs keep their bytes, an output folder that was not
ours is untouched, no temporary file is left behind. (Names that try to inject C and pickled
datasets: test_untrusted_names.py.)

Full disks and read-only folders are simulated by making ``os.replace`` raise the OSError
(ENOSPC, EROFS): the tests run as root, for whom chmod does not stop writes. A path under a
regular file (``afile/out``) stands in for a folder that cannot be created.
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from ddnd_deploy.fileio import Terminated, atomic_dir, cleanup_on_sigterm, output_set, write_text
from tests.bad_input_helpers import H, W, fail_replace, leftovers, models, one_line, photos, snapshot  # noqa: F401
from tests.conftest import REPO, run_cli



# ---------------------------------------------------------------- data loss

@pytest.mark.slow
def test_emit_refuses_a_folder_it_did_not_make(models, tmp_path):
    project = tmp_path / "project"
    project.mkdir()
    (project / "main.py").write_text("precious\n")
    before = snapshot(project)
    line = one_line(run_cli("emit", models[1], "-o", project), 2)
    assert "no .ddnd-emit" in line
    assert snapshot(project) == before


def test_emit_replaces_its_own_folder_and_follows_a_symlink(models, tmp_path):
    real, link = tmp_path / "real", tmp_path / "link"
    link.symlink_to(real, target_is_directory=True)
    for _ in range(2):
        r = run_cli("emit", models[1], "-o", link)
        assert r.exit_code == 0, r.output
    assert link.is_symlink() and (real / ".ddnd-emit").is_file() and (real / "ddnd_network.c").is_file()
    assert leftovers(tmp_path) == []


def test_emit_check_without_frames_fails_before_touching_the_folder(models, tmp_path):
    out = tmp_path / "c"
    assert run_cli("emit", models[1], "-o", out).exit_code == 0
    (out / "notes.txt").write_text("mine\n")
    before = snapshot(out)
    assert "--frames" in one_line(run_cli("emit", models[1], "-o", out, "--check", "host"), 2)
    assert snapshot(out) == before


def test_emit_under_a_file_fails_before_work(models, tmp_path):
    (tmp_path / "afile").write_text("x")
    assert "is a file" in one_line(run_cli("emit", models[1], "-o", tmp_path / "afile" / "out"), 2)


def test_frames_into_its_own_source_is_refused(photos):
    before = snapshot(photos)
    assert "is the input" in one_line(run_cli("frames", photos, "-o", photos), 2)
    assert snapshot(photos) == before


def test_frames_into_the_parent_of_its_source_is_refused(photos):
    parent = photos.parent
    before = snapshot(parent)
    assert "holds the input" in one_line(run_cli("frames", photos, "-o", parent), 2)
    assert snapshot(parent) == before


def test_frames_refuses_a_non_empty_unmarked_folder_and_replaces_its_own(photos, tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("keep\n")
    before = snapshot(other)
    assert "no .ddnd-frames" in one_line(run_cli("frames", photos, "-o", other), 2)
    assert snapshot(other) == before
    out = tmp_path / "frames"
    for _ in range(2):
        r = run_cli("frames", photos, "-o", out, "--height", H, "--width", W)
        assert r.exit_code == 0, r.output
    assert (out / ".ddnd-frames").is_file()


def test_the_shipped_calib_folder_carries_the_frames_marker():
    assert (REPO / "calib" / ".ddnd-frames").is_file()


def test_export_onto_its_checkpoint_is_refused(tmp_path):
    ckpt = tmp_path / "ddnd.pt"
    ckpt.write_bytes((REPO / "models" / "ddnd.pt").read_bytes())
    assert "is the input" in one_line(run_cli("export", ckpt, "-o", ckpt), 2)
    assert ckpt.read_bytes() == (REPO / "models" / "ddnd.pt").read_bytes()


def test_quantize_onto_its_model_is_refused(models, oakd_dir):
    before = snapshot(models[0])
    assert "is the input" in one_line(run_cli("quantize", models[0], "--calib", oakd_dir, "-o", models[0]), 2)
    assert snapshot(models[0]) == before


def test_train_never_replaces_a_checkpoint_without_force(tmp_path, monkeypatch):
    from ddnd_deploy.cli.train import checkpoint_output

    ckpt = tmp_path / "ddnd.pt"
    ckpt.write_bytes(b"trained")
    assert "--force" in one_line(run_cli("train", "-o", ckpt, "--steps", 1), 2)
    assert ckpt.read_bytes() == b"trained"
    monkeypatch.chdir(tmp_path)
    default = Path(checkpoint_output(None, "ddnd", False, []))
    assert default.parent == Path("runs") and default.name.startswith("ddnd-") and default.suffix == ".pt"
    assert checkpoint_output(str(ckpt), "ddnd", True, []) == str(ckpt)
    with pytest.raises(Exception, match="is the input"):
        checkpoint_output(str(ckpt), "ddnd", True, [ckpt])


def test_budget_reports_appear_all_or_none_on_a_full_disk(models, tmp_path, monkeypatch):
    reports = tmp_path / "reports"
    assert run_cli("budget", models[1], "-o", reports).exit_code == 0
    for p in reports.iterdir():
        p.write_text("old " + p.name)
    before = snapshot(reports)
    fail_replace(monkeypatch, errno.ENOSPC, when=lambda dst: dst.endswith(".json"))
    assert "ENOSPC" in one_line(run_cli("budget", models[1], "-o", reports), 2)
    assert snapshot(reports) == before
    assert leftovers(tmp_path) == []


@pytest.mark.slow
def test_verify_reports_appear_all_or_none(models, tmp_path, monkeypatch, oakd_dir):
    out = tmp_path / "reports"
    fail_replace(monkeypatch, errno.EROFS, when=lambda dst: dst.endswith("verify.md"))
    line = one_line(run_cli("verify", *models, "--frames", oakd_dir, "--limit", 1, "--no-peer",
                            "-o", out, "--max-abs-rel", 10, "--min-a1", 0, "--min-sqnr", -100,
                            "--min-within-1lsb", 0), 2)
    assert "read-only" in line
    assert snapshot(out) == {} and leftovers(tmp_path) == []


def test_output_set_rolls_back_every_file_when_a_rename_fails(tmp_path, monkeypatch):
    for name in ("a.md", "b.json"):
        (tmp_path / name).write_text("old")
    fail_replace(monkeypatch, errno.ENOSPC, when=lambda dst: dst.endswith("c.txt"))
    with pytest.raises(OSError):
        with output_set(tmp_path):
            for name in ("a.md", "b.json", "c.txt"):
                write_text(tmp_path / name, "new")
            assert (tmp_path / "a.md").read_text() == "old"  # nothing visible before the end
    assert snapshot(tmp_path) == {"a.md": b"old", "b.json": b"old"}


def test_sigterm_inside_an_atomic_folder_leaves_no_temporary(tmp_path):
    out = tmp_path / "c"
    old = signal.getsignal(signal.SIGTERM)
    cleanup_on_sigterm()
    try:
        with pytest.raises(Terminated):
            with atomic_dir(out, ".ddnd-emit") as tmp:
                (tmp / "half.c").write_text("int x;\n")
                signal.raise_signal(signal.SIGTERM)
    finally:
        signal.signal(signal.SIGTERM, old)
    assert not out.exists() and leftovers(tmp_path) == []


def test_stale_temporaries_of_killed_runs_are_cleaned_and_a_moved_folder_restored(models, tmp_path):
    dead = 2**22 + 12345  # above Linux's pid_max, so no process has it
    (tmp_path / f".c.ddnd-tmp-{dead}-0").mkdir()
    (tmp_path / f".c.ddnd-tmp-{dead}-0" / "half.c").write_text("x")
    (tmp_path / f".notes.md.ddnd-tmp-{dead}-3").write_text("half")
    moved = tmp_path / f".keep.ddnd-old-{dead}-1"
    moved.mkdir()
    (moved / "f.txt").write_text("was moved aside by a killed run")
    assert run_cli("emit", models[1], "-o", tmp_path / "c").exit_code == 0
    assert leftovers(tmp_path) == []
    assert (tmp_path / "keep" / "f.txt").read_text() == "was moved aside by a killed run"


# ---------------------------------------------------------------- OS errors: one line

@pytest.mark.slow
@pytest.mark.parametrize("code, word", [(errno.ENOSPC, "ENOSPC"), (errno.EROFS, "read-only"),
                                        (errno.EACCES, "EACCES")])
def test_emit_on_a_full_or_read_only_disk(models, tmp_path, monkeypatch, code, word):
    out = tmp_path / "c"
    assert run_cli("emit", models[1], "-o", out).exit_code == 0
    before = snapshot(out)
    fail_replace(monkeypatch, code)
    assert word.lower() in one_line(run_cli("emit", models[1], "-o", out), 2).lower()
    assert snapshot(out) == before and leftovers(tmp_path) == []


@pytest.mark.slow
def test_export_on_a_full_disk(tmp_path, monkeypatch):
    fail_replace(monkeypatch, errno.ENOSPC)
    assert "ENOSPC" in one_line(run_cli("export", "--preset", "ddnd", "--height", H, "--width", W,
                                        "-o", tmp_path / "m.onnx"), 2)
    assert snapshot(tmp_path) == {}


def test_quantize_on_a_full_disk(models, tmp_path, monkeypatch, oakd_dir):
    fail_replace(monkeypatch, errno.ENOSPC)
    out = tmp_path / "q.onnx"
    assert "ENOSPC" in one_line(run_cli("quantize", models[0], "--calib", oakd_dir, "--limit", 2,
                                        "--no-cache", "--no-adaround", "-o", out), 2)
    assert not out.exists() and leftovers(tmp_path) == []


def test_frames_on_a_full_disk(photos, tmp_path, monkeypatch):
    fail_replace(monkeypatch, errno.ENOSPC)
    assert "ENOSPC" in one_line(run_cli("frames", photos, "-o", tmp_path / "f", "--height", H, "--width", W), 2)
    assert not (tmp_path / "f").exists() and leftovers(tmp_path) == []


@pytest.mark.parametrize("where", ["file", "missing"])
def test_quantize_runs_without_an_unusable_cache_folder(models, tmp_path, oakd_dir, where):
    (tmp_path / "afile").write_text("x")
    cache = tmp_path / "afile" / "cache" if where == "file" else tmp_path / "new" / "cache"
    r = run_cli("quantize", models[0], "--calib", oakd_dir, "--limit", 2, "--cache-dir", cache,
                "--no-adaround", "-o", tmp_path / "q.onnx")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "q.onnx").is_file()
    assert ("unusable" in r.stderr) == (where == "file")


# ---------------------------------------------------------------- options checked before work

@pytest.mark.parametrize("args", [
    ("emit", "QDQ", "-o", "OUT", "--hfov", "nan"),
    ("emit", "QDQ", "-o", "OUT", "--c-avoid", "inf"),
    ("emit", "QDQ", "-o", "OUT", "--window", "0"),
    ("quantize", "FLOAT", "--calib", "CALIB", "-o", "OUT", "--percentile", "nan"),
    ("export", "--preset", "ddnd", "-o", "OUT", "--tolerance", "-inf"),
    ("train", "-o", "OUT", "--lr", "nan"),
    ("train", "-o", "OUT", "--min-depth", "5", "--max-depth", "1"),
    ("frames", "CALIB", "-o", "OUT", "--height", "0"),
    ("budget", "QDQ", "--height", "0", "-o", "OUT"),
    ("export", "--preset", "ddnd", "--height", "8", "--width", "8", "-o", "OUT"),
    ("info", "--preset", "ddnd", "--width", "100"),
])
def test_bad_numbers_and_sizes_are_one_line(models, tmp_path, oakd_dir, args):
    subst = {"QDQ": models[1], "FLOAT": models[0], "CALIB": oakd_dir, "OUT": tmp_path / "out"}
    one_line(run_cli(*[subst.get(a, a) for a in args]), 2)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("content", [b"garbage", b"", "no-config", "list-config"])
def test_malformed_checkpoints_are_one_line(tmp_path, content):
    import torch

    from ddnd_deploy.nn.checkpoint import FORMAT

    ckpt = tmp_path / "bad.pt"
    if content == "no-config":
        torch.save({"format": FORMAT, "state_dict": {}}, ckpt)
    elif content == "list-config":
        torch.save({"format": FORMAT, "config": [], "state_dict": []}, ckpt)
    else:
        ckpt.write_bytes(content)
    before = ckpt.read_bytes()
    one_line(run_cli("info", ckpt), 2)
    one_line(run_cli("export", ckpt, "-o", tmp_path / "m.onnx"), 2)
    assert ckpt.read_bytes() == before and not (tmp_path / "m.onnx").exists()


@pytest.mark.parametrize("old, new, key", [
    ("cores = 8 ", "cores = \"8\" ", "clocks.cores"),
    ("cores = 8 ", "cores = 0 ", "clocks.cores"),
    ("cores = 8 ", "cores = 65 ", "clocks.cores"),
    ("tile_cycles = 400", "tile_cycles = -4", "overhead.tile_cycles"),
    ("conv = 19.48 ", "conv = nan ", "compute.mac_per_cycle.conv"),
    ("depthwise = 1.244 ", "depthwise = 0.0 ", "compute.mac_per_cycle.depthwise"),
    ("l3_l2_bytes_per_s = 100_000_000.0", "l3_l2_bytes_per_s = inf", "bandwidth.l3_l2_bytes_per_s"),
    ("[bandwidth]", "[bandwidthx]", "bandwidth.l2_l1_bytes_per_cycle"),
    ("size = 65_536", "size = true", "memory.l1.size"),
    ("name = \"gap8\"", "name = 8", "name"),
    ("[clocks]", "clocks = 3\n[clocksx]", "clocks"),
    ("fc_hz = 250_000_000", "fc_hz = ", "TOML"),
])
def test_malformed_target_profiles_name_the_key(models, tmp_path, old, new, key):
    from ddnd_deploy.targets.profile import TARGETS_DIR

    text = (TARGETS_DIR / "gap8.toml").read_text()
    assert old in text
    toml = tmp_path / "mine.toml"
    toml.write_text(text.replace(old, new, 1))
    line = one_line(run_cli("budget", models[1], "--target", toml, "-o", tmp_path / "r"), 2)
    assert key in line
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("content", [b"not an onnx file", "truncated"])
def test_malformed_onnx_is_one_line(models, tmp_path, content):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(models[1].read_bytes()[:800] if content == "truncated" else content)
    one_line(run_cli("emit", bad, "-o", tmp_path / "c"), 2)
    one_line(run_cli("budget", bad, "-o", tmp_path / "r"), 2)
    assert not (tmp_path / "c").exists() and not (tmp_path / "r").exists()


def test_unreadable_frames_are_one_line(tmp_path):
    (tmp_path / "zero").mkdir()
    (tmp_path / "zero" / "a.png").write_bytes(b"")
    (tmp_path / "clip.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 8)
    one_line(run_cli("frames", tmp_path / "zero", "-o", tmp_path / "f"), 2)
    one_line(run_cli("frames", tmp_path / "clip.mp4", "-o", tmp_path / "f"), 2)
    assert not (tmp_path / "f").exists()


# ---------------------------------------------------------------- the boundary itself

def test_a_bug_is_one_line_and_verbose_shows_the_traceback(monkeypatch):
    import ddnd_deploy.nn.profile as profile

    def broken(*a, **k):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(profile, "model_summary", broken)
    r = run_cli("info", "--preset", "ddnd")
    assert r.exit_code == 1 and r.exception is None
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "internal error: ZeroDivisionError: boom" in lines[0] and "--verbose" in lines[0]
    r = run_cli("--verbose", "info", "--preset", "ddnd")
    assert isinstance(r.exception, ZeroDivisionError)


def test_third_party_messages_stay_off_stderr_unless_verbose(tmp_path):
    """FFmpeg's own complaint about a broken video reaches stderr only with --verbose."""
    clip = tmp_path / "clip.mp4"
    clip.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 8)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OPENCV_", "TORCH_CPP"))}
    env["PYTHONPATH"] = str(REPO)

    def run(*extra):
        return subprocess.run([sys.executable, "-m", "ddnd_deploy", *extra, "frames", str(clip), "-o",
                               str(tmp_path / "f")], capture_output=True, text=True, env=env, timeout=120)

    quiet, loud = run(), run("--verbose")
    assert quiet.returncode == loud.returncode == 2
    assert [ln for ln in quiet.stderr.splitlines() if ln.strip()] == [
        f"error: {clip}: unreadable video (OpenCV cannot open it)"]
    assert len([ln for ln in loud.stderr.splitlines() if ln.strip()]) > 1


def test_pipeline_refuses_a_build_folder_it_did_not_make_before_any_work(tmp_path):
    gap8 = tmp_path / "build" / "gap8"
    gap8.mkdir(parents=True)
    (gap8 / "main.c").write_text("/* my own app */\n")
    before = snapshot(tmp_path)
    line = one_line(run_cli("pipeline", "--build", tmp_path / "build", "-o", tmp_path / "reports"), 2)
    assert "no .ddnd-emit" in line
    assert snapshot(tmp_path) == before


def test_an_index_written_inside_an_output_set_lists_the_staged_reports(tmp_path):
    from ddnd_deploy.fileio import planned_files

    (tmp_path / "old.md").write_text("old")
    with output_set(tmp_path):
        write_text(tmp_path / "budget.md", "b")
        write_text(tmp_path / "figures" / "verify" / "f.png", "png")
        assert planned_files(tmp_path, "*.md") == [tmp_path / "budget.md", tmp_path / "old.md"]
        assert planned_files(tmp_path / "figures", "*.png", recursive=True) == [
            tmp_path / "figures" / "verify" / "f.png"]
        assert not (tmp_path / "budget.md").exists()
    assert (tmp_path / "budget.md").read_text() == "b"


def test_a_file_output_that_is_a_folder_fails_before_work(models, tmp_path, oakd_dir):
    (tmp_path / "dir").mkdir()
    for args in (("export", "--preset", "ddnd"), ("quantize", models[0], "--calib", oakd_dir),
                 ("train", "--steps", 1)):
        line = one_line(run_cli(*args, "-o", tmp_path / "dir"), 2)
        assert "is a folder" in line or "is a directory" in line  # ours, or click's dir_okay=False
    assert snapshot(tmp_path) == {}
