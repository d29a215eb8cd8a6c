"""C export: the CasADi functions of a design as dependency-free C99 in ``generated/<name>/``.

:func:`generate` is a pure function from a design (and its :class:`~codegen.functions.Functions`) to
``{file name: text}``; the command line writes the folder atomically. Files, for ``<name>``:

==========================  ==================================================================
``<name>.h``, ``<name>.c``  the plain-double API of DESIGN.md (hand-written template, below)
``<name>_cg_<fn>.c/.h``     CasADi C of each function: ``controller``, ``pd_controller``,
                            ``ct_controller``, ``reference``, ``plant_step``; every internal
                            symbol carries the file's name (CasADi's ``CASADI_PREFIX``), every
                            exported one ``<name>_cg_<fn>``, so files never collide
``CMakeLists.txt``          a static library target ``<name>`` (option ``<NAME>_FLOAT``)
``<name>.mk``               a Makefile fragment: ``<NAME>_SRCS``, ``<NAME>_CFLAGS``, ...
==========================  ==================================================================

No heap, no mutable static data (reentrant: the wrappers keep their CasADi work arrays on the
caller's stack), C99, clean under ``gcc -std=c99 -O2 -Wall -Wextra -Werror``. ``casadi_real``
defaults to ``double``; ``-Dcasadi_real=float`` gives the float build (the wrapper API stays double
and converts). Regenerating from the same design gives byte-identical files.
"""
from __future__ import annotations

import re
import tempfile
from pathlib import Path

import casadi as ca

from modelgen.errors import CodegenError

from .functions import STATUS_NONFINITE, STATUS_OUTSIDE, Functions

#: (suffix of the generated CasADi function, Functions field)
GENERATED = (
    ("controller", "controller"),
    ("pd_controller", "pd"),
    ("ct_controller", "computed_torque"),
    ("reference", "reference"),
    ("plant_step", "plant_step"),
)

_CHAIN_UNITS = (("fv", "N m s/rad"), ("m", "kg"), ("L", "m"), ("r", "m"), ("I", "kg m^2"), ("g", "m/s^2"))


def _unit(name: str, chain: bool) -> str:
    if not chain:
        return "model units"
    for prefix, unit in _CHAIN_UNITS:
        if re.fullmatch(rf"{prefix}\d*", name):
            return unit
    return "model units"


def _renamed(f: ca.Function, name: str) -> ca.Function:
    """The same SX function under another C symbol name."""
    args = f.sx_in()
    return ca.Function(name, args, f.call(args), f.name_in(), f.name_out())


def _fix_warnings(src: str) -> str:
    """Make CasADi's C clean under -Wall -Wextra: mark the interface parameters it leaves unused.

    Only ``(void)`` casts are inserted after the opening brace of the functions that take them, so
    the generated arithmetic is untouched.
    """
    def body(match):
        params = re.findall(r"\b(iw|w|mem)\s*(?=,|$)", match.group(2))
        casts = "".join(f"  (void){p};\n" for p in ("iw", "w", "mem") if p in params)
        return match.group(1) + match.group(2) + ") {\n" + casts

    sig = re.compile(r"^((?:static |CASADI_SYMBOL_EXPORT )?\w[\w ]*\b\w+\()([^)]*)\) \{\n", re.M)
    return sig.sub(body, src)


def _casadi_c(f: ca.Function, cname: str) -> tuple[str, str]:
    """CasADi C source and header for one function, generated in a scratch folder."""
    g = _renamed(f, cname)
    opts = {"with_header": True, "verbose": False, "casadi_int": "int", "indent": 2}
    cg = ca.CodeGenerator(cname, opts)
    cg.add(g)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            cg.generate(tmp + "/")
        except RuntimeError as exc:
            raise CodegenError(f"CasADi code generation of {cname} failed: {exc}") from None
        c = Path(tmp, cname + ".c").read_text(encoding="utf-8")
        h = Path(tmp, cname + ".h").read_text(encoding="utf-8")
    return _fix_warnings(c), h


