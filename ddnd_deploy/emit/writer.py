"""Write the C of one network: weights header, ddnd_network.{c,h}, control parameters, and the
GAP8 application with its host harness (``ddnd-deploy emit``).

Output folder (``-o build/gap8``): every source of the application flat in the folder
(kernels, network, weights, control, app, port layers, GAP SDK ``Makefile`` and ``main.c``)
and ``host/`` with the host harness (``Makefile``, ``host_main.c``) building the same sources
with ``ddnd_port_host.c``; ``crazyflie/`` holds the Crazyflie (STM32) app that flies the
setpoints (emit/crazyflie.py). Emitting twice gives byte-identical files: everything is derived
from the IntGraph in its order, and numbers are printed as integers.
"""

from __future__ import annotations

import dataclasses
import re
import shutil
import string
from dataclasses import replace
from pathlib import Path

import numpy as np

from ddnd_deploy.control.arbitration import ControlConfig
from ddnd_deploy.control.fixedpoint import control_params
from ddnd_deploy.emit.abi import kernel_args_header
from ddnd_deploy.emit.carray import CTYPES, DTYPE_CODES, c_array
from ddnd_deploy.emit.crazyflie import write_crazyflie_app
from ddnd_deploy.emit.cnames import c_comment, c_string
from ddnd_deploy.emit.flash_image import id_header, model_id, pack
from ddnd_deploy.emit.link import link_gap8, sdk_missing
from ddnd_deploy.emit.tiled import layer_source
from ddnd_deploy.errors import DDNDError, DoesNotFit
from ddnd_deploy.fileio import atomic_dir, check_replaceable, resolve_output_dir
from ddnd_deploy.plan.memory import RELOAD
from ddnd_deploy.plan.program import CAMERA_BYTES, Program, build_program, check_fits, l2_use
from ddnd_deploy.targets.profile import load_target

TEMPLATES = Path(__file__).resolve().parent / "templates"
STATIC_SOURCES = {  # template folder -> files copied as they are
    "common": ["ddnd_arith.h", "ddnd_port.h", "ddnd_port_host.c", "ddnd_port_files.c",
               "ddnd_port_rv32.c", "ddnd_pgm.h", "ddnd_pgm.c", "ddnd_tiles.h", "ddnd_tiles.c",
               "ddnd_port_mem.c"],
    "kernels": ["ddnd_kernels.h", "ddnd_kernels.c", "ddnd_kernels_f32.c", "ddnd_dot.h",
                "ddnd_kernels_fast.h"],
    "control": ["ddnd_control.h", "ddnd_control.c"],
    "app": ["ddnd_app.h", "ddnd_app.c"],
    "gap8": ["main.c", "ddnd_port_gap8.c", "ddnd_image.h", "ddnd_image.c", "Makefile"],
    "link": ["ddnd_link.h", "ddnd_link.c"],
}
HOST_SOURCES = ["Makefile", "host_main.c"]
MARKER = ".ddnd-emit"  # written into every emitted folder; only such a folder is replaced


def fill(template: str, **fields) -> str:
    """A template file of templates/ with its ${named} fields filled (all must be given)."""
    text = (TEMPLATES / template).read_text()
    try:
        return string.Template(text).substitute({k: str(v) for k, v in fields.items()})
    except KeyError as exc:
        raise DDNDError(f"template {template} needs field {exc}") from None


class Constants(dict):
    """The arrays of the weights header, {C symbol: (array, dtype)}: a symbol names one content.

    Adding a symbol again with the same dtype, shape and values returns it; with other contents
    it is refused, so that no layer silently reads another one's array (``extra[name] = ...`` of
    the tile constants goes through the same check).
    """

    def add(self, name: str, arr, dtype: str) -> str:
        arr = np.ascontiguousarray(arr)
        old = self.get(name)
        if old is None:
            super().__setitem__(name, (arr, dtype))
        elif old[1] != dtype or old[0].shape != arr.shape or not np.array_equal(old[0], arr):
            raise DDNDError(f"weights header: constant {name!r} is given two different contents "
                            f"({old[1]} {old[0].shape} and {dtype} {arr.shape}); each C symbol must name one array")
        return name

    def __setitem__(self, name: str, value) -> None:
        self.add(name, *value)


