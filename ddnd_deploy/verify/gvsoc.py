"""The emitted GAP8 application on GVSoC: build it with the GAP SDK (the GVSoC kit, ``DDND_GAP_SDK``),
feed it frames, and read back its outputs, the cycles of every layer and the loop's phases.

Two flows, each building a copy of the application in a work folder of its own (so no flow
reuses another's build, and the emitted folder's name never reaches a shell):

- ``run_gvsoc`` (verify's c_gvsoc): frames as raw files at the model's input size and the weight
  image through hostfs (the Makefile's ``FRAMES_DIR`` flow);
- ``BoardApp`` / ``board_outputs`` (the board image; verify --board): the weight image in the
  HyperFlash's readfs partition, frames through the Himax camera model from 324x244 PGM files,
  cropped and resized on the GAP8, the setpoint frame encoded and sent on the UART; built with
  ``DDND_BOARD_TRACE`` so that it prints what it computed, on the ``gapuino_v3`` or the
  ``ai_deck`` board. ``with_board_loop`` puts its loop in c_gvsoc's row.

The application prints, per frame, ``ddnd_frame F cycles C cluster_hz H yaw_deg_q16 Y
speed_m_s_q16 V``, ``ddnd_loop F fc_hz HZ capture_us .. preprocess_us .. network_us .. control_us
.. send_us .. total_us T`` (microseconds on the FC's timer), ``ddnd_camera F fnv1a H`` (board
flow: the captured frame's checksum), ``ddnd_setpoint F HEX`` (board flow: the 14 bytes sent), one ``ddnd_cycles
F LAYER CYCLES L3_L2 L2_L1 L1_L2`` line per layer, and each graph output as ``ddnd_output F I
NBYTES`` followed by its bytes in hex; a refused boot ``ddnd_fault STATUS step S detail D`` (exit
16 + STATUS, which make reports as its run recipe's error: ``app_status``). GVSoC is cycle-approximate: its cycles are reported as GVSoC's.
"""

from __future__ import annotations

import binascii
import os
import re
import shutil
from pathlib import Path

import numpy as np

from ddnd_deploy.data.frames import frame_planes
from ddnd_deploy.emit.link import HEAP_RELOC, OVERFLOW, overflow
from ddnd_deploy.emit.sdk import build_dir, check_make_path, run_make, sdk_environ, sdk_missing
from ddnd_deploy.emit.writer import emitted_camera
from ddnd_deploy.errors import DDNDError, DoesNotFit
from ddnd_deploy.intops.intgraph import DTYPES
from ddnd_deploy.intops.oracle import run_oracle

CAM_W, CAM_H = 324, 244


def gvsoc_missing() -> str | None:
    """Why GVSoC cannot be used here (None when it can)."""
    reason = sdk_missing()
    return None if reason is None else f"GVSoC is not set up: {reason}"


def _work_copy(c_dir, work_dir) -> tuple[Path, Path]:
    """(a copy of the application's sources under work_dir, work_dir), both paths the SDK's make
    rules can take (else one line, before any work)."""
    reason = gvsoc_missing()
    if reason:
        raise DDNDError(reason)
    c_dir = Path(c_dir).resolve()
    if not (c_dir / "Makefile").is_file() or not (c_dir / "main.c").is_file():
        raise DDNDError(f"{c_dir} is not an emitted GAP8 application (no Makefile and main.c)")
    work = check_make_path(work_dir, "the GVSoC work folder")
    app = work / "app"
    if app.exists():
        shutil.rmtree(app)
    work.mkdir(parents=True, exist_ok=True)
    shutil.copytree(c_dir, app, ignore=shutil.ignore_patterns("BUILD", "host"))
    return app, work


def _failed(proc, work: Path, what: str) -> DDNDError:
    log = proc.stdout + proc.stderr
    over = overflow(log)                 # the image did not link: DoesNotFit (exit 3), as emit says it
    if over is not None:
        return over
    tail = [ln for ln in log.splitlines() if ln.startswith("ddnd")][-1:]
    return DDNDError(f"{what} failed on GVSoC (exit {proc.returncode}"
                     f"{': ' + tail[0] if tail else ''}; log {work / 'gvsoc.log'})")