def work_sizes(fns: Functions, headers: dict[str, str]) -> dict:
    """Per generated function: CasADi's SZ_ARG, SZ_RES, SZ_IW, SZ_W (from its generated header) and
    the bytes of arrays the wrapper puts on its stack.

    ``bytes`` = pointer arrays (8 bytes each) + integer work (4) + real work (8) + the casadi_real
    copies of the arguments and results (8 each, double build), counting a size-0 array as 1. The
    CasADi function's own scalars (``a00, a01, ...``) are extra: registers or its stack frame,
    measured with ``gcc -fstack-usage`` by the tests and the benchmark.
    """
    out = {}
    for suffix, field_ in GENERATED:
        f = getattr(fns, field_)
        cname = f"{fns.name}_cg_{suffix}"
        sz = {}
        for key in ("ARG", "RES", "IW", "W"):
            m = re.search(rf"#define {cname}_SZ_{key} (\d+)", headers[cname + ".h"])
            if not m:
                raise CodegenError(f"CasADi header of {cname} has no SZ_{key}")
            sz[key] = int(m.group(1))
        io = sum(f.nnz_in(i) for i in range(f.n_in())) + sum(f.nnz_out(i) for i in range(f.n_out()))
        out[suffix] = {"sz_arg": sz["ARG"], "sz_res": sz["RES"], "sz_iw": sz["IW"], "sz_w": sz["W"],
                       "bytes": 8 * (max(sz["ARG"], 1) + max(sz["RES"], 1)) + 4 * max(sz["IW"], 1)
                       + 8 * max(sz["W"], 1) + 8 * io}
    return out


def _c_double(v: float) -> str:
    r = repr(float(v))
    return r if any(ch in r for ch in ".en") else r + ".0"