def network_sources(graph, plan_strategy: str = "greedy", placement: dict[str, str] | None = None,
                    output: str | None = None, model_name: str = "ddnd", profile=None,
                    program: Program | None = None) -> dict[str, str]:
    """{file name: text} of ddnd_network.h, ddnd_network.c, ddnd_weights.h, ddnd_l3_image.c and
    ddnd_rounding.h (the graph's rounding as the DDND_ROUNDING_ORT macro) and ddnd_kernel_args.h
    (the kernel ABI, emit/abi.py)."""
    prog = program or build_program(graph, profile, plan_strategy, placement)
    plan = prog.plan
    out_name = output or graph.outputs[0]
    if out_name not in graph.outputs:
        raise DDNDError(f"output {out_name!r} is not a graph output; choose one of {graph.outputs}")
    out = graph.tensors[out_name]
    out_hw = tuple((1, 1, *out.shape)[-2:])     # a vector or scalar output (a steering value): 1 row
    inp = graph.tensors[graph.inputs[0]]
    extra = Constants()
    sources, table, arrays, n_tiles = [], [], [], 0
    for tl in prog.layers:
        if tl.tiles.alias:
            table.append(f"    NULL, /* {tl.tiles.index:03d} {tl.node.op}: written in place, no work */")
            continue
        sources.append(layer_source(tl, graph, prog.layer_offsets(tl.tiles.index), extra, prog.resident))
        table.append(f"    &L{tl.tiles.index:03d},")
        n_tiles += tl.tiles.n_tiles
        for p in tl.params:
            if p.where == "L2":
                extra.add(p.name, p.array, p.ctype)     # a parameter's symbol is taken, too
                o = graph.tensors[tl.node.outputs[0]]
                arrays.append(f"/* {tl.tiles.index:03d} {tl.node.op} {c_comment(tl.node.name, 60)}: {p.key}, "
                              f"{p.ctype} {tuple(p.array.shape)}; output scale {o.scale!r}, zero point "
                              f"{o.zero_point} */\n" + c_array(p.name, p.array, p.ctype,
                                                                                   attributes="DDND_L2"))
    params_l2 = {p.name for tl in prog.layers for p in tl.params if p.where == "L2"}
    for name in sorted(set(extra) - params_l2):
        arr, dtype = extra[name]
        arrays.append(c_array(name, arr, dtype, attributes="DDND_L2"))
    resident = prog.resident or {}
    comments = [f"/* {'L3 ' if n in resident else '@'}{resident.get(n, plan.offsets.get(n, 0)):>8d} {t.dtype:>5s} "
                f"{str(tuple(t.shape)):<18s} {c_comment(n, 60)} */" for n, t in sorted(graph.tensors.items())]
    fields = dict(
        model=c_comment(model_name, 60), in_h=inp.shape[-2], in_w=inp.shape[-1], in_c=inp.shape[1],
        in_what="grey frame" if inp.shape[1] == 1 else
        "RGB frame (3 planes: R, G, B)" if inp.shape[1] == 3 else f"frame of {inp.shape[1]} planes",
        out_name=c_comment(out_name, 60),
        out_h=out_hw[0], out_w=out_hw[1], out_ctype=CTYPES[out.dtype],
        out_dtype_code=DTYPE_CODES[out.dtype], out_scale=repr(out.scale), out_zp=out.zero_point,
        arena_bytes=prog.arena_bytes, plan_strategy=plan.strategy, alignment=plan.alignment,
        n_tensors=len(graph.tensors), n_outputs=len(graph.outputs), n_nodes=len(graph.nodes),
        macs=graph.macs, param_bytes=graph.param_bytes,
        tensor_comments="\n".join(comments) + "\n", layer_sources="\n".join(sources),
        layer_table="\n".join(table), n_tiles=n_tiles, l1_bytes=prog.l1_bytes,
        l3_bytes=prog.l3_bytes, staging_bytes=prog.staging_bytes, bounce_bytes=prog.bounce_bytes,
        camera_offset=prog.camera_offset, camera_free_layer=prog.camera_free_step,
        n_moves=2 * len(prog.spills),
        moves="\n".join(f"    {{{s.producer}, 1, {plan.offsets[s.tensor]}u, {s.l3_addr}u, {s.nbytes}u}}, "
                         f"/* {c_comment(s.tensor, 50)} to L3 */\n"
                         f"    {{{s.reload}, 0, {plan.offsets[s.tensor + RELOAD]}u, {s.l3_addr}u, {s.nbytes}u}}, "
                         f"/* and back */" for s in prog.spills) or "    {0, 0, 0u, 0u, 0u},",
        l3_act_bytes=prog.l3_act_bytes,
        n_l3_reads=len(prog.l3_reads), l3_reads="\n".join(f"    {{{a}u, {n}u, {o}u}}," for a, n, o in prog.l3_reads)
        or "    {0u, 0u, 0u},",
        camera_bytes=CAMERA_BYTES,
        in_offset=plan.offsets[graph.inputs[0]], in_bytes=inp.nbytes,
        out_offset=plan.offsets[out_name], out_bytes=out.nbytes,
        output_names=", ".join(c_string(o) for o in graph.outputs),
        output_offsets=", ".join(str(plan.offsets[o]) for o in graph.outputs),
        output_sizes=", ".join(str(graph.tensors[o].nbytes) for o in graph.outputs))
    image = prog.l3_image or bytes(8)
    ort = int(graph.rounding == "ort")
    rounding_h = (
        f"/* ddnd_rounding.h: the rounding the {c_comment(model_name, 60)} network was lowered with "
        "(generated by ddnd-deploy emit).\n *\n"
        " * gap8: 32-bit requantization (one mulh and one rounding shift per element, ddnd_arith.h);\n"
        " * ort: ONNX Runtime's float32 rounding emulated in int64, bit-exact with ORT's integer\n"
        " * kernels. ddnd_arith.h and ddnd_network.h include this file (it replaces the\n"
        " * template's default); a build that defines DDND_ROUNDING_ORT to the other mode is\n"
        " * refused. */\n"
        "#ifndef DDND_ROUNDING_H\n#define DDND_ROUNDING_H\n\n"
        f"#define DDND_ROUNDING_NAME \"{graph.rounding}\"\n"
        f"#if defined(DDND_ROUNDING_ORT) && DDND_ROUNDING_ORT != {ort}\n"
        f"#error \"this network was lowered with the {graph.rounding} rounding: build it with "
        f"DDND_ROUNDING_ORT {ort}\"\n#endif\n"
        f"#ifndef DDND_ROUNDING_ORT\n#define DDND_ROUNDING_ORT {ort}\n#endif\n\n"
        "#endif /* DDND_ROUNDING_H */\n")
    l3_c = ("/* ddnd_l3_image.c: the L3 image (ddnd_l3.bin) for host and qemu builds (generated);\n"
            " * the GAP8 application loads ddnd_l3.bin into HyperRAM instead. */\n#include <stdint.h>\n\n"
            f"const uint32_t ddnd_l3_image_bytes = {prog.l3_bytes}u;\n"
            "/* the activations the plan spills to L3, after the image */\n"
            f"uint8_t ddnd_l3_act[{max(prog.l3_act_bytes, 8)}];\n"
            f"const uint32_t ddnd_l3_act_bytes = {prog.l3_act_bytes}u;\n\n"
            + c_array("ddnd_l3_image", np.frombuffer(image, dtype=np.uint8), "uint8", qualifiers="const"))
    return {
        "ddnd_network.h": fill("network/ddnd_network.h.tmpl", **fields),
        "ddnd_network.c": fill("network/ddnd_network.c.tmpl", **fields),
        "ddnd_weights.h": fill("network/ddnd_weights.h.tmpl", model=c_comment(model_name, 60),
                               arrays="\n".join(arrays)),
        "ddnd_l3_image.c": l3_c,
        "ddnd_rounding.h": rounding_h,
        "ddnd_kernel_args.h": kernel_args_header(),
    }


