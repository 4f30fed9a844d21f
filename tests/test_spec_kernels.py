"""The op registry (intops/registry.py) and the C kernels tested from it.

Every integer op has a spec; every spec's C entry points are the prototypes of ddnd_kernels.h and
ddnd_kernels_fast.h; its lowering handlers exist; its throughput key is the target's. Then one C
driver per rounding is generated from the specs alone: for every generated case (shapes, types,
zero points, parameters of that op) the spec chooses the kernel and its values, the driver calls
it both positionally (emit/calls.py) and through the tiled program's ABI (a ``static const``
args struct and the generated wrapper, emit/abi.py, on a tile of the case's buffers), as 1, 3
and 8 sequential cores, and compares every output with the numpy kernel's (the oracle's call).
Built for the host (SSE2 dot products), under ASan/UBSan, with the portable loops, and for rv32
under qemu. Every entry point the tiled program calls through the ABI is exercised.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from ddnd_deploy.emit import build
from ddnd_deploy.emit.abi import args_initializer, kernel_args_header, tiled_kernels
from ddnd_deploy.emit.calls import node_call, placed, spec_call
from ddnd_deploy.emit.carray import c_array
from ddnd_deploy.intops import intgraph
from ddnd_deploy.intops.intgraph import DTYPES
from ddnd_deploy.intops.oracle import node_output
from ddnd_deploy.intops.registry import SPECS, c_kernels, spec_of
from ddnd_deploy.intops.spec import CKernel
from ddnd_deploy.ir.lowerable import RULES
from ddnd_deploy.quant.lower_ops import Builder
from ddnd_deploy.targets.profile import load_target

pytestmark = pytest.mark.slow  # builds the spec kernels' drivers for the host, ASan, the portable loops and rv32

ROUNDINGS = ("gap8", "ort")
SPLITS = (1, 3, 8)
# entry points with a hand-written test only (tests/test_ckernels.py): the tiled upsample's row
# bands and the slices of k of a product of two activations (the tiled program calls them itself)
BY_HAND = {"ddnd_upsample2x_rows", "ddnd_upsample2x_table_rows", "ddnd_upsample2x_gap8_rows",
           "ddnd_upsample_bilinear_rows", "ddnd_upsample_bilinear_table_rows", "ddnd_upsample_bilinear_gap8_rows",
           "ddnd_matmul_act_acc"}


def _header_prototypes() -> dict[str, CKernel]:
    text = ""
    for name in ("ddnd_kernels.h", "ddnd_kernels_fast.h"):
        text += (build.TEMPLATES / "kernels" / name).read_text()
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    protos = {}
    for m in re.finditer(r"(?:DDND_KERNEL\s+)?void\s+(ddnd_\w+)\s*\(([^)]*)\)\s*[;{]", text):
        if not m.group(1).endswith("_body"):
            k = CKernel.of(f"{m.group(1)}({m.group(2)})")
            protos[k.name] = k
    return protos


def test_every_op_has_one_spec():
    # the registry is the one list of ops; the integer graph's op table documents each of them
    table = {m for m in re.findall(r"^([a-z0-9_]+)\s{2,}", intgraph.__doc__, re.M)}
    assert set(SPECS) <= table, set(SPECS) - table
    assert all(spec.op == op for op, spec in SPECS.items())


def test_spec_kernels_are_the_c_prototypes():
    """Name, order and C type of every field equal the kernel headers' (so the generated calls,
    structs and wrappers match the C), and every kernel in the headers belongs to a spec."""
    protos = _header_prototypes()
    mine = {k.name: k for k in c_kernels()}
    for name, k in mine.items():
        assert name in protos, name
        assert [(f.name, f.ctype) for f in k.fields] == [(f.name, f.ctype) for f in protos[name].fields], name
    # the fast kernels' helpers (work shares, im2col, the 3x3 one-channel dot, the x86 depthwise
    # row, the activation product's row path, 4x1 dot, column gather and body), not entry points
    helpers = {"ddnd_im2col", "ddnd_im2col3_pair", "ddnd_zero_tail", "ddnd_dot3x3_pair", "ddnd_dw3_row8",
               "ddnd_share", "ddnd_share_rows",
               "ddnd_matmul_act_rows", "ddnd_act_dot4x1", "ddnd_act_gather",
               "ddnd_act_body"}
    assert set(protos) - set(mine) <= helpers, set(protos) - set(mine)


def test_lowering_handlers_and_throughput_keys_exist():
    profile = load_target("gap8")
    for op, spec in SPECS.items():
        assert spec.lowered_by, op
        for h in spec.lowered_by:
            assert callable(getattr(Builder, h, None)), (op, h)
        table, key = spec.throughput
        assert table in ("mac_per_cycle", "elements_per_cycle"), op
        if table == "mac_per_cycle":
            assert key in profile.mac_per_cycle, op
        else:
            assert profile.elems_per_cycle(key) > 0, op


class DriverConsts:
    """The emitter's constants interface for one case: static arrays in the driver."""

    def __init__(self, prefix: str, decls: list):
        self.prefix, self.decls, self.scratch, self.names = prefix, decls, 0, {}
        self.plain_rows = False

    def add(self, node, key, arr, dtype, note=""):
        arr = np.ascontiguousarray(np.asarray(arr).astype(dtype))
        name = self.names.get(key)
        if name is None:
            name = self.names[key] = f"{self.prefix}_{key}"
            self.decls.append(c_array(name, arr, dtype))
        return name

    def need_scratch(self, nbytes):
        self.scratch = max(self.scratch, int(nbytes))

    def align_channels(self, n):
        pass

    def add_pointers(self, node, pointers):
        name = f"{self.prefix}_xs"
        if name not in self.names.values():
            self.names["_xs"] = name
            self.decls.append(f"static const void *const {name}[{len(pointers)}] = {{{', '.join(pointers)}}};\n")
        return name


