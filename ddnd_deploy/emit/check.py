"""Build an emitted application for the host or rv32 and compare it with the oracle.

``run_emitted(out_dir, frames, target)`` compiles ``out_dir``'s sources with the host harness
(``host/host_main.c``) for ``target`` in {"host", "asan", "rv32"}, runs it on uint8 frames of
the model's input size, and returns every graph output per frame plus, for rv32, the section
sizes and the instructions per frame (a run on two frames minus a run on one, so start-up
and file I/O cancel). ``compare_with_oracle`` adds the bit-exact verdict; ``verify --c`` and
the tests call it.
"""

from __future__ import annotations

import re

import tempfile
from pathlib import Path

import numpy as np

from ddnd_deploy.data.frames import frame_planes
from ddnd_deploy.emit import build
from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops.intgraph import DTYPES
from ddnd_deploy.intops import oracle

# the network alone (kernels, layers, tile executor, host memory hierarchy, L3 image)
NETWORK_SOURCES = ["ddnd_kernels.c", "ddnd_kernels_f32.c", "ddnd_network.c", "ddnd_tiles.c", "ddnd_port_mem.c", "ddnd_l3_image.c"]
HARNESS_SOURCES = [*NETWORK_SOURCES, "ddnd_control.c", "ddnd_pgm.c",
                   "ddnd_app.c", "ddnd_port_files.c", "host/host_main.c"]


def write_pgm(path: Path, image: np.ndarray) -> None:
    """A binary P5 file of an H x W uint8 image; an H x W x C frame as its C planes stacked top to
    bottom (a W x (C * H) PGM: the host harness's frame of a C-channel model)."""
    planes = frame_planes(np.asarray(image, np.uint8))
    c, h, w = planes.shape
    path.write_bytes(f"P5\n{w} {c * h}\n255\n".encode() + planes.tobytes())


def build_emitted(out_dir: str | Path, target: str, exe_dir: str | Path | None = None) -> Path:
    """Compile the host harness of an emitted folder for "host", "asan" or "rv32"."""
    src = Path(out_dir)
    if not (src / "ddnd_network.c").is_file():
        raise DDNDError(f"{src} holds no emitted network (ddnd_network.c); run ddnd-deploy emit first")
    exe_dir = Path(exe_dir) if exe_dir else src / "host"
    if target == "rv32":
        return build.build_rv32(src, exe_dir / "host_main_rv32", HARNESS_SOURCES + ["ddnd_port_rv32.c"])
    if target not in ("host", "asan"):
        raise DDNDError(f"unknown C target {target!r}; use host, asan or rv32")
    return build.build_host(src, exe_dir / f"host_main_{target}", HARNESS_SOURCES + ["ddnd_port_host.c"],
                            sanitize=target == "asan")


def run_emitted(out_dir, graph, frames: list[np.ndarray], target: str = "host",
                count_instructions: bool = False) -> dict:
    """Outputs per frame ({name: array}) of the compiled harness, and rv32 figures when asked."""
    with tempfile.TemporaryDirectory(prefix="ddnd_c_") as tmp:
        tmp = Path(tmp)
        exe = build_emitted(out_dir, target, tmp)
        paths = []
        for i, f in enumerate(frames):
            paths.append(tmp / f"f{i}.pgm")
            write_pgm(paths[-1], f)
        res = build.run(exe, [tmp, *paths], rv32=target == "rv32")
        if res.returncode != 0:
            raise DDNDError(f"the {target} build of {out_dir} failed on the frames: "
                            + (res.stdout + res.stderr).strip().splitlines()[-1])
        outputs = []
        for k in range(len(frames)):
            outs = {}
            for i, name in enumerate(graph.outputs):
                t = graph.tensors[name]
                raw = np.fromfile(tmp / f"frame{k}_out{i}.raw", dtype=DTYPES[t.dtype])
                outs[name] = raw.reshape(t.shape)
            outputs.append(outs)
        result = {"outputs": outputs, "stdout": res.stdout}
        moved = re.findall(r"^dma_bytes \d+ (\d+) (\d+) (\d+)$", res.stdout, re.M)
        if moved:
            result["dma_bytes"] = dict(zip(("l3_to_l2", "l2_to_l1", "l1_to_l2"), map(int, moved[-1])))
        if target == "rv32":
            result.update(build.sizes(exe))
            if count_instructions:
                one = build.run(exe, [tmp, paths[0]], rv32=True, count_instructions=True)
                two = build.run(exe, [tmp, paths[0], paths[0]], rv32=True, count_instructions=True)
                result["instructions_per_frame"] = two.instructions - one.instructions
    return result


def compare_with_oracle(out_dir, graph, frames: list[np.ndarray], target: str = "host",
                        count_instructions: bool = False) -> dict:
    """Run the C on frames and compare every graph output with the oracle: the executor entry."""
    res = run_emitted(out_dir, graph, frames, target, count_instructions)
    mismatched = 0
    for f, outs in zip(frames, res["outputs"]):
        env = oracle.run_oracle(graph, f)
        mismatched += sum(int(np.count_nonzero(outs[o] != env[o])) for o in graph.outputs)
    entry = {"bit_exact": mismatched == 0, "mismatched_elements": mismatched, "frames": len(frames)}
    for key in ("instructions_per_frame", "text_bytes", "data_bytes", "bss_bytes"):
        if key in res:
            entry[key] = res[key]
    entry["outputs"] = res["outputs"]
    return entry