def control_source(graph, cfg: ControlConfig, output: str | None = None) -> str:
    """ddnd_control_params.h for the network's disparity output."""
    out_name = output or graph.outputs[0]
    t = graph.tensors[out_name]
    h, w = t.shape[-2:] if len(t.shape) >= 3 else (1, 1)
    if len(t.shape) < 3:     # not a map (a steering value, class scores): the control reads its first value
        cfg = replace(cfg, window=1)
    p = control_params(cfg, h, w, t.dtype, t.scale, t.zero_point)
    fields = {k: v for k, v in p.items() if k != "psi_q16"}
    fields.update(psi_q16=", ".join(str(v) for v in p["psi_q16"]), out_name=c_comment(out_name),
                  hfov_deg=cfg.hfov_deg, c_avoid=cfg.c_avoid, lambda_avoid=cfg.lambda_avoid,
                  phi=cfg.phi)
    return fill("control/ddnd_control_params.h.tmpl", **fields)


CAMERAS = ("grey", "bayer")  # the HM01B0's output the GAP8 application preprocesses (camera_header)


def check_camera(camera: str, channels: int) -> None:
    """One line unless the GAP8 application's camera can feed a model of ``channels`` input
    channels: the grey sensor a grey model; the colour sensor (bayer) a grey or an RGB model."""
    if camera not in CAMERAS:
        raise DDNDError(f"unknown camera {camera!r}; one of {', '.join(CAMERAS)}")
    if channels not in (1, 3):
        raise DDNDError(f"the model takes {channels} input channels; the GAP8 application's camera gives "
                        "1 (grey) or 3 (RGB)")
    if channels == 3 and camera != "bayer":
        raise DDNDError("the model takes RGB input but --camera grey is the monochrome HM01B0; emit it with "
                        "--camera bayer (the colour HM01B0)")