def _cases(rounding):
    rng = np.random.default_rng(2024 if rounding == "gap8" else 2025)
    out = []
    for op in SPECS:
        spec = spec_of(op, rounding=rounding)
        assert spec.rounding == rounding, op
        cases = spec.cases(rng)
        assert all(c.graph.rounding == rounding for c in cases), op
        assert cases, (op, rounding)
        out += cases
    return out


def build_driver(rounding: str) -> tuple[str, set[str]]:
    """(driver source, the entry points its cases call)."""
    decls, calls, used = [], [], set()
    for ci, case in enumerate(_cases(rounding)):
        node, graph = case.node, case.graph
        tag = f"c{ci:03d}"
        want = np.asarray(node_output(node, graph, case.inputs))
        ydt = graph.tensors[node.outputs[0]].dtype
        ptrs = {}
        for name in node.inputs:
            ptrs[name] = f"{tag}_{name}"
            decls.append(c_array(ptrs[name], case.inputs[name], graph.tensors[name].dtype))
        got = ptrs[node.outputs[0]] = f"{tag}_got"
        decls.append(c_array(f"{tag}_want", want.astype(DTYPES[ydt]), ydt))
        decls.append(c_array(got, np.zeros(want.size), ydt, "static"))
        consts = DriverConsts(tag, decls)
        stmt = node_call(node, graph, lambda n: ptrs[n], consts)
        kernel = spec_call(node, graph, consts).kernel
        used.add(kernel.name)
        if consts.scratch:
            decls.append(c_array(f"{tag}_scratch", np.zeros(8 * consts.scratch), "int8", "static"))
            stmt = stmt.replace("ddnd_scratch[core]", f"({tag}_scratch + core * {consts.scratch})")
        else:                   # a kernel that needs no scratch for this case is given none
            stmt = stmt.replace("ddnd_scratch[core]", "NULL")
        label = f"{case.name}/{rounding}"
        splits = SPLITS if kernel.split else (1,)
        for n in splits:
            body = stmt.replace("n_cores)", f"{n})") if kernel.split else stmt
            calls.append(f"    memset({got}, 0x5a, sizeof {got});\n"
                         f"    for (core = 0; core < {n}; ++core) {{\n        {body}\n    }}\n"
                         f"    errors += check(\"{label} cores{n}\", {got}, {tag}_want, sizeof {tag}_want);\n")
        if kernel.split:        # the ABI: the spec's values in an args struct, the tile's pointers
            call = spec_call(node, graph, consts)
            decls.append(args_initializer(f"{tag}_args", call, placed(call, node, consts), consts.scratch))
            tile = [f"    memset(&t, 0, sizeof t);\n    t.out = {got};\n"
                    f"    t.scratch = {f'(uint8_t *){tag}_scratch' if consts.scratch else 'NULL'};\n"]
            tile += [f"    t.in[{i}] = (void *){ptrs[name]};\n" for i, name in enumerate(node.inputs)]
            for n in (1, 8):
                calls.append("".join(tile) + f"    memset({got}, 0x5a, sizeof {got});\n"
                             f"    for (core = 0; core < {n}; ++core) {{\n"
                             f"        {kernel.name}_run(&{tag}_args, &t, core, {n});\n    }}\n"
                             f"    errors += check(\"{label} abi cores{n}\", {got}, {tag}_want, sizeof {tag}_want);\n")
    src = ("#include <stdint.h>\n#include <stdio.h>\n#include <string.h>\n"
           "#include \"ddnd_kernel_args.h\"\n#include \"ddnd_port.h\"\n\n" + "".join(decls)
           + "\nstatic int check(const char *name, const void *got, const void *want, size_t n)\n{\n"
           "    char line[160];\n    if (memcmp(got, want, n) == 0) {\n        return 0;\n    }\n"
           "    snprintf(line, sizeof line, \"mismatch %s\\n\", name);\n"
           "    ddnd_port_print(line);\n    return 1;\n}\n\n"
           "int main(void)\n{\n    int errors = 0;\n    int32_t core;\n    ddnd_tile_t t;\n" + "".join(calls)
           + "    ddnd_port_print(errors ? \"FAIL\\n\" : \"OK\\n\");\n    return errors;\n}\n")
    return src, used


