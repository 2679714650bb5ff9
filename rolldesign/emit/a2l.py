"""ASAP2 emitter (stage 6, beside the C header): the calibration description ``N/N.a2l`` (ASAM
MCD-2 MC 1.7.1) of the tables and constants of ``N/N.h``, so that a calibration tool can show
and tune them; pure, deterministic text (docs/a2l.md).

Every object is named after its C symbol in the header (``mmst_table2_gain``,
``MMST_TABLE2_MMST_ALPHA``) and carries the header's type (``float`` or ``double`` per
``output.c_scalar``; counts as 32-bit ``unsigned int``, ``unsigned char`` flags), its
dimensions in the header's declaration order (``MATRIX_DIM 8 4`` for ``[N_MODELS][4]``,
row-major: ``ROW_DIR``), an identity conversion with its unit, and limits that hold the emitted
values. The limits are spec values (the grid's ends, ``design.bisection.gain_max`` rounded up to
the table type, the activation levels' range), the ranges ``rd_init`` accepts, or the range of
the table type: nothing computed by BLAS, so the file is the same on every machine.

Addresses are placeholders (0x0): the tables are objects of ``N.c`` (``output.c_layout: split``,
external symbols) or ``static const`` objects of the header (``header_only``), placed by the
linker. ``a2ltool N.a2l --elffile fw.elf --update`` fills them in from the firmware's ELF
(DWARF). The ``#define`` constants of the header have no storage of their own; they
are listed (group ``N_defines``) with an ANNOTATION on where the reference runtime keeps each
(a member of its ``rd_config``), and a2ltool's update drops what it does not find (docs/a2l.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rolldesign import __version__
from rolldesign.design.compose import Design
from rolldesign.emit.cformat import C_COUNT_MAX, Naming, c_comment_text
from rolldesign.emit.jsonout import gain_sign_factor

ASAP2_VERSION = (1, 71)

# ASAP2 data types of the header's C types on the target (ARM Cortex-M, AAPCS: unsigned int is
# 32 bits, float and double IEEE 754 binary32/binary64).
_FLOAT_TYPE = {"float": "FLOAT32_IEEE", "double": "FLOAT64_IEEE"}
_FLOAT_MAX = {"float": float(np.finfo(np.float32).max), "double": float(np.finfo(np.float64).max)}


@dataclass(frozen=True)
class _Conv:
    """An identity COMPU_METHOD: its name suffix, unit, display format and meaning."""

    key: str
    unit: str
    fmt: str
    what: str


# Every unit the artifacts use (identity conversions: the ECU stores physical values). Keys are
# units, not object names: a compu method "cm_gain" would end in "_gain", another name's suffix,
# and vehicles x and x_cm would both have an x_cm_gain (cformat.Naming).
_CONVS = (
    _Conv("n_per_mps2", "N/(m/s^2)", "%10.4", "brake force per lateral acceleration"),
    _Conv("mps2", "m/s^2", "%8.4", "acceleration"),
    _Conv("rad", "rad", "%8.5", "angle"),
    _Conv("m", "m", "%8.4", "length"),
    _Conv("s", "s", "%10.6", "time"),
    _Conv("per_s", "1/s", "%10.6", "rate"),
    _Conv("n", "N", "%10.2", "force"),
    _Conv("nm", "N m", "%12.2", "moment"),
    _Conv("nm_per_rad", "N m/rad", "%10.1", "roll stiffness"),
    _Conv("nms_per_rad", "N m s/rad", "%10.1", "roll damping"),
    _Conv("ratio", "-", "%10.7", "dimensionless"),
    _Conv("cost", "-", "%14.10", "cost units of J (MMST eq. (9))"),
    _Conv("matrix", "-", "%16.12", "mixed units per element (see the object's description)"),
    _Conv("samples", "samples", "%10.0", "a number of samples"),
    _Conv("count", "-", "%6.0", "an index or a count"),
    _Conv("flag", "-", "%1.0", "0 or 1"),
    _Conv("mps", "m/s", "%8.3", "speed"),
    _Conv("s_per_m", "s/m", "%10.6", "inverse speed"),
)


def _convs(d: Design) -> dict[str, _Conv]:
    """The conversions by key: the fixed ones and those whose unit the sliding-mode design names."""
    out = {c.key: c for c in _CONVS}
    sm = d.sliding
    if sm is not None:
        out["sm_input"] = _Conv("sm_input", sm.input_unit, "%14.4", "the sliding-mode law's input")
        out["sm_surface"] = _Conv("sm_surface", sm.surface_unit, "%14.8", "the sliding surface s")
        out["sm_brake_per_input"] = _Conv("sm_brake_per_input", f"N per {sm.input_unit}", "%14.8",
                                          "brake force per unit of the law's input")
    return out


@dataclass(frozen=True)
class _Obj:
    """One CHARACTERISTIC or AXIS_PTS.

    ``kind``: VALUE, VAL_BLK, CURVE or AXIS_PTS; ``dtype``: "real" (the table type), "ulong" or
    "ubyte"; ``dims``: MATRIX_DIM (VAL_BLK) or the number of points (CURVE, AXIS_PTS);
    ``stored``: a C object (True) or a ``#define`` (False); ``axis``: for a CURVE, the AXIS_PTS it
    shares and that axis's limits; ``member``: where the reference runtime stores a ``#define``
    (a member of the caller's ``rd_config`` or ``rd_sliding_config``).
    """

    name: str
    what: str
    kind: str
    dtype: str
    conv: str
    lower: float | int
    upper: float | int
    group: str
    dims: tuple[int, ...] = ()
    read_only: bool = False
    stored: bool = True
    axis: tuple[str, str, float, float] | None = None  # (AXIS_PTS name, conversion, lower, upper)
    member: str = ""  # a #define's member in the reference runtime's config (rd_config.alpha)


# --------------------------------------------------------------------------- numbers
def _stored(x: float, scalar: str) -> float:
    """``x`` as the header stores it (rounded to float32 for float tables), as a double."""
    return float(np.float32(x)) if scalar == "float" else float(x)


def _stored_up(x: float, scalar: str) -> float:
    """The smallest value of the table type >= ``x`` (a limit that holds ``x`` after rounding)."""
    if scalar != "float":
        return float(x)
    f = np.float32(x)
    if float(f) < x:
        f = np.nextafter(f, np.float32(np.inf))
    return float(f)


def _num(x: float | int) -> str:
    """A limit as text: integers as integers, floats as their shortest round-trip decimal."""
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return str(int(x))
    return repr(float(x))


# The longest string written: ASAP2 before 1.6 allowed 255 characters, and tools still truncate
# there (only the spec's description can be longer; the header and the JSON carry it whole).
_MAX_STRING = 255


def _text(s: str) -> str:
    """A quoted ASAP2 string: ASCII, no quotes or backslashes, no comment delimiters, at most
    ``_MAX_STRING`` characters."""
    s = c_comment_text(" ".join(s.split())).replace('"', "'").replace("\\", "/")
    if len(s) > _MAX_STRING:
        s = s[: _MAX_STRING - 4].rstrip() + " ..."
    return f'"{s}"'


# --------------------------------------------------------------------------- the objects
# Where the reference runtime (runtime/rolldesign_runtime.h) stores each #define: a member of the
# config the caller builds with RD_CONFIG / RD_SLIDING_CONFIG. (Not stored: MMST_LAMBDA_PER_S,
# LTR_LIMIT.)
_RUNTIME_MEMBER = {
    "SAMPLE_TIME_S": "rd_config.sample_time_s",
    "MMST_ALPHA": "rd_config.alpha",
    "MMST_BETA": "rd_config.beta",
    "MMST_DECAY": "rd_config.decay",
    "MMST_ERROR_POWER": "rd_config.error_power",
    "MMST_TIE_TOLERANCE": "rd_config.tie_tolerance",
    "MMST_HYSTERESIS": "rd_config.hysteresis",
    "MMST_MIN_DWELL_SAMPLES": "rd_config.min_dwell_samples",
    "INITIAL_MODEL": "rd_config.initial_model",
    "PLAUSIBLE_MAX_ABS_AY_MPS2": "rd_config.plausible_max_abs_ay_mps2",
    "PLAUSIBLE_MAX_ABS_ROLL_RAD": "rd_config.plausible_max_abs_roll_rad",
    "MAX_BRAKE_FORCE_N": "rd_config.max_brake_force_n",
    "ACTIVATION_THRESHOLD_MPS2": "rd_config.activation_threshold_mps2",
    "LTR_ON_LEVEL": "rd_config.ltr_on_level",
    "LTR_OFF_LEVEL": "rd_config.ltr_off_level",
    "MIN_ON_SAMPLES": "rd_config.min_on_samples",
    "LTR_MGT_N": "rd_config.ltr_mgt_n",
    "SM_BRAKE_FORCE_PER_INPUT": "rd_sliding_config.brake_force_per_input",
    "SM_BOUNDARY_LAYER": "rd_sliding_config.boundary_layer",
    "SM_ROBUST_SWITCHING_GAIN": "rd_sliding_config.switching_gain_common",
}


def _objects(d: Design, nm: Naming) -> list[_Obj]:
    """Every object of the A2L, in the header's order, with its group."""
    s = d.spec
    scalar = s.output.c_scalar
    fmax = _FLOAT_MAX[scalar]
    n = len(d.points)
    hs = sorted({p.params.h for p in d.points})
    ks = sorted({p.params.k for p in d.points})
    cs = sorted({p.params.c for p in d.points})
    # With one roll stiffness and one damping, the models are the CG-height axis itself: the gain
    # table is a curve over it, and the header's table of CG heights is that axis (strictly
    # increasing, as the spec's grid). Otherwise a model is a point of the 3-D grid, stored flat in
    # grid order: the tables stay blocks of N_MODELS values, as the header declares them.
    curve = len(ks) == 1 and len(cs) == 1
    hname = nm.obj("bank_cg_height_m")
    h_lim = (_stored(hs[0], scalar), _stored(hs[-1], scalar))
    order = "model i = (N_ROLL_STIFFNESS * i_h + i_k) * N_ROLL_DAMPING + i_c, h slowest"

    def define(suffix, what, dtype, conv, lo, hi, group, *, read_only=False):
        return _Obj(nm.macro(suffix), what, "VALUE", dtype, conv, lo, hi, group, read_only=read_only, stored=False,
                    member=_RUNTIME_MEMBER.get(suffix, ""))

    def block(name, what, conv, lo, hi, group, dims, *, read_only=True):
        return _Obj(nm.obj(name), what, "VAL_BLK", "real", conv, lo, hi, group, dims, read_only)

    def per_model(name, what, dtype, conv, lo, hi, group, *, read_only):
        if curve:
            return _Obj(nm.obj(name), f"{what}, over the CG-height axis", "CURVE", dtype, conv, lo, hi, group, (n,),
                        read_only, axis=(hname, "m", *h_lim))
        return _Obj(nm.obj(name), f"{what}, per bank model, {order}", "VAL_BLK", dtype, conv, lo, hi, group, (n,),
                    read_only)

    # ---- estimator bank: constants (#define) and tables. Limits: what rd_init accepts.
    est = "estimator"
    objs = [
        define("SAMPLE_TIME_S", "firmware sample time Ts; the bank is discretized for it", "real", "s", 0.0, fmax,
               est, read_only=True),
        define("MMST_ALPHA", "weight of the instantaneous error |e|^p in the cost J (MMST eq. (9))", "real",
               "ratio", 0.0, fmax, est),
        define("MMST_BETA", "weight of the accumulated error I in the cost J (MMST eq. (9))", "real", "ratio",
               0.0, fmax, est),
        define("MMST_LAMBDA_PER_S", "forgetting factor lambda (informational: firmware uses MMST_DECAY)", "real",
               "per_s", 0.0, fmax, est, read_only=True),
        define("MMST_DECAY", "per-sample decay exp(-lambda Ts) of the accumulated cost", "real", "ratio", 0.0, 1.0,
               est),
        define("MMST_ERROR_POWER", "p in |e|^p: 1 or 2", "ulong", "count", 1, 2, est),
        define("MMST_TIE_TOLERANCE", "costs within this of the minimum tie; the lowest index wins", "real", "cost",
               0.0, fmax, est),
        define("MMST_HYSTERESIS", "a new model must beat the selected one by this much (MMST eq. (10))", "real",
               "cost", 0.0, fmax, est),
        define("MMST_MIN_DWELL_SAMPLES", "samples a model is held at least before the next switch", "ulong",
               "samples", 0, C_COUNT_MAX, est),
        define("INITIAL_MODEL", "model selected before any excitation", "ulong", "count", 0, n - 1, est),
        define("PLAUSIBLE_MAX_ABS_AY_MPS2", "plausibility gate: a sample with |a_y| above this is rejected", "real",
               "mps2", 0.0, fmax, est),
        define("PLAUSIBLE_MAX_ABS_ROLL_RAD", "plausibility gate: a sample with |phi| above this is rejected",
               "real", "rad", 0.0, fmax, est),
        block("bank_ad", "discrete state matrix Ad of each model, row-major 2x2 {a11 (-), a12 (s), a21 (1/s), "
              "a22 (-)}, zero-order hold at Ts", "matrix", -fmax, fmax, est, (n, 4)),
        block("bank_bd", "discrete input matrix Bd of each model {b1 (rad per m/s^2), b2 (rad/s per m/s^2)}, "
              "input a_y", "matrix", -fmax, fmax, est, (n, 2)),
    ]
    if curve:
        objs.append(_Obj(hname, "CG height of each bank model: the axis of the per-model curves, and the "
                         "estimate CG height[sel]", "AXIS_PTS", "real", "m", *h_lim, est, (n,), read_only=True))
    else:
        objs.append(block("bank_cg_height_m", f"CG height of each bank model ({order})", "m", *h_lim, est, (n,)))
    objs += [
        block("bank_roll_stiffness", f"roll stiffness of each bank model ({order})", "nm_per_rad",
              _stored(ks[0], scalar), _stored(ks[-1], scalar), est, (n,)),
        block("bank_roll_damping", f"roll damping of each bank model ({order})", "nms_per_rad",
              _stored(cs[0], scalar), _stored(cs[-1], scalar), est, (n,)),
    ]

    # ---- the limits the design holds
    objs.append(define("LTR_LIMIT", "the |LTR| limit the design holds", "real", "ratio", 0.0, 1.0, "limits",
                       read_only=True))
    if s.controller.max_brake_force_n is not None:
        objs.append(define("MAX_BRAKE_FORCE_N", "actuator limit |u| the design assumed (the runtime clips to it)",
                           "real", "n", 0.0, fmax, "limits", read_only=True))

    # ---- proportional gains and the constants of the activation law the design runs
    if d.gains is not None:
        gr = "gains"
        gmax = _stored_up(s.design.bisection.gain_max, scalar)  # the bisection bracket's top
        lo, hi = (0.0, gmax) if gain_sign_factor(d) > 0 else (-gmax, 0.0)
        objs += [
            per_model("gain", "minimal gain K, u = GAIN_SIGN * K[sel] * a_y while the activation law is on "
                      "(MMST eq. (11)-(14))", "real", "n_per_mps2", lo, hi, gr, read_only=False),
            per_model("gain_peak_ltr", "peak |LTR| at that gain over the design set", "real", "ratio", 0.0, fmax, gr,
                      read_only=True),
            per_model("gain_feasible", "1 where the gain holds the LTR limit over the design set", "ubyte", "flag",
                      0, 1, gr, read_only=True),
        ]
        if s.controller.activation.law == "roll_ltr":
            objs += [
                define("LTR_ON_LEVEL", "roll_ltr law: on when |ltr| >= this level (keep LTR_OFF_LEVEL <= it)",
                       "real", "ratio", 0.0, 1.0, gr),
                define("LTR_OFF_LEVEL", "roll_ltr law: off when |ltr| < this level (after MIN_ON_SAMPLES)", "real",
                       "ratio", 0.0, 1.0, gr),
                define("MIN_ON_SAMPLES", "roll_ltr law: samples it stays on at least", "ulong", "samples", 0,
                       C_COUNT_MAX, gr),
                define("LTR_MGT_N", "m g T, the denominator of the LTR estimate (MMST eq. (6))", "real", "nm", 0.0,
                       fmax, gr, read_only=True),
            ]
        else:
            objs.append(define("ACTIVATION_THRESHOLD_MPS2", "the law acts while |a_y| exceeds this (MMST eq. (13))",
                               "real", "mps2", 0.0, fmax, gr))

    # ---- sliding mode (LMI paper): design results, read-only (S, EQ and G are tied to one P)
    sm = d.sliding
    if sm is not None:
        sg = "sliding_mode"
        ns = len(sm.speeds_mps)
        v = [float(x) for x in sm.speeds_mps]
        rows = "[model][speed][state], state x = [beta, psi_dot, phi_dot, phi]"
        objs += [
            define("SM_BRAKE_FORCE_PER_INPUT", "brake force per unit of the law's input", "real",
                   "sm_brake_per_input", -fmax, fmax, sg, read_only=True),
            define("SM_BOUNDARY_LAYER", "boundary layer of sat(s / boundary layer)", "real", "sm_surface", 0.0, fmax,
                   sg),
            block("sm_speed_mps", "design speeds of the scheduled tables (increasing)", "mps",
                  _stored(min(v), scalar), _stored(max(v), scalar), sg, (ns,)),
            block("sm_inverse_speed", "inverses of the design speeds (decreasing)", "s_per_m", 0.0, fmax, sg, (ns,)),
            block("sm_s_row", f"sliding surface rows S(v) = B^T P, {rows}", "matrix", -fmax, fmax, sg, (n, ns, 4)),
            block("sm_eq_row", f"equivalent-control rows EQ(v), {rows}", "matrix", -fmax, fmax, sg, (n, ns, 4)),
            block("sm_switching_gain_table", "switching gain G(v), [model][speed]", "sm_input", 0.0, fmax, sg, (n, ns)),
            block("sm_k", f"K of A - B K (certifies P; not used by the law), {rows}", "matrix", -fmax, fmax, sg,
                  (n, ns, 4)),
        ]
        if sm.robust is not None:
            objs += [
                block("sm_robust_s_row", "robust design: the common surface row S", "matrix", -fmax, fmax, sg, (4,)),
                define("SM_ROBUST_SWITCHING_GAIN", "robust design: the common switching gain", "real", "sm_input",
                       0.0, fmax, sg, read_only=True),
                block("sm_robust_eq_row", f"robust design: equivalent-control rows, {rows}", "matrix", -fmax, fmax,
                      sg, (n, ns, 4)),
            ]
    return objs


# --------------------------------------------------------------------------- text
class _Out:
    def __init__(self):
        self.lines: list[str] = []
        self.depth = 0

    def __call__(self, text: str = "") -> None:
        self.lines.append(("  " * self.depth + text) if text else "")

    def begin(self, text: str) -> None:
        self(f"/begin {text}")
        self.depth += 1

    def end(self, kind: str) -> None:
        self.depth -= 1
        self(f"/end {kind}")


def _layouts(scalar: str, nm: Naming) -> dict[str, tuple[str, str]]:
    """Record layouts by use: name and body (one FNC_VALUES or AXIS_PTS_X entry)."""
    ft = _FLOAT_TYPE[scalar]
    bits = "64" if scalar == "double" else "32"
    return {
        "real": (nm.obj(f"rl_float{bits}"), f"FNC_VALUES 1 {ft} ROW_DIR DIRECT"),
        "ulong": (nm.obj("rl_ulong"), "FNC_VALUES 1 ULONG ROW_DIR DIRECT"),
        "ubyte": (nm.obj("rl_ubyte"), "FNC_VALUES 1 UBYTE ROW_DIR DIRECT"),
        "axis": (nm.obj(f"rl_axis_float{bits}"), f"AXIS_PTS_X 1 {ft} INDEX_INCR DIRECT"),
    }


def _preamble(d: Design, nm: Naming) -> list[str]:
    p = nm.prefix
    scalar = d.spec.output.c_scalar
    lines = [
        f"{p}.a2l - ASAP2 (ASAM MCD-2 MC 1.7.1) calibration description of the tables of {p}.h",
        f"for the vehicle \"{p}\".",
        "",
        f"Generated by rolldesign {__version__} from {d.source_file}.",
        "Spec SHA-256 (canonical sorted-key JSON of the validated spec):",
        f"  {d.spec_sha256}",
        "DO NOT EDIT: change the spec and run `rolldesign synth`; CI runs `rolldesign check`.",
        "",
        "ADDRESSES ARE PLACEHOLDERS: every address below is 0x0. The tables are objects of",
        (f"{p}.c (extern const in {p}.h), placed by the linker; fill the addresses in from the ELF"
         if d.spec.output.c_layout == "split" else
         f"{p}.h (static const), placed by the linker; fill the addresses in from the firmware's ELF"),
        "(with DWARF debug information, -g), as usual after each link, e.g.",
        f"  a2ltool {p}.a2l --elffile firmware.elf --update --output {p}_firmware.a2l",
        "The update removes what it does not find in the ELF. The objects of group",
        f"{nm.obj('defines')} are #define constants of {p}.h, with no storage of their own;",
        "an ANNOTATION on each says where the reference runtime keeps it (docs/a2l.md).",
        "",
        "Target: little-endian (BYTE_ORDER MSB_LAST) with the natural alignment of ARM Cortex-M",
        f"(AAPCS); tables are {scalar} ({_FLOAT_TYPE[scalar]}), counts 32-bit unsigned int (ULONG).",
        "Matrices are row-major (ROW_DIR), MATRIX_DIM in the header's declaration order.",
        "Model i is grid point (i_h, i_k, i_c), i = (N_ROLL_STIFFNESS * i_h + i_k) * N_ROLL_DAMPING + i_c.",
    ]
    return ["/*"] + [(" * " + ln).rstrip() for ln in lines] + [" */"]


def _storage_note(o: _Out, ob: _Obj, nm: Naming) -> None:
    """An ANNOTATION on a ``#define`` constant: where its value lives, and how to link it."""
    text = [f"#define in {nm.prefix}.h: no storage of its own."]
    if ob.member:
        struct, member = ob.member.split(".")
        text += [f"The reference runtime stores it in member {member} of the caller's {struct}: to",
                 f"calibrate it there, add SYMBOL_LINK '<that object>.{member}' 0 (docs/a2l.md)."]
    else:
        text += ["The reference runtime does not store it (it describes the design)."]
    o.begin("ANNOTATION")
    o(f"ANNOTATION_LABEL {_text('storage')}")
    o.begin("ANNOTATION_TEXT")
    for line in text:
        o(_text(line))
    o.end("ANNOTATION_TEXT")
    o.end("ANNOTATION")


def emit_a2l(d: Design) -> str:
    """The ASAP2 description of ``d``'s header (module docstring), as text.

    Parameters
    ----------
    d : Design
        The design whose ``N/N.h`` the file describes (the same symbols, types and dimensions).

    Returns
    -------
    str
        ASAP2 1.7.1 text, ASCII, ``\\n`` line ends, no date: the same design always gives the
        same bytes.
    """
    s = d.spec
    nm = Naming(s.name)
    scalar = s.output.c_scalar
    objs = _objects(d, nm)
    layouts = _layouts(scalar, nm)
    convs = _convs(d)
    used_conv = sorted({o.conv for o in objs} | {o.axis[1] for o in objs if o.axis})
    used_rl = sorted({o.dtype for o in objs} | ({"axis"} if any(o.kind == "AXIS_PTS" for o in objs) else set()))

    o = _Out()
    for ln in _preamble(d, nm):
        o(ln)
    o(f"ASAP2_VERSION {ASAP2_VERSION[0]} {ASAP2_VERSION[1]}")
    o.begin(f"PROJECT {nm.prefix} {_text(f'rollover-prevention controller tables of {nm.prefix}')}")
    o.begin(f"HEADER {_text(f'generated by rolldesign from {d.source_file}, spec SHA-256 {d.spec_sha256}')}")
    o(f"VERSION {_text(f'rolldesign {__version__}')}")
    o.end("HEADER")
    o.begin(f"MODULE {nm.prefix} {_text(s.description or nm.prefix)}")
    o.begin(f"MOD_COMMON {_text('little-endian ARM Cortex-M (AAPCS alignment)')}")
    for ln in ("DEPOSIT ABSOLUTE", "BYTE_ORDER MSB_LAST", "ALIGNMENT_BYTE 1", "ALIGNMENT_WORD 2",
               "ALIGNMENT_LONG 4", "ALIGNMENT_FLOAT32_IEEE 4", "ALIGNMENT_FLOAT64_IEEE 8"):
        o(ln)
    o.end("MOD_COMMON")

    for ob in objs:
        o("")
        rl = layouts["axis" if ob.kind == "AXIS_PTS" else ob.dtype][0]
        cm = nm.obj(f"cm_{ob.conv}")
        if ob.kind == "AXIS_PTS":
            o.begin(f"AXIS_PTS {ob.name} {_text(ob.what)}")
            o(f"0x0 NO_INPUT_QUANTITY {rl} 0 {cm} {ob.dims[0]} {_num(ob.lower)} {_num(ob.upper)}")
            tail = "AXIS_PTS"
        else:
            o.begin(f"CHARACTERISTIC {ob.name} {_text(ob.what)}")
            o(f"{ob.kind} 0x0 {rl} 0 {cm} {_num(ob.lower)} {_num(ob.upper)}")
            tail = "CHARACTERISTIC"
        if ob.kind == "VAL_BLK":
            o("MATRIX_DIM " + " ".join(str(x) for x in ob.dims))
        if ob.axis is not None:
            ax, axc, alo, ahi = ob.axis
            o.begin(f"AXIS_DESCR COM_AXIS NO_INPUT_QUANTITY {nm.obj('cm_' + axc)} {ob.dims[0]} "
                    f"{_num(alo)} {_num(ahi)}")
            o(f"AXIS_PTS_REF {ax}")
            o.end("AXIS_DESCR")
        if ob.read_only:
            o("READ_ONLY")
        if ob.stored:
            o(f'SYMBOL_LINK "{ob.name}" 0')
        else:
            _storage_note(o, ob, nm)
        o.end(tail)

    for key in used_conv:
        c = convs[key]
        o("")
        o.begin(f"COMPU_METHOD {nm.obj('cm_' + key)} {_text(c.what)}")
        o(f'IDENTICAL "{c.fmt}" {_text(c.unit)}')
        o.end("COMPU_METHOD")
    for key in used_rl:
        name, body = layouts[key]
        o("")
        o.begin(f"RECORD_LAYOUT {name}")
        o(body)
        o.end("RECORD_LAYOUT")

    groups = {
        "estimator": "estimator bank: MMST constants (eq. (9), (10)) and the models",
        "limits": "the limits the design holds",
        "gains": "proportional gains and their activation law",
        "sliding_mode": "sliding-mode law (LMI paper): design results",
    }
    members = {gname: [ob.name for ob in objs if ob.group == gname] for gname in groups}
    defines = [ob.name for ob in objs if not ob.stored]
    o("")
    o.begin(f"GROUP {nm.obj('all')} {_text(f'calibration objects of {nm.prefix}')} ROOT")
    o.begin("SUB_GROUP")
    for gname in groups:
        if members[gname]:
            o(nm.obj(gname))
    o(nm.obj("defines"))
    o.end("SUB_GROUP")
    o.end("GROUP")
    listed = [(gname, text, members[gname]) for gname, text in groups.items() if members[gname]]
    listed.append(("defines", f"#define constants of {nm.prefix}.h (no storage of their own)",
                   defines))
    for gname, text, names in listed:
        o("")
        o.begin(f"GROUP {nm.obj(gname)} {_text(text)}")
        o.begin("REF_CHARACTERISTIC")
        for name in names:
            o(name)
        o.end("REF_CHARACTERISTIC")
        o.end("GROUP")
    o.end("MODULE")
    o.end("PROJECT")
    return "\n".join(o.lines) + "\n"


__all__ = ["emit_a2l", "ASAP2_VERSION"]