def camera_header(camera: str, channels: int = 1) -> str:
    """ddnd_camera.h: which frame the GAP8 application's preprocessing takes (emit --camera) for a
    model of ``channels`` input channels (check_camera)."""
    check_camera(camera, channels)
    rgb = int(camera == "bayer" and channels == 3)
    return ("/* ddnd_camera.h: the camera frame the GAP8 application preprocesses (generated by ddnd-deploy emit\n"
            f" * --camera {camera}). DDND_CAMERA_BAYER 0: the monochrome HM01B0's grey frame, cropped and resized;\n"
            " * 1: the colour HM01B0's raw RGGB frame, each input pixel the mean of the 2x2 quad that holds\n"
            " * its source pixel (ddnd_bayer_resize_rows in ddnd_pgm.h). DDND_CAMERA_RGB 1 (an RGB model):\n"
            " * each quad one R, G, B pixel of the half-resolution frame, cropped and resized\n"
            " * (ddnd_bayer_rgb_rows). */\n"
            "#ifndef DDND_CAMERA_H\n#define DDND_CAMERA_H\n\n"
            f"#define DDND_CAMERA_BAYER {1 if camera == 'bayer' else 0}\n"
            f"#define DDND_CAMERA_RGB {rgb}\n\n#endif /* DDND_CAMERA_H */\n")


def emitted_camera(c_dir: str | Path) -> str:
    """The --camera an emitted folder was written for (its ddnd_camera.h)."""
    path = Path(c_dir) / "ddnd_camera.h"
    if not path.is_file():
        raise DDNDError(f"{c_dir} has no ddnd_camera.h: emit it again with this ddnd-deploy")
    text = path.read_text()
    return ("rgb" if "#define DDND_CAMERA_RGB 1" in text else "bayer") if "#define DDND_CAMERA_BAYER 1" in text \
        else "grey"


LINK_TRIES = 5          # plans made for a linked image whose L2 the estimate undercounts