def run_gvsoc(c_dir: str | os.PathLike, frames: list[np.ndarray], work_dir: str | os.PathLike,
              timeout: float = 1800.0, board: str = "gapuino_v3") -> dict:
    """Build and run the application in c_dir on GVSoC over frames (H x W or H x W x C uint8
    each, written as their planes: frames.frame_planes), frames and weight image from host files."""
    app, work = _work_copy(c_dir, work_dir)
    fdir = work / "frames"
    fdir.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        (fdir / f"frame_{i:03d}.raw").write_bytes(frame_planes(np.asarray(f, np.uint8)).tobytes())
    proc = run_make(app, ["all", "run"], {"FRAMES_DIR": str(fdir), "N_FRAMES": str(len(frames))},
                    board=board, timeout=timeout)
    (work / "gvsoc.log").write_text(proc.stdout + proc.stderr, encoding="latin-1")
    if proc.returncode != 0:
        raise _failed(proc, work, "the GAP8 application")
    return parse_log(proc.stdout)


def _crop_sources(sh: int, sw: int, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """ddnd_crop_resize_plan (ddnd_pgm.c): the source row of every destination row and the source
    column of every destination column (centre crop to the aspect of height x width, nearest
    pixel centres)."""
    cw, ch = sw, sh
    if sw * height > sh * width:
        cw = sh * width // height
    else:
        ch = sw * height // width
    x0, y0 = (sw - cw) // 2, (sh - ch) // 2
    ys = y0 + ((2 * np.arange(height) + 1) * ch) // (2 * height)
    xs = x0 + ((2 * np.arange(width) + 1) * cw) // (2 * width)
    return ys, xs


def camera_preprocess(cam: np.ndarray, height: int, width: int) -> np.ndarray:
    """ddnd_crop_resize (ddnd_pgm.c) in numpy: centre crop to the aspect of height x width, then
    nearest sampling of the pixel centres; what the GAP8 feeds the network from a camera frame."""
    ys, xs = _crop_sources(*cam.shape, height, width)
    return np.ascontiguousarray(cam[ys][:, xs], dtype=np.uint8)


def bayer_preprocess(raw: np.ndarray, height: int, width: int) -> np.ndarray:
    """ddnd_bayer_resize (ddnd_pgm.c) in numpy, the grey input of a Bayer (RGGB) frame of even
    sides (emit --camera bayer): each pixel the rounded mean (R + G + G + B + 2) // 4 of the 2x2
    quad holding the source pixel camera_preprocess would pick."""
    sh, sw = raw.shape
    if sh % 2 or sw % 2:
        raise ValueError(f"a Bayer frame has even sides; got {sw}x{sh}")
    ys, xs = _crop_sources(sh, sw, height, width)
    ys, xs = ys & ~1, xs & ~1
    q = raw.astype(np.uint32)
    quad = q[ys][:, xs] + q[ys][:, xs + 1] + q[ys + 1][:, xs] + q[ys + 1][:, xs + 1]
    return np.ascontiguousarray((quad + 2) >> 2, dtype=np.uint8)


def bayer_rgb_preprocess(raw: np.ndarray, height: int, width: int) -> np.ndarray:
    """ddnd_bayer_rgb (ddnd_pgm.c) in numpy, the RGB input (H x W x 3) of a Bayer (RGGB) frame of
    even sides (emit --camera bayer for an RGB model): each 2x2 quad (R G1 / G2 B) is one pixel
    (R, (G1 + G2 + 1) // 2, B) of the half-resolution frame, which camera_preprocess's crop and
    nearest sampling then resize."""
    sh, sw = raw.shape
    if sh % 2 or sw % 2:
        raise ValueError(f"a Bayer frame has even sides; got {sw}x{sh}")
    q = raw.astype(np.uint32)
    rgb = np.stack([q[0::2, 0::2], (q[0::2, 1::2] + q[1::2, 0::2] + 1) >> 1, q[1::2, 1::2]], axis=-1)
    ys, xs = _crop_sources(sh // 2, sw // 2, height, width)
    return np.ascontiguousarray(rgb[ys][:, xs], dtype=np.uint8)


def bayer_mosaic(rgb: np.ndarray) -> np.ndarray:
    """The RGGB frame a colour sensor makes of an H x W x 3 RGB image of even sides: R at even rows
    and columns, G at the two mixed places, B at odd rows and columns (what verify --board feeds
    the camera model for an RGB model)."""
    h, w = rgb.shape[:2]
    if h % 2 or w % 2 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"an RGGB mosaic is made of an RGB image of even sides; got {rgb.shape}")
    raw = np.empty((h, w), np.uint8)
    raw[0::2, 0::2], raw[0::2, 1::2] = rgb[0::2, 0::2, 0], rgb[0::2, 1::2, 1]
    raw[1::2, 0::2], raw[1::2, 1::2] = rgb[1::2, 0::2, 1], rgb[1::2, 1::2, 2]
    return raw


PREPROCESS = {"grey": camera_preprocess, "bayer": bayer_preprocess, "rgb": bayer_rgb_preprocess}


def write_pgm(path: Path, img: np.ndarray) -> None:
    h, w = img.shape
    path.write_bytes(f"P5\n{w} {h}\n255\n".encode() + np.ascontiguousarray(img, np.uint8).tobytes())


BOARD_BUILD_TARGETS = ["build"]                 # the ELF, once per board
BOARD_RUN_TARGETS = ["image", "flash_fs", "run"]  # gapy's flash image with the readfs partition, then GVSoC


def board_variables(n_frames: int) -> dict[str, str]:
    """The make variables of the board image under GVSoC (DDND_BOARD_TRACE) over n_frames frames."""
    return {"DDND_BOARD_TRACE": "1", "N_FRAMES": str(n_frames)}


class BoardApp:
    """The board image of one application, built once for one board under GVSoC
    (DDND_BOARD_TRACE: it prints what it computed), then run over camera frames, with the
    weight image it was emitted with or another one in its readfs partition."""

    def __init__(self, c_dir, work_dir, board: str = "gapuino_v3", n_frames: int = 2,
                 timeout: float = 1800.0):
        self.app, self.work = _work_copy(c_dir, work_dir)
        self.board, self.n_frames, self.timeout = board, n_frames, timeout
        self.vars = board_variables(n_frames)
        proc = run_make(self.app, BOARD_BUILD_TARGETS, self.vars, board=board, timeout=timeout)
        log = proc.stdout + proc.stderr
        (self.work / "build.log").write_text(log, encoding="latin-1")
        if proc.returncode != 0:
            over = OVERFLOW.search(log)
            if over or HEAP_RELOC.search(log):
                why = (f"{over[1]} overflowed by {int(over[2]):,} bytes" if over else
                       "no room is left in L2 for the runtime heap (ld: __heapl2ram_size does not fit)")
                raise DoesNotFit(f"the board image with DDND_BOARD_TRACE does not fit on {board}: {why} "
                                 f"(log {self.work / 'build.log'})")
            raise _failed(proc, self.work, f"building the board image for {board}")
        self.build = build_dir(self.app, sdk_environ(board), "_TRACE")

    def run(self, cams: list[np.ndarray], image: bytes | None = None, partition: bool = True,
            tag: str = "run") -> tuple[int, dict, str]:
        """(the application's exit status, parsed log, log) of one boot over cams (324x244 uint8
        each, fed in order by the camera model); image: other bytes for ddnd_l3.bin;
        partition=False: no readfs partition at all."""
        run_dir = self.work / tag
        run_dir.mkdir(parents=True, exist_ok=True)
        for i, c in enumerate(cams):
            if c.shape != (CAM_H, CAM_W):
                raise DDNDError(f"camera frame {i} is {c.shape[1]}x{c.shape[0]}, the HM01B0 gives {CAM_W}x{CAM_H}")
            write_pgm(run_dir / f"cam_{i}.pgm", c)
        variables = dict(self.vars, CAMERA_IMAGES=str(run_dir / "cam_%d.pgm"))
        if not partition:
            variables["READFS_FILES"] = ""
        elif image is not None:
            (run_dir / "ddnd_l3.bin").write_bytes(image)
            variables["READFS_FILES"] = str(run_dir / "ddnd_l3.bin")
        # the flash image (readfs) is made by gapy at 'image'; the ELF is not rebuilt
        proc = run_make(self.app, BOARD_RUN_TARGETS, variables, board=self.board, timeout=self.timeout)
        log = proc.stdout + proc.stderr
        (run_dir / "gvsoc.log").write_text(log, encoding="latin-1")
        return app_status(proc.returncode, log), parse_log(proc.stdout), log


def app_status(make_rc: int, log: str) -> int:
    """The application's exit status (pmsis_exit) from make's: make exits 2 when its run recipe
    fails and names the recipe's status in its "make: *** [...: run] Error N" line."""
    if make_rc == 0:
        return 0
    m = re.findall(r"^make: \*\*\* \[[^\]]*\brun\] Error (\d+)\s*$", log, re.M)
    return int(m[-1]) if m else make_rc


def parse_log(text: str) -> dict:
    """{frames: [{cycles, cluster_hz, yaw_deg_q16, speed_m_s_q16, loop, setpoint, layers, outputs}],
    fault: {status, step, detail} or None, boot: {model, image_bytes} or None, fault_setpoint}."""
    frames: dict[int, dict] = {}
    fault = boot = fault_setpoint = None
    lines = text.splitlines()

    def frame(k: int) -> dict:
        return frames.setdefault(k, {"layers": [], "outputs": {}, "loop": None, "setpoint": None})

    i = 0
    while i < len(lines):
        ln = lines[i].strip()
        at = ln.find("ddnd_")      # UART bytes (GVSoC's model prints them) may precede a line
        ln = ln[at:] if at > 0 else ln
        m = re.match(r"ddnd_frame (\d+) cycles (\d+) cluster_hz (\d+) yaw_deg_q16 (-?\d+)"
                     r"(?: speed_m_s_q16 (-?\d+))?", ln)
        if m:
            frame(int(m[1])).update({"cycles": int(m[2]), "cluster_hz": int(m[3]), "yaw_deg_q16": int(m[4]),
                                     "speed_m_s_q16": int(m[5]) if m[5] is not None else None})
        m = re.match(r"ddnd_loop (\d+) fc_hz (\d+) capture_us (\d+) preprocess_us (\d+) network_us (\d+) "
                     r"control_us (\d+) send_us (\d+) total_us (\d+)", ln)
        if m:
            keys = ("fc_hz", "capture_us", "preprocess_us", "network_us", "control_us", "send_us", "total_us")
            frame(int(m[1]))["loop"] = dict(zip(keys, (int(v) for v in m.groups()[1:])))
        m = re.match(r"ddnd_setpoint (-?\d+) ([0-9a-f]+)$", ln)
        if m:
            if int(m[1]) < 0:
                fault_setpoint = bytes.fromhex(m[2])
            else:
                frame(int(m[1]))["setpoint"] = bytes.fromhex(m[2])
        m = re.match(r"ddnd_camera (\d+) fnv1a ([0-9a-f]{8})", ln)
        if m:
            frame(int(m[1]))["camera_fnv1a"] = int(m[2], 16)
        m = re.match(r"ddnd_fault (\d+) step (\d+) detail (-?\d+)", ln)
        if m:
            fault = {"status": int(m[1]), "step": int(m[2]), "detail": int(m[3])}
        m = re.match(r"ddnd_boot model ([0-9a-f]+) image_bytes (\d+)", ln)
        if m:
            boot = {"model": m[1], "image_bytes": int(m[2])}
        m = re.match(r"ddnd_cycles (\d+) (\d+) (\d+) (\d+) (\d+) (\d+)", ln)
        if m:
            frame(int(m[1]))["layers"].append(
                {"layer": int(m[2]), "cycles": int(m[3]), "l3_to_l2": int(m[4]),
                 "l2_to_l1": int(m[5]), "l1_to_l2": int(m[6])})
        m = re.match(r"ddnd_output (\d+) (\d+) (\d+)", ln)
        if m:
            n, hexdata = int(m[3]), []
            while sum(len(h) for h in hexdata) < 2 * n and i + 1 < len(lines):
                i += 1
                hexdata.append(lines[i].strip())
            frame(int(m[1]))["outputs"][int(m[2])] = bytes.fromhex("".join(hexdata))
        i += 1
    return {"frames": [frames[k] for k in sorted(frames)], "fault": fault, "boot": boot,
            "fault_setpoint": fault_setpoint, "uart": uart_frames(text.encode("latin-1", "replace"))}


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF), the setpoint link's: the standard library's."""
    return binascii.crc_hqx(data, 0xFFFF)


def uart_frames(stream: bytes) -> list[dict]:
    """The setpoint frames (ddnd_link.h) whose version and CRC check, found in a byte stream
    (GVSoC's UART model writes what the app sends among the console text)."""
    out, i = [], 0
    while i + 14 <= len(stream):
        f = stream[i:i + 14]
        if f[0] == 0xDD and f[1] == 0x03 and crc16_ccitt_false(f[1:12]) == int.from_bytes(f[12:14], "little"):
            out.append({"seq": f[2], "status": f[3], "yaw_deg_q16": int.from_bytes(f[4:8], "little", signed=True),
                        "speed_m_s_q16": int.from_bytes(f[8:12], "little", signed=True), "bytes": bytes(f)})
            i += 14
        else:
            i += 1
    return out


def outputs_by_name(graph, got: dict) -> dict:
    """A frame's printed outputs as arrays by graph output name (every output, its shape checked)."""
    outs = {}
    for i, name in enumerate(graph.outputs):
        t = graph.tensors[name]
        arr = np.frombuffer(got["outputs"].get(i, b""), dtype=DTYPES[t.dtype])
        if arr.size != int(np.prod(t.shape)):
            raise DDNDError(f"GVSoC output {i} has {arr.size} values, {name} has {int(np.prod(t.shape))}")
        outs[name] = arr.reshape(t.shape)
    return outs


def loop_figures(res: dict, cycles_per_frame: int, cluster_hz: int) -> dict:
    """The whole loop's figures, timed on the FC's timer (mean over the frames), beside the
    network-only ones: loop_us_per_frame, loop_cycles_per_frame (in cluster cycles at
    cluster_hz, to compare with cycles_per_frame), loop_fps, and the phases in microseconds."""
    loops = [f["loop"] for f in res["frames"] if f.get("loop")]
    if not loops:
        return {}
    keys = ("capture_us", "preprocess_us", "network_us", "control_us", "send_us")
    phases = {k: round(float(np.mean([lp[k] for lp in loops])), 1) for k in keys}
    total_us = float(np.mean([lp["total_us"] for lp in loops]))
    net_fps = cluster_hz / cycles_per_frame if cycles_per_frame else 0.0
    loop_fps = 1e6 / total_us if total_us else 0.0
    return {"loop_us_per_frame": round(total_us, 1), "loop_cycles_per_frame": int(round(total_us * cluster_hz / 1e6)),
            "loop_fps": round(loop_fps, 4), "loop_phases_us": phases, "fc_hz": loops[-1]["fc_hz"],
            "loop_over_network_fps": round(loop_fps / net_fps, 4) if net_fps else 0.0}


def gvsoc_outputs(c_dir, graph, frames: list[np.ndarray], work_dir,
                  estimated_cycles: dict[str, int] | None = None) -> dict:
    """Run the application on GVSoC: its outputs per frame (arrays by graph output name) and
    its measured cycles (per frame and, for the last frame, per layer with bytes moved)."""
    res = run_gvsoc(c_dir, frames, work_dir)
    if len(res["frames"]) != len(frames):
        raise DDNDError(f"GVSoC printed {len(res['frames'])} of {len(frames)} frames (log in {work_dir})")
    outputs = [outputs_by_name(graph, got) for got in res["frames"]]
    last = res["frames"][-1]
    hz = last["cluster_hz"]
    layers = [{"name": graph.nodes[r["layer"]].name, "cycles": r["cycles"],
               "estimated_cycles": (estimated_cycles or {}).get(graph.nodes[r["layer"]].name),
               "l3_to_l2": r["l3_to_l2"], "l2_to_l1": r["l2_to_l1"], "l1_to_l2": r["l1_to_l2"]}
              for r in last["layers"]]
    cycles = int(np.mean([f["cycles"] for f in res["frames"]]))
    return {"frames": len(frames), "cycles_per_frame": cycles, "cluster_hz": hz,
            "fps": round(hz / cycles, 4) if cycles else 0.0, **loop_figures(res, cycles, hz),
            "layers": layers, "outputs": outputs, "where": "GVSoC (cycle-approximate)"}


def fnv1a(data: bytes) -> int:
    """FNV-1a (32 bits) of data: the checksum the board trace prints of each captured frame."""
    h = 0x811C9DC5
    for b in data:
        h = ((h ^ b) * 0x01000193) & 0xFFFFFFFF
    return h


def board_outputs(c_dir, graph, cams: list[np.ndarray], work_dir, board: str = "ai_deck",
                  timeout: float = 1800.0) -> dict:
    """The board flow on GVSoC over camera frames (324x244 uint8 each): the board image built for
    board, booted with its weight image in the readfs partition, the frames fed to the camera
    model in order. Each captured frame is found among cams by its checksum (the camera model
    streams on between captures, so a capture may get a later image of the stream), cropped and resized the GAP8's way
    (camera_preprocess, or bayer_preprocess / bayer_rgb_preprocess for a folder emitted with --camera
    bayer for a grey / an RGB model) and run through the oracle; every graph output is compared. The loop's
    phases (capture, preprocess, network, control, send) give the loop's figures beside the
    network's. DDNDError when the boot is refused or a frame is missing."""
    height, width = graph.tensors[graph.inputs[0]].shape[2:]
    preprocess = PREPROCESS[emitted_camera(c_dir)]
    cams = [np.ascontiguousarray(c, np.uint8) for c in cams]
    app = BoardApp(c_dir, work_dir, board=board, n_frames=len(cams), timeout=timeout)
    rc, res, log = app.run(cams, tag="frames")
    if rc != 0 or res["fault"] is not None or len(res["frames"]) != len(cams):
        tail = [ln for ln in log.splitlines() if ln.startswith("ddnd")][-1:]
        raise DDNDError(f"the board flow on {board} failed on GVSoC (exit {rc}, {len(res['frames'])} of "
                        f"{len(cams)} frames{': ' + tail[0] if tail else ''}; log {app.work / 'frames' / 'gvsoc.log'})")
    by_sum = {fnv1a(c.tobytes()): k for k, c in enumerate(cams)}
    mismatched, by_output, captured = 0, {name: 0 for name in graph.outputs}, []
    for k, got in enumerate(res["frames"]):
        src = by_sum.get(got.get("camera_fnv1a"))
        if src is None:
            raise DDNDError(f"the board flow on {board}: frame {k} captured an image that was not fed to the camera")
        captured.append(src)
        env = run_oracle(graph, preprocess(cams[src], height, width))
        outs = outputs_by_name(graph, got)
        for name in graph.outputs:
            bad = int(np.count_nonzero(outs[name] != env[name]))
            by_output[name] += bad
            mismatched += bad
    cycles = int(np.mean([f["cycles"] for f in res["frames"]]))
    hz = res["frames"][-1]["cluster_hz"]
    sent = [f["setpoint"] for f in res["frames"]]
    return {"board": board, "frames": len(cams), "bit_exact": mismatched == 0, "mismatched_elements": mismatched,
            "mismatched_by_output": by_output, "captured": captured,
            "setpoints_on_uart": sum(1 for u in res["uart"] if u["bytes"] in sent),
            "cycles_per_frame": cycles, "cluster_hz": hz, "fps": round(hz / cycles, 4) if cycles else 0.0,
            **loop_figures(res, cycles, hz), "where": f"GVSoC board flow on {board} (cycle-approximate)"}


def with_board_loop(entry: dict, board_entry: dict | None) -> dict:
    """c_gvsoc's row: the network figures of the files flow, the loop's figures from the board
    flow where it ran (else from the files flow, whose capture is a hostfs read and which has no
    preprocessing), labelled by loop_flow; the board flow's own result under "board"."""
    entry = dict(entry)
    if board_entry is None:
        if "loop_fps" in entry:
            entry["loop_flow"] = "files (capture: a hostfs read; no preprocessing)"
        return entry
    for k in [k for k in entry if k.startswith("loop_")] + ["fc_hz"]:
        entry.pop(k, None)
    entry.update({k: v for k, v in board_entry.items() if k.startswith("loop_") or k == "fc_hz"})
    entry["loop_flow"] = f"board on {board_entry['board']} (camera model, crop/resize on the GAP8, setpoint on the UART)"
    entry["board"] = {k: v for k, v in board_entry.items() if not k.startswith("loop_") and k != "fc_hz"}
    return entry


def compare_gvsoc_with_oracle(c_dir, graph, frames: list[np.ndarray], work_dir,
                              estimated_cycles: dict[str, int] | None = None) -> dict:
    """The application's outputs on GVSoC against the oracle, with its measured cycles."""
    entry = gvsoc_outputs(c_dir, graph, frames, work_dir, estimated_cycles)
    mismatched = 0
    for f, outs in zip(frames, entry["outputs"]):
        env = run_oracle(graph, f)
        mismatched += sum(int(np.count_nonzero(outs[n] != env[n])) for n in graph.outputs)
    return {"bit_exact": mismatched == 0, "mismatched_elements": mismatched, **entry}