def test_generated_cases_call_every_abi_kernel():
    used = set()
    for r in ROUNDINGS:
        used |= build_driver(r)[1]
    ck = {k.name for k in c_kernels()}
    assert ck - used <= BY_HAND, sorted(ck - used - BY_HAND)
    assert {k.name for k in tiled_kernels()} - BY_HAND <= used


@pytest.fixture(scope="module", params=ROUNDINGS)
def spec_dir(request, tmp_path_factory):
    d = build.stage_sources(tmp_path_factory.mktemp(f"spec_kernels_{request.param}"), ["common", "kernels"])
    (d / "ddnd_kernel_args.h").write_text(kernel_args_header())
    (d / "ddnd_spec_kernels.c").write_text(build_driver(request.param)[0])
    return d, [f"DDND_ROUNDING_ORT={int(request.param == 'ort')}"]


SOURCES = ["ddnd_kernels.c", "ddnd_kernels_f32.c", "ddnd_spec_kernels.c"]


@pytest.mark.parametrize("target", ["host", "asan", "plain", "rv32"])
def test_c_kernels_equal_the_numpy_kernels_on_the_spec_cases(spec_dir, target):
    d, defines = spec_dir
    if target == "rv32":
        if build.rv32_missing():
            pytest.skip(f"rv32 toolchain missing: {build.rv32_missing()}")
        exe = build.build_rv32(d, d / "s_rv32", SOURCES + ["ddnd_port_rv32.c"], defines=defines)
    else:
        exe = build.build_host(d, d / f"s_{target}", SOURCES + ["ddnd_port_host.c"], sanitize=target == "asan",
                               defines=defines + (["DDND_NO_SIMD"] if target == "plain" else []))
    res = build.run(exe, rv32=target == "rv32")
    assert res.returncode == 0 and res.stdout.strip().endswith("OK"), res.stdout[-3000:] + res.stderr[-2000:]