def emit(graph, out_dir: str | Path, target: str = "gap8", cfg: ControlConfig = ControlConfig(),
         plan_strategy: str = "greedy", placement: dict[str, str] | None = None,
         output: str | None = None, model_name: str = "ddnd", profile=None,
         link: dict | None = None, program: Program | None = None, camera: str = "grey") -> list[Path]:
    """Write the whole C application for ``graph`` into out_dir (atomically); the file list.

    ``program``: the plan to write (``plan.program.build_program`` of the graph on the profile;
    made here when not given). ``link``: a dict to fill with the L2 / L1 check of the
    application: the linked image's (emit.link, where the GAP SDK is set up: it is built in the
    folder before it replaces the old one, DoesNotFit when it does not fit) or else the plan's
    estimate, marked so. When the linked image overflows L2 by n bytes and the plan is made
    here, it is made again for an L2 n + 4 KiB smaller (more activations held in L3), up to
    ``LINK_TRIES`` plans; ``link["planned_l2_bytes"]`` says for which L2 the written one was made.
    ``camera``: the frame the GAP8 application preprocesses (``CAMERAS``; ddnd_camera.h)."""
    profile = profile or load_target("gap8")
    camera_text = camera_header(camera, graph.tensors[graph.inputs[0]].shape[1])  # refused before any planning
    plan_profile = profile
    for attempt in range(LINK_TRIES):
        prog = program or build_program(graph, plan_profile, plan_strategy, placement)
        try:
            files = _emit_program(graph, out_dir, target, cfg, plan_strategy, placement, output, model_name,
                                  profile, link, prog, camera_text)
        except DoesNotFit as exc:
            over = _l2_over(str(exc))
            if program is not None or link is None or over is None or attempt == LINK_TRIES - 1:
                raise
            plan_profile = dataclasses.replace(plan_profile, l2_size=plan_profile.l2_size - over - 4096)
            continue
        if link is not None and plan_profile is not profile:
            link["planned_l2_bytes"] = plan_profile.l2_size
        return files
    raise AssertionError("unreachable")


def _l2_over(message: str) -> int | None:
    """The bytes a linked image's L2 overflow names (emit.link, targets.elf), else None."""
    m = re.match(r"L2: the linked GAP8 image .*?([\d,]+) bytes", message)
    return int(m.group(1).replace(",", "")) if m else None


def _emit_program(graph, out_dir, target, cfg, plan_strategy, placement, output, model_name, profile, link,
                  prog, camera_text) -> list[Path]:
    if target != "gap8":
        raise DDNDError(f"unknown emit target {target!r}; the supported target is gap8")
    out_dir = resolve_output_dir(out_dir)
    check_replaceable(out_dir, MARKER)
    use = l2_use(prog, profile)
    check_fits(prog, profile, use.used)     # exits 3 when L2 or L3 cannot hold it
    generated = network_sources(graph, plan_strategy, placement, output, model_name, profile, prog)
    generated["ddnd_control_params.h"] = control_source(graph, cfg, output)
    mid = model_id(generated, prog.l3_image)
    generated["ddnd_model_id.h"] = id_header(mid, prog.l3_image)
    generated["ddnd_camera.h"] = camera_text    # the application's, not the model's: not in the id
    with atomic_dir(out_dir, MARKER) as tmp:
        for folder, files in STATIC_SOURCES.items():
            for f in files:
                shutil.copyfile(TEMPLATES / folder / f, tmp / f)
        (tmp / "host").mkdir()
        for f in HOST_SOURCES:
            shutil.copyfile(TEMPLATES / "host" / f, tmp / "host" / f)
        for name, text in generated.items():
            (tmp / name).write_text(text)
        (tmp / "ddnd_l3.bin").write_bytes(pack(prog.l3_image, mid))
        write_crazyflie_app(tmp / "crazyflie")      # the STM32 app (docs/crazyflie.md)
        if link is not None:
            reason = sdk_missing()
            if reason is None:
                link.update(link_gap8(tmp, profile, prog.l1_bytes))
            else:
                link.update({"kind": "estimate", "why": reason, "l2_used_bytes": use.used,
                             "l2_free_bytes": profile.l2_size - use.used, "l1_block_bytes": prog.l1_bytes})
    return sorted(p for p in out_dir.rglob("*") if p.is_file() and p.name != MARKER
                  and "BUILD" not in p.relative_to(out_dir).parts)
