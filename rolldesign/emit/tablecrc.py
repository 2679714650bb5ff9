"""CRC-32 of the C tables (stage 6, used by the header emitter and the golden check): the
checksums ``P_TABLE_CRC32``, ``P_BANK_CRC32``, ``P_SM_CRC32`` and ``P_SM_ROBUST_CRC32`` that
the header carries and that the runtime recomputes at start-up (``rd_init``,
``rd_sliding_check``).

The CRC is CRC-32 of IEEE 802.3 (as zlib, PNG and Ethernet compute it): reflected polynomial
0xEDB88320 (0x04C11DB7 bit-reversed), initial value 0xFFFFFFFF, final XOR 0xFFFFFFFF, bytes fed
least significant bit first; its check value is 0xCBF43926 for the ASCII bytes ``123456789``.

The bytes: the tables of a group (``GROUPS``), in the group's order, each table's elements in
index order (row-major, as declared: ``[model][speed][state]``), each element as the bytes a
little-endian IEEE-754 target stores: 4 bytes of binary32 for a ``float`` table, 8 of binary64
for ``double`` (``output.c_scalar``), least significant byte first; 1 byte for the ``unsigned
char`` table ``gain_feasible``. A group covers the tables its runtime config reads; the
informational tables (``gain_peak_ltr``, ``sm_k``) are in none. The runtime feeds each element
least significant byte first on any target, so a big-endian target computes the same CRC
(docs/firmware.md, "Table integrity").
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CrcGroup:
    """One checksum: the macro suffix, the tables it covers in order (suffixes without the
    vehicle prefix) and the table whose presence means the group exists (without it the
    macro is ``0x00000000u``, the CRC of no bytes)."""

    macro: str
    tables: tuple[str, ...]
    requires: str


GROUPS: tuple[CrcGroup, ...] = (
    # what rd_config points at: RD_CONFIG (the bank and the gains) ...
    CrcGroup("TABLE_CRC32", ("bank_ad", "bank_bd", "bank_cg_height_m", "bank_roll_stiffness",
                             "bank_roll_damping", "gain", "gain_feasible"), "bank_ad"),
    # ... and RD_CONFIG_NO_GAINS (the bank alone: the estimator without the law)
    CrcGroup("BANK_CRC32", ("bank_ad", "bank_bd", "bank_cg_height_m", "bank_roll_stiffness",
                            "bank_roll_damping"), "bank_ad"),
    # what RD_SLIDING_CONFIG points at
    CrcGroup("SM_CRC32", ("sm_speed_mps", "sm_inverse_speed", "sm_s_row", "sm_eq_row",
                                "sm_switching_gain_table"), "sm_s_row"),
    # what RD_SLIDING_CONFIG_ROBUST points at
    CrcGroup("SM_ROBUST_CRC32", ("sm_speed_mps", "sm_inverse_speed", "sm_robust_s_row",
                                       "sm_robust_eq_row"), "sm_robust_s_row"),
)


def crc32(data: bytes) -> int:
    """CRC-32 (IEEE 802.3) of ``data``, 0 .. 2^32 - 1 (module docstring)."""
    return zlib.crc32(data) & 0xFFFFFFFF


def table_bytes(values: np.ndarray) -> bytes:
    """The bytes of one table as a little-endian target stores it: ``values`` is float32,
    float64 or uint8 (the table's C type), flattened in row-major order."""
    a = np.ascontiguousarray(values)
    le = a.dtype.newbyteorder("<")  # (an array in either byte order: its values count)
    if le not in (np.dtype("<f4"), np.dtype("<f8"), np.dtype("u1")):
        raise TypeError(f"a C table is float32, float64 or uint8, not {a.dtype}")
    return a.astype(le, copy=False).ravel(order="C").tobytes()


def group_crcs(tables: dict[str, np.ndarray]) -> dict[str, int]:
    """``{macro suffix: CRC}`` of every group, from ``{table suffix: values}`` (the tables a
    header or .c defines). A group whose ``requires`` table is absent has CRC 0 (no bytes)."""
    out = {}
    for g in GROUPS:
        if g.requires not in tables:
            out[g.macro] = 0
            continue
        out[g.macro] = crc32(b"".join(table_bytes(tables[t]) for t in g.tables if t in tables))
    return out


def c_hex32(value: int) -> str:
    """A CRC as a C literal: ``0x1a2b3c4du`` (8 lower-case hex digits, unsigned)."""
    if not 0 <= value <= 0xFFFFFFFF:
        raise ValueError(f"{value} is not a 32-bit value")
    return f"0x{value:08x}u"


def design_tables(d) -> dict[str, np.ndarray]:
    """The tables of ``d``'s C artifacts, ``{suffix: values}`` in their C type (float32 or
    float64 per ``output.c_scalar``, uint8 for ``gain_feasible``) and shape: the values the
    header emitter prints (``cformat.c_float`` rounds each value to the type the same way)."""
    real = np.float32 if d.spec.output.c_scalar == "float" else np.float64

    def r(v) -> np.ndarray:
        return np.asarray(v, dtype=np.float64).astype(real)

    models = d.bank.models
    out = {
        "bank_ad": r([m.ad.ravel() for m in models]),
        "bank_bd": r([m.bd.ravel() for m in models]),
        "bank_cg_height_m": r([m.point.params.h for m in models]),
        "bank_roll_stiffness": r([m.point.params.k for m in models]),
        "bank_roll_damping": r([m.point.params.c for m in models]),
    }
    if d.gains is not None:
        from rolldesign.emit.jsonout import gain_sign_factor

        sgn = gain_sign_factor(d)
        out["gain"] = r([sgn * e.gain for e in d.gains.entries])
        out["gain_peak_ltr"] = r([e.peak_ltr for e in d.gains.entries])
        out["gain_feasible"] = np.array([1 if e.feasible else 0 for e in d.gains.entries], dtype=np.uint8)
    sm = d.sliding
    if sm is not None:
        speeds = np.asarray(sm.speeds_mps, dtype=np.float64)
        ns = len(speeds)

        def per_point(table, field: str) -> np.ndarray:
            return r([[np.asarray(getattr(table.point(gp.index, j), field), dtype=np.float64).ravel()
                       for j in range(ns)] for gp in d.points])

        out["sm_speed_mps"] = r(speeds)
        out["sm_inverse_speed"] = r(1.0 / speeds)
        out["sm_s_row"] = per_point(sm.scheduled, "s_row")
        out["sm_eq_row"] = per_point(sm.scheduled, "eq_row")
        out["sm_switching_gain_table"] = r([[float(sm.scheduled.point(gp.index, j).switching_gain)
                                             for j in range(ns)] for gp in d.points])
        out["sm_k"] = per_point(sm.scheduled, "k")
        if sm.robust is not None:
            out["sm_robust_s_row"] = r(np.asarray(sm.robust.points[0].s_row, dtype=np.float64).ravel())
            out["sm_robust_eq_row"] = per_point(sm.robust, "eq_row")
    return out


__all__ = ["CrcGroup", "GROUPS", "c_hex32", "crc32", "design_tables", "group_crcs", "table_bytes"]