def _header(design: dict, fns: Functions, sizes: dict) -> str:
    name, n = fns.name, fns.n
    N = name.upper()
    nx, npar = 2 * n, len(fns.param_names)
    chain = str(design.get("model_file", "")).endswith(".toml")
    state = design["state"]
    dom = design.get("domain", {})
    enum_names = [f"{N}_P_{p.upper()}" for p in fns.param_names]
    if len(set(enum_names)) != len(enum_names) or not all(e.isidentifier() for e in enum_names):
        raise CodegenError(f"parameter names {fns.param_names} do not give distinct C identifiers")
    lines = [
        f"/* {name}.h: certified T-S descriptor H-infinity PDC controller, baselines, reference and",
        f" * plant for the model \"{name}\" ({design.get('model_file', '?')}, sha256 {design.get('model_sha256', '?')[:16]}...).",
        " * Generated by `python -m codegen` from design.json: do not edit; regenerate.",
        " *",
        " * Plain C99, no heap, no mutable static state: every function is reentrant (its work arrays",
        f" * are on the caller's stack, at most {N}_WORK_BYTES bytes plus CasADi's scalars). Link the",
        f" * {name}_cg_*.c files with {name}.c (CMakeLists.txt, {name}.mk) and -lm.",
        " *",
        f" * State x = [q; dq] ({nx} entries): q = joint angles in rad (from the downward vertical, joint",
        " * j relative to joint j-1), dq = joint speeds in rad/s. Torques u, w in N m.",
        " * Order of the state vector:",
    ]
    for j, s in enumerate(state):
        unit = "rad" if j < n else "rad/s"
        d = dom.get(s)
        rng = f", operating domain [{d[0]:.17g}, {d[1]:.17g}]" if d else ""
        lines.append(f" *   x[{j}] = {s} ({unit}{rng})")
    lines += [" */", f"#ifndef {N}_H", f"#define {N}_H", "", "#ifdef __cplusplus", 'extern "C" {', "#endif", "",
              f"#define {N}_N {n}    /* joints: sizes of u and w */",
              f"#define {N}_NX {nx}   /* states: sizes of x, xr, dxr, x_next */",
              f"#define {N}_NP {npar}  /* entries of the plant parameter vector p */", "",
              "/* Status bits returned by the controllers (0 = normal operation). */",
              f"#define {N}_STATUS_OUTSIDE {STATUS_OUTSIDE}    /* a state is outside the operating domain: memberships",
              "                                    clamped to [0, 1], u is still finite and applied */",
              f"#define {N}_STATUS_NONFINITE {STATUS_NONFINITE}  /* an input or u is NaN, +-Inf or beyond +-FLT_MAX",
              "                                    (3.4e38, same test in the float build): u is set to 0 */", "",
              "/* Layout of the plant parameter vector p (the model's values in "
              f"{N}_P_NOMINAL). */",
              f"enum {name}_param {{"]
    for j, (p, e) in enumerate(zip(fns.param_names, enum_names)):
        lines.append(f"  {e} = {j},{' ' * max(1, 12 - len(e) + len(N))}/* {p}, {_unit(p, chain)} */")
    lines += ["};", f"#define {N}_P_NOMINAL {{ " + ", ".join(_c_double(v) for v in fns.p_nominal) + " }", ""]
    lines.append("/* Work memory: bytes of arrays each wrapper keeps on its stack (CasADi pointer and work")
    lines.append(" * arrays plus casadi_real copies of the arguments, double build). */")
    for suffix, s in sizes.items():
        lines.append(f"#define {N}_WORK_BYTES_{suffix.upper()} {s['bytes']}")
    lines.append(f"#define {N}_WORK_BYTES {max(s['bytes'] for s in sizes.values())}")
    lines.append("")
    lines += [
        "/* Certified T-S descriptor PDC + feedforward (DESIGN.md items 5-6):",
        " *   u = B2^-1 [E_v(x) dxr - A_h(x) xr]_{n+1..2n} - sum_i sum_k h_i(x) v_k(x) F_ik (x - xr)",
        " * x   [in]  measured state [q; dq] (rad, rad/s), NX entries",
        " * xr  [in]  reference state [q_r; dq_r] (rad, rad/s), NX entries",
        " * dxr [in]  its time derivative [dq_r; ddq_r] (rad/s, rad/s^2), NX entries",
        " * u   [out] joint torques (N m), N entries",
        " * returns 0, or a combination of the STATUS bits above. */",
        f"int {name}_controller(const double x[{N}_NX], const double xr[{N}_NX], const double dxr[{N}_NX],",
        f"    double u[{N}_N]);", "",
        "/* Baseline: the same feedforward plus PD feedback u_fb = -[Kp I, Kd I] (x - xr)",
        f" * (Kp = {fns.baselines['pd_kp']} N m/rad, Kd = {fns.baselines['pd_kd']} N m s/rad, [scenario.baselines]).",
        f" * Same arguments, units and status as {name}_controller. */",
        f"int {name}_pd_controller(const double x[{N}_NX], const double xr[{N}_NX], const double dxr[{N}_NX],",
        f"    double u[{N}_N]);", "",
        "/* Baseline: computed torque with the model's parameters,",
        " *   u = M(q) (ddq_r + Kd (dq_r - dq) + Kp (q_r - q)) + C(q,dq) dq + G(q) + Fv dq",
        f" * (Kp = {fns.baselines['ct_kp']} 1/s^2, Kd = {fns.baselines['ct_kd']} 1/s, [scenario.baselines]).",
        f" * Same arguments, units and status as {name}_controller. */",
        f"int {name}_ct_controller(const double x[{N}_NX], const double xr[{N}_NX], const double dxr[{N}_NX],",
        f"    double u[{N}_N]);", "",
    ]
    ri = fns.reference_info
    if ri.get("kind") == "path":
        desc = (f" * The seed's path for the end effector (m, base at the origin, y up): start {ri['start']}, "
                f"then {ri['sideways']} m along +x,\n * then {ri['perpendicular']} m along +y, then one "
                f"counter-clockwise circle of radius {ri['radius']} m; quintic time scaling,\n"
                f" * moving from t = {ri['t_start']} s for {ri['durations']} s, then holding (t_end = "
                f"{ri['t_end']} s); inverse kinematics with elbow \"{ri['elbow']}\".")
    else:
        desc = " * Joint-space sums of sines q_r,j = offset_j + amplitude_j sin(2 pi frequency_j t + phase_j)."
    lines += [
        "/* Reference trajectory ([scenario.reference]):",
        desc,
        " * t   [in]  time (s)",
        " * xr  [out] reference state [q_r; dq_r] (rad, rad/s), NX entries",
        " * dxr [out] its derivative [dq_r; ddq_r] (rad/s, rad/s^2), NX entries (by differentiation)",
        f" * returns 0, or {N}_STATUS_NONFINITE when t is not finite (then xr = dxr = 0). */",
        f"int {name}_reference(double t, double xr[{N}_NX], double dxr[{N}_NX]);", "",
        "/* Plant: one step of the exact nonlinear dynamics M(q) ddq = u + w - C(q,dq) dq - G(q) - Fv dq",
        f" * (a solve with M), {fns.substeps} classical RK4 step(s) over dt, u and w held.",
        " * x      [in]  state [q; dq] (rad, rad/s), NX entries",
        " * u      [in]  joint torques (N m), N entries",
        " * w      [in]  disturbance torques added to u (N m), N entries",
        f" * p      [in]  physical parameters, NP entries, layout enum {name}_param (may differ from the",
        f" *             model's {N}_P_NOMINAL: plant mismatch)",
        " * dt     [in]  step (s)",
        " * x_next [out] state after dt, NX entries",
        f" * returns 0, or {N}_STATUS_NONFINITE when x_next is not finite. x_next may alias x. */",
        f"int {name}_plant_step(const double x[{N}_NX], const double u[{N}_N], const double w[{N}_N],",
        f"    const double p[{N}_NP], double dt, double x_next[{N}_NX]);", "",
        "#ifdef __cplusplus", '} /* extern "C" */', "#endif", "", f"#endif /* {N}_H */", "",
    ]
    return "\n".join(lines)