def test_generated_driver_detects_a_wrong_kernel(spec_dir):
    """The comparison is real: the generic convolution's bias off by 4096 fails its cases."""
    d, defines = spec_dir
    broken = d / "broken"
    broken.mkdir(exist_ok=True)
    for f in d.glob("*.[ch]"):
        (broken / f.name).write_text(f.read_text())
    src = (d / "ddnd_kernels.c").read_text()
    assert "int64_t acc = bias[co];" in src
    (broken / "ddnd_kernels.c").write_text(src.replace("int64_t acc = bias[co];", "int64_t acc = bias[co] + 4096;"))
    exe = build.build_host(broken, broken / "s_broken", SOURCES + ["ddnd_port_host.c"], defines=defines)
    res = build.run(exe)
    assert res.returncode > 0 and "mismatch conv2d_uint8_int8" in res.stdout


def test_the_lowering_check_is_the_specs_rules():
    """ir/lowerable.py applies exactly the rules the op specs own (one check, no second copy in
    the lowering's handlers)."""
    owned = {onnx: rule for spec in SPECS.values() for onnx, rule in spec.onnx_rules.items()}
    assert RULES == owned and {"Resize", "Pad", "AveragePool", "Softmax", "Gather"} <= set(RULES)
    lowering = "".join((build.TEMPLATES.parents[1] / "quant" / f).read_text() for f in ("lower_ops.py", "lower_other.py"))
    for phrase in ("only bilinear x2", "only reflect padding", "ceil_mode=0", "only the last axis", "auto_pad is not",
                   "indices must be constant", "transA=0"):
        assert phrase not in lowering, phrase


def test_each_rounding_is_chosen_once_at_lookup():
    """Every op has a spec per rounding (registry.FORMS); its body never asks which rounding it
    runs in (no ``graph.rounding`` nor ``rounding ==`` in the op specs), and in C only
    ddnd_arith.h (the requantization) and ddnd_kernels_f32.c (the ort-only float32 LayerNorm)
    read DDND_ROUNDING_ORT, which ddnd_rounding.h fixes."""
    import re
    from pathlib import Path

    from ddnd_deploy.intops.registry import FORMS

    for rounding, specs in FORMS.items():
        assert set(specs) == set(SPECS)
        assert all(s.rounding == rounding and s.op == op for op, s in specs.items()), rounding
    own = {op for op, s in FORMS["ort"].items() if type(s).__dict__.get("run") or type(s).__dict__.get("c_call")}
    assert own == {"add", "upsample2x", "upsample_bilinear", "layernorm"}, own      # softmax, l2norm: another numpy kernel
    assert FORMS["ort"]["softmax"].kernel_fn is not FORMS["gap8"]["softmax"].kernel_fn
    root = Path(__file__).resolve().parents[1] / "ddnd_deploy"
    for path in sorted((root / "intops" / "ops").glob("*.py")):
        text = path.read_text()
        assert not re.search(r"graph\.rounding|\brounding\s*[!=]=", text), path.name
    readers = set()
    for path in sorted((root / "emit" / "templates").rglob("*")):
        if path.is_file() and path.suffix in (".c", ".h", ".tmpl"):
            code = re.sub(r"/\*.*?\*/", "", path.read_text(), flags=re.S)
            if re.search(r"#\s*(el)?if\b.*DDND_ROUNDING_ORT", code):
                readers.add(path.name)
    assert readers == {"ddnd_arith.h", "ddnd_kernels_f32.c"}, readers
