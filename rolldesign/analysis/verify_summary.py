"""The per-case numbers of an adversarial verification, as the report needs them (after
``verify``, before ``report``): read from the ``verify.json`` text that `rolldesign verify` writes,
whether that text was just emitted (``verify_summary`` of a fresh ``VerifyResult``) or found on
disk from an earlier run of the same spec (``load_verify_json``). Both paths parse the same text,
so the report's verify section, verdict and plots have one source.

Pure: text in, a frozen ``VerifySummary`` out; the CLI reads the files and says what it reused.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass

from rolldesign import __version__

__all__ = ["VERIFY_FORMAT", "CONTROLLED", "VerifyJsonError", "VerifyRow", "VerifySummary", "load_verify_json",
           "summary_of_files", "verify_summary"]

# The "format" of verify.verify_json; another format is not read back.
VERIFY_FORMAT = "rolldesign verify report, version 1"
# The controllers whose breaking counts (verify.CONTROLLED; ``none`` is the reference). Repeated
# here so that reading a verify.json back needs no casadi-heavy import.
CONTROLLED = ("proportional", "robust", "sliding")
_PNG = b"\x89PNG\r\n\x1a\n"


class VerifyJsonError(ValueError):
    """A verify.json that cannot be used for this design; the message is one line saying why."""


@dataclass(frozen=True)
class VerifyRow:
    """One case of a verify run: the worst input found against one controller at one grid point
    and speed (``verify.VerifyCase``, its summary numbers).

    Attributes
    ----------
    grid_index : int
    label : str
        ``GridPoint.label``.
    cg_height_m, roll_stiffness_nm_per_rad, roll_damping_nms_per_rad : float
    speed_mps : float
        Entry speed, m/s.
    controller : str
        ``proportional``, ``robust``, ``none`` or ``sliding``.
    gain : float
        K, physical sign, N per m/s^2 (0 for ``none`` and ``sliding``).
    peak_ltr : float
        Exact peak |LTR_d| of the worst input found (``math.inf``: the loop diverged).
    t_peak_s : float
    breaks_limit : bool
        ``peak_ltr > ltr_limit`` (for ``none`` too: see ``breaks``).
    found_by : str
    design_peak_ltr : float
        The design set's worst peak for the same controller, point and speed.
    design_maneuver : str
    design_fraction : float
    plot : str
        File name of the case's plot beside verify.json (``verify_p<i>_v<speed>.png``).
    """

    grid_index: int
    label: str
    cg_height_m: float
    roll_stiffness_nm_per_rad: float
    roll_damping_nms_per_rad: float
    speed_mps: float
    controller: str
    gain: float
    peak_ltr: float
    t_peak_s: float
    breaks_limit: bool
    found_by: str
    design_peak_ltr: float
    design_maneuver: str
    design_fraction: float
    plot: str

    @property
    def controlled(self) -> bool:
        return self.controller in CONTROLLED

    @property
    def breaks(self) -> bool:
        """A controlled case above the limit (what makes `verify` exit 1)."""
        return self.breaks_limit and self.controlled


@dataclass(frozen=True)
class VerifySummary:
    """A verify run of one design.

    Attributes
    ----------
    spec_name, spec_sha256, tool_version : str
        As recorded in verify.json.
    ltr_limit : float
    max_steering_wheel_angle_deg, max_steering_wheel_rate_degps : float
        The limits searched within.
    rows : tuple of VerifyRow
        Grid order, then speed, then controller.
    warnings : tuple of str
    plots : tuple of (str, bytes)
        ``(file name, PNG)`` of the plots named by the rows that were available, sorted by name.
    reused : bool
        Read back from an earlier run's verify.json (the CLI sets it) rather than run for this page.
    """

    spec_name: str
    spec_sha256: str
    tool_version: str
    ltr_limit: float
    max_steering_wheel_angle_deg: float
    max_steering_wheel_rate_degps: float
    rows: tuple[VerifyRow, ...]
    warnings: tuple[str, ...]
    plots: tuple[tuple[str, bytes], ...] = ()
    reused: bool = False

    @property
    def breaking(self) -> tuple[VerifyRow, ...]:
        """The controlled cases above the limit."""
        return tuple(r for r in self.rows if r.breaks)

    @property
    def breaks_limit(self) -> bool:
        return bool(self.breaking)

    @property
    def points(self) -> tuple[int, ...]:
        """Grid indices searched, in order."""
        return tuple(dict.fromkeys(r.grid_index for r in self.rows))

    @property
    def broken_points(self) -> tuple[int, ...]:
        """Grid indices with at least one breaking controlled case, in order."""
        return tuple(dict.fromkeys(r.grid_index for r in self.breaking))

    @property
    def controllers(self) -> tuple[str, ...]:
        """The controllers searched, in the order of the rows."""
        return tuple(dict.fromkeys(r.controller for r in self.rows))

    @property
    def worst_controlled(self) -> VerifyRow | None:
        """The controlled case with the highest peak (the first on a tie); None without one."""
        rows = [r for r in self.rows if r.controlled]
        return max(rows, key=lambda r: r.peak_ltr) if rows else None

    def worst_at(self, grid_index: int, controller: str) -> VerifyRow | None:
        """The case of ``controller`` at ``grid_index`` with the highest peak over the speeds."""
        rows = [r for r in self.rows if r.grid_index == grid_index and r.controller == controller]
        return max(rows, key=lambda r: r.peak_ltr) if rows else None

    @property
    def plot_names(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(r.plot for r in self.rows))


def _num(x, what: str) -> float:
    if x is None:  # verify_json writes an infinite peak (a diverged loop) as null
        return math.inf
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise VerifyJsonError(f"{what} is not a number")
    return float(x)


def _row(c: Mapping, i: int) -> VerifyRow:
    try:
        ds = c["design_set"]
        return VerifyRow(
            grid_index=int(c["grid_index"]), label=str(c["label"]),
            cg_height_m=_num(c["cg_height_m"], "cg_height_m"),
            roll_stiffness_nm_per_rad=_num(c["roll_stiffness_nm_per_rad"], "roll_stiffness_nm_per_rad"),
            roll_damping_nms_per_rad=_num(c["roll_damping_nms_per_rad"], "roll_damping_nms_per_rad"),
            speed_mps=_num(c["speed_mps"], "speed_mps"), controller=str(c["controller"]),
            gain=_num(c["gain"], "gain"), peak_ltr=_num(c["peak_ltr"], "peak_ltr"),
            t_peak_s=_num(c["t_peak_s"], "t_peak_s"), breaks_limit=bool(c["breaks_limit"]),
            found_by=str(c["found_by"]), design_peak_ltr=_num(ds["peak_ltr"], "design_set.peak_ltr"),
            design_maneuver=str(ds["maneuver"]), design_fraction=_num(ds["steering_fraction"], "steering_fraction"),
            plot=str(c["plot"]))
    except VerifyJsonError as e:
        raise VerifyJsonError(f"case {i}: {e}") from None
    except (KeyError, TypeError, ValueError) as e:
        raise VerifyJsonError(f"case {i} is malformed ({type(e).__name__}: {e})") from None


def load_verify_json(text: str | bytes, *, spec_sha256: str, plots: Mapping[str, bytes] | None = None,
                     tool_version: str = __version__) -> VerifySummary:
    """The summary of a verify.json, if it belongs to the design of ``spec_sha256``.

    Parameters
    ----------
    text : str or bytes
        The file's content (``verify.verify_json``).
    spec_sha256 : str
        The canonical spec hash of the design at hand (``Design.spec_sha256``): the run must be of
        exactly this spec.
    plots : mapping of file name to PNG bytes, optional
        The files beside verify.json; those a row names (and that are PNGs) are kept.
    tool_version : str
        The rolldesign version the run must have been made with (default: this one); a verify.json
        without a recorded version is accepted.

    Returns
    -------
    VerifySummary

    Raises
    ------
    VerifyJsonError
        Not JSON, not a verify report of this format, another spec hash or tool version, or a
        malformed case; the message is one line.
    """
    try:
        doc = json.loads(text.decode("utf-8-sig") if isinstance(text, bytes) else text)
    except UnicodeDecodeError:
        raise VerifyJsonError("not UTF-8 text") from None
    except json.JSONDecodeError as e:
        raise VerifyJsonError(f"not valid JSON ({e.msg}, line {e.lineno})") from None
    if not isinstance(doc, dict) or doc.get("format") != VERIFY_FORMAT:
        raise VerifyJsonError(f"not a {VERIFY_FORMAT!r}")
    try:
        spec = doc["spec"]
        sha = spec["sha256"]
        version = (doc.get("tool") or {}).get("version")
    except (KeyError, TypeError, AttributeError):
        raise VerifyJsonError("no spec.sha256") from None
    if sha != spec_sha256:
        raise VerifyJsonError(f"made for another version of the spec (SHA-256 {str(sha)[:12]}..., "
                              f"the spec's is {spec_sha256[:12]}...)")
    if version is not None and version != tool_version:
        raise VerifyJsonError(f"made by rolldesign {version}, this is {tool_version}")
    cases = doc.get("cases")
    if not isinstance(cases, list) or not cases:
        raise VerifyJsonError("no cases")
    rows = tuple(_row(c, i) for i, c in enumerate(cases))
    try:
        limits = doc["limits"]
        ltr_limit = _num(doc["ltr_limit"], "ltr_limit")
        angle = _num(limits["max_steering_wheel_angle_deg"], "max_steering_wheel_angle_deg")
        rate = _num(limits["max_steering_wheel_rate_degps"], "max_steering_wheel_rate_degps")
        warnings = tuple(str(w) for w in doc.get("warnings", ()))
        name = str(spec["name"])
    except (KeyError, TypeError) as e:
        raise VerifyJsonError(f"malformed ({type(e).__name__}: {e})") from None
    wanted = dict.fromkeys(r.plot for r in rows)
    kept = tuple(sorted((n, bytes(plots[n])) for n in wanted
                        if plots is not None and n in plots and bytes(plots[n]).startswith(_PNG)))
    return VerifySummary(spec_name=name, spec_sha256=sha, tool_version=version or tool_version, ltr_limit=ltr_limit,
                         max_steering_wheel_angle_deg=angle, max_steering_wheel_rate_degps=rate, rows=rows,
                         warnings=warnings, plots=kept)


def verify_summary(result) -> VerifySummary:
    """The summary of a fresh ``verify.VerifyResult``: its verify.json text (``verify.verify_files``,
    the plots too) read back by ``load_verify_json``, the path of a reused file."""
    from rolldesign.analysis.verify import verify_files

    return summary_of_files(verify_files(result), spec_name=result.spec_name, spec_sha256=result.spec_sha256)


def summary_of_files(files: Mapping[str, str | bytes], *, spec_name: str, spec_sha256: str) -> VerifySummary:
    """``load_verify_json`` of ``files`` as ``verify.verify_files`` gives them (``N/verify.json``
    and ``N/<plot>.png``)."""
    prefix = f"{spec_name}/"
    plots = {rel[len(prefix):]: data for rel, data in files.items()
             if rel.startswith(prefix) and rel.endswith(".png") and isinstance(data, bytes)}
    return load_verify_json(files[f"{prefix}verify.json"], spec_sha256=spec_sha256, plots=plots)