def _wrapper_fn(name: str, cname: str, signature: str, inputs, outputs, post: str) -> str:
    """One wrapper: copy double arguments into casadi_real arrays, call CasADi, copy back.

    ``inputs``/``outputs``: (C expression, size) pairs; size 0 means a scalar passed by value.
    """
    N = name.upper()
    L = [signature + " {",
         f"  const casadi_real *cg_arg[{N}_MAX1({cname}_SZ_ARG)];",
         f"  casadi_real *cg_res[{N}_MAX1({cname}_SZ_RES)];",
         f"  casadi_int cg_iw[{N}_MAX1({cname}_SZ_IW)];",
         f"  casadi_real cg_w[{N}_MAX1({cname}_SZ_W)];"]
    for j, (expr, size) in enumerate(inputs):
        L.append(f"  casadi_real in{j}[{max(size, 1)}];")
    for j, (expr, size) in enumerate(outputs):
        L.append(f"  casadi_real out{j}[{max(size, 1)}];")
    L.append("  int i;")
    for j, (expr, size) in enumerate(inputs):
        if size == 0:
            L.append(f"  in{j}[0] = (casadi_real){expr};")
        else:
            L.append(f"  for (i = 0; i < {size}; ++i) in{j}[i] = (casadi_real){expr}[i];")
        L.append(f"  cg_arg[{j}] = in{j};")
    for j, _ in enumerate(outputs):
        L.append(f"  cg_res[{j}] = out{j};")
    L.append(f"  if ({cname}(cg_arg, cg_res, cg_iw, cg_w, 0) != 0) return -1;")
    for j, (expr, size) in enumerate(outputs):
        if expr is not None:
            L.append(f"  for (i = 0; i < {size}; ++i) {expr}[i] = (double)out{j}[i];")
    L += [post, "}", ""]
    return "\n".join(L)


def _source(fns: Functions) -> str:
    name, n = fns.name, fns.n
    N = name.upper()
    nx, npar = 2 * n, len(fns.param_names)
    L = [f"/* {name}.c: the plain-double API of {name}.h over the CasADi-generated functions.",
         " * Generated by `python -m codegen` from design.json: do not edit; regenerate. */",
         f'#include "{name}.h"', ""]
    L += [f'#include "{name}_cg_{suffix}.h"' for suffix, _ in GENERATED]
    L += ["", "#include <math.h>", "",
          f"/* Arrays of CasADi's work sizes (a size may be 0; C arrays may not). */",
          f"#define {N}_MAX1(k) ((k) > 0 ? (k) : 1)", ""]
    ctrl_args = [("x", nx), ("xr", nx), ("dxr", nx)]
    for suffix in ("controller", "pd_controller", "ct_controller"):
        cname = f"{name}_cg_{suffix}"
        sig = (f"int {name}_{suffix}(const double x[{N}_NX], const double xr[{N}_NX], "
               f"const double dxr[{N}_NX],\n    double u[{N}_N])")
        L.append(_wrapper_fn(name, cname, sig, ctrl_args, [("u", n), (None, 1)],
                             "  return (int)out1[0];"))
    sig = f"int {name}_reference(double t, double xr[{N}_NX], double dxr[{N}_NX])"
    pre = (f"  if (!isfinite(t)) {{\n    for (i = 0; i < {nx}; ++i) xr[i] = dxr[i] = 0.0;\n"
           f"    return {N}_STATUS_NONFINITE;\n  }}")
    fn = _wrapper_fn(name, f"{name}_cg_reference", sig, [("t", 0)], [("xr", nx), ("dxr", nx)], "  return 0;")
    fn = fn.replace("  int i;\n", "  int i;\n" + pre + "\n", 1)
    L.append(fn)
    sig = (f"int {name}_plant_step(const double x[{N}_NX], const double u[{N}_N], const double w[{N}_N],\n"
           f"    const double p[{N}_NP], double dt, double x_next[{N}_NX])")
    post = (f"  for (i = 0; i < {nx}; ++i) if (!isfinite(x_next[i])) return {N}_STATUS_NONFINITE;\n"
            "  return 0;")
    L.append(_wrapper_fn(name, f"{name}_cg_plant_step", sig,
                         [("x", nx), ("u", n), ("w", n), ("p", npar), ("dt", 0)], [("x_next", nx)], post))
    return "\n".join(L)


def _cmake(name: str, files: list[str]) -> str:
    N = name.upper()
    srcs = "\n".join(f"  ${{CMAKE_CURRENT_LIST_DIR}}/{f}" for f in files)
    return f"""# CMake target for the generated {name} controller (generated by `python -m codegen`; do not edit).
# Use from another project:   add_subdirectory(path/to/generated/{name})
#                             target_link_libraries(my_app PRIVATE {name})
cmake_minimum_required(VERSION 3.10)
project({name} C)

option({N}_FLOAT "Build with casadi_real = float (the API stays double)" OFF)

add_library({name} STATIC
{srcs}
)
target_include_directories({name} PUBLIC ${{CMAKE_CURRENT_LIST_DIR}})
set_target_properties({name} PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
if({N}_FLOAT)
  target_compile_definitions({name} PRIVATE casadi_real=float)
endif()
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options({name} PRIVATE -Wall -Wextra)
endif()
if(UNIX)
  target_link_libraries({name} PUBLIC m)
endif()
"""


def _makefile(name: str, files: list[str]) -> str:
    N = name.upper()
    srcs = " ".join(f"$({N}_DIR){f}" for f in files)
    return f"""# Makefile fragment for the generated {name} controller (generated by `python -m codegen`; do not edit).
# Use from another project's Makefile:
#   include path/to/generated/{name}/{name}.mk
#   my_app: my_app.o $({N}_OBJS)
#   	$(CC) -o $@ $^ $({N}_LDLIBS)
#   CFLAGS += $({N}_CFLAGS)
# Float build: add -Dcasadi_real=float to CFLAGS (the API stays double).
{N}_DIR := $(dir $(lastword $(MAKEFILE_LIST)))
{N}_SRCS := {srcs}
{N}_OBJS := $({N}_SRCS:.c=.o)
{N}_HEADERS := $({N}_DIR){name}.h
{N}_CFLAGS := -std=c99 -I$({N}_DIR)
{N}_LDLIBS := -lm
"""


def generate(design: dict, fns: Functions) -> dict[str, str]:
    """Every file of ``generated/<name>/`` as ``{file name: text}`` (deterministic, sorted by name)."""
    name = fns.name
    if not name.isidentifier():
        raise CodegenError(f"model name {name!r} is not a C identifier")
    files: dict[str, str] = {}
    for suffix, field_ in GENERATED:
        cname = f"{name}_cg_{suffix}"
        c, h = _casadi_c(getattr(fns, field_), cname)
        files[cname + ".c"], files[cname + ".h"] = c, h
    sizes = work_sizes(fns, files)
    files[f"{name}.h"] = _header(design, fns, sizes)
    files[f"{name}.c"] = _source(fns)
    csrc = sorted(f for f in files if f.endswith(".c"))
    files["CMakeLists.txt"] = _cmake(name, csrc)
    files[f"{name}.mk"] = _makefile(name, csrc)
    return dict(sorted(files.items()))
