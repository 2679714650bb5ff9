"""The command line (the only module that talks to the terminal): typer commands parse
arguments, call one library function each, and map RolldesignError to a message and exit code.

Exit codes: 0 ok; 1 `check` found stale/missing artifacts (or `verify` found a violation);
2 bad input (SpecError); 3 no trustworthy design (DesignError); 70 internal error (a bug).
Heavy libraries are imported inside the commands that need them, so `--help` starts fast.
"""

from __future__ import annotations

import dataclasses
import shlex
import os
import signal
import sys
import warnings
from pathlib import Path
from typing import List, Optional

import typer
from typer.core import TyperGroup

from rolldesign import __version__
from rolldesign.errors import Problem, RolldesignError, SpecError

CONTEXT = {"help_option_names": ["-h", "--help"]}

# `rolldesign --help` lists the commands in the order of the workflow, then the rest.
WORKFLOW = ("init", "validate", "synth", "check", "simulate", "verify", "harden", "report", "diff", "schema")


class _WorkflowGroup(TyperGroup):
    def list_commands(self, ctx) -> list[str]:
        names = list(super().list_commands(ctx))
        return [n for n in WORKFLOW if n in names] + [n for n in names if n not in WORKFLOW]


app = typer.Typer(
    name="rolldesign",
    cls=_WorkflowGroup,
    help=(
        "Control-design compiler for rollover prevention by differential braking.\n\n"
        "A YAML vehicle spec goes in; a C header, a JSON gain table and an A2L file come out under generated/.\n\n"
        "\b\nExamples, one per command in the order of the workflow (COMMAND -h: more):\n"
        "  rolldesign init specs/my_car.yaml        # a commented spec to edit\n"
        "  rolldesign validate specs/my_car.yaml    # every problem: file:line: key\n"
        "  rolldesign synth specs/my_car.yaml       # design -> generated/my_car/\n"
        "  rolldesign check                         # CI: artifacts up to date?\n"
        "  rolldesign simulate specs/my_car.yaml -m elk   # closed loop -> build/\n"
        "  rolldesign verify specs/my_car.yaml      # worst steering input (minutes)\n"
        "  rolldesign harden specs/my_car.yaml      # design against verify's inputs\n"
        "  rolldesign report specs/my_car.yaml      # one HTML page -> build/\n"
        "  rolldesign diff specs/my_car.yaml specs/my_car_heavy.yaml   # per point\n"
        "  rolldesign schema --out specs/rolldesign.schema.json  # editor support\n\n"
        "Shell completion: rolldesign --install-completion (or --show-completion to see the script)."
    ),
    context_settings=CONTEXT,
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


class _State:
    debug = False
    quiet = False


def _version(value: bool) -> None:
    if value:
        typer.echo(f"rolldesign {__version__}")
        raise typer.Exit(0)


@app.callback()
def _main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks for errors."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print only errors."),
) -> None:
    _State.debug = debug
    _State.quiet = quiet


def _info(msg: str) -> None:
    if not _State.quiet:
        typer.echo(msg)


def _fail(exc: RolldesignError) -> "typer.Exit":
    typer.echo(exc.format(), err=True)
    return typer.Exit(exc.exit_code)


def _spec_paths(specs: Optional[List[Path]]) -> list[Path]:
    if specs:
        return list(specs)
    found = sorted(Path("specs").glob("*.yaml"))
    if not found:
        raise SpecError("no SPEC given and no specs/*.yaml in the current directory")
    return found


def _run(fn):
    """Run a command body, mapping expected errors to exit codes (no traceback unless --debug)."""
    try:
        with warnings.catch_warnings():
            if not _State.debug:  # numpy/cvxpy RuntimeWarnings are for --debug, never before an `error:` line
                warnings.simplefilter("ignore", RuntimeWarning)
            return fn()
    except RolldesignError as exc:
        if _State.debug:
            raise
        raise _fail(exc)
    except (typer.Exit, typer.Abort, KeyboardInterrupt):
        raise
    except Exception as exc:  # a bug: say so, briefly, unless --debug
        if _State.debug:
            raise
        typer.echo(f"internal error: {type(exc).__name__}: {exc} (run with --debug for a traceback)", err=True)
        raise typer.Exit(70)


def _warning_lines(problem: Problem) -> list[str]:
    """``warning: FILE:LINE: KEY: message`` (an error's location, prefixed ``warning:``), wrapped
    to _WIDTH columns as synth's warnings are."""
    return _wrap("warning: " + problem.format().removeprefix("error: "))


def _load_all(paths: list[Path]):
    """Load every spec, reporting the problems of all of them at once; the plausibility warnings
    of the specs that load (a unit mistake, ``LoadedSpec.warnings``) go to stderr first."""
    from rolldesign.spec.loader import load_spec

    loaded, problems = [], []
    for p in paths:
        try:
            loaded.append(load_spec(p))
        except SpecError as exc:
            problems.extend(exc.problems)
    for ls in loaded:
        for w in ls.warnings:
            for line in _warning_lines(w):
                typer.echo(line, err=True)
    if problems:
        raise SpecError(problems)
    names: dict[str, tuple[str, str]] = {}
    for ls in loaded:
        # Macros are upper-cased and object names lower-cased: 'Car' and 'car' would collide in
        # one firmware image (and on case-insensitive file systems).
        key = ls.spec.name.upper()
        if key in names:
            other_name, other_file = names[key]
            raise SpecError(
                f"specs {other_file} ({other_name!r}) and {ls.source_name} ({ls.spec.name!r}) have names "
                "that collide once upper-cased: their artifacts and C symbols would overwrite each other"
            )
        names[key] = (ls.spec.name, ls.source_name)
    return loaded


def _locate(exc: RolldesignError, ls) -> None:
    """Design stages know the spec, not its file: name it (several specs may be built), and the
    line of a key path they name."""
    from rolldesign.spec.checks import line_of

    exc.problems = tuple(p if p.file else dataclasses.replace(
        p, file=ls.source_name, line=p.line or (line_of(ls.lines, p.path) if p.path else None))
        for p in exc.problems)


# From this many grid points on, a design takes minutes on a 2-core machine (4096 points: about
# 2 min): its progress is shown (a bar on a terminal, heartbeat lines on stderr off one).
_LARGE_GRID = 256


def _design_located(ls):
    """``design.design`` of a loaded spec, its errors located in the spec's file; a large grid's
    progress on stderr."""
    from rolldesign.design.compose import design
    from rolldesign.spec.grid import grid_points

    try:
        n = len(grid_points(ls.spec))
        if n < _LARGE_GRID or _State.quiet or ls.spec.design is None:
            return design(ls.spec, source_name=ls.source_name)
        with _Progress(f"{ls.spec.name}: design", stderr=True) as prog:
            if prog is not None:
                return design(ls.spec, source_name=ls.source_name, progress=lambda _s, done, total: prog(done, total))
            return design(ls.spec, source_name=ls.source_name, progress=_DesignHeartbeat(ls.spec, n))
    except RolldesignError as exc:
        _locate_design_error(exc, ls)
        raise


def _locate_design_error(exc: RolldesignError, ls) -> None:
    """A design's error located in its spec's file, the spec's implausible values named first."""
    _locate(exc, ls)
    if ls.warnings:
        # A unit mistake (a 2.2 kg car) makes the design fail in its own terms (an RK4 time
        # step, a gain): name the implausible values first, as the likely cause.
        exc.problems = tuple(dataclasses.replace(w, message="implausible (the warning above), most likely the "
                                                            "cause of the design's failure below")
                             for w in ls.warnings) + exc.problems


class _DesignHeartbeat:
    """A large design's progress off a terminal: what it will do up front (an estimate in work, not
    in time), then a line on stderr per halving and per stage (``gains.tune_gains``'s progress)."""

    def __init__(self, spec, n_points: int):
        import math
        import time

        d = spec.design
        self.clock = time.monotonic
        self.t0 = self.clock()
        self.name = spec.name
        self.last: tuple[str, int] | None = None
        scen = len(d.maneuvers) * len(d.steering_fractions) * len(d.speeds_mps)
        steps = math.ceil(d.duration_s / d.time_step_s)
        typer.echo(f"design: {spec.name}: {n_points} grid points x {scen} design scenario(s) x {steps} steps per "
                   "simulation; all points bisect together (one batched simulation per halving), then the "
                   "certified L1 bound of each point", err=True)

    def __call__(self, stage: str, done: int, total: int) -> None:
        if (stage, done) == self.last:
            return
        self.last = (stage, done)
        typer.echo(f"design: {self.name}: {stage} {done}/{total} ({_duration_text(self.clock() - self.t0)} elapsed)",
                   err=True)


def _verify_located(d, ls):
    """``verify.run_verify`` of a design with its progress on stderr (a bar on a terminal, one
    heartbeat line per case off one, nothing under --quiet), its errors located in the spec's file."""
    from rolldesign.analysis.verify import run_verify

    try:
        with _Progress(f"{d.spec.name}: verify", stderr=True) as prog:
            if prog is not None:
                return run_verify(d, progress=lambda done, total, what: prog(done, total))
            if _State.quiet:
                return run_verify(d)
            beat = _Heartbeat(d)
            return run_verify(d, progress=beat.progress, on_case=beat.on_case)
    except RolldesignError as exc:
        _locate(exc, ls)
        raise


def _build(paths: list[Path], *, where=None):
    """``({relative path: text}, {unit N: NoiseModel}, [(LoadedSpec, Design)])`` of every spec;
    ``where`` (a ``fleet.Where``): each spec designed on a dask worker (the same designs)."""
    from rolldesign.emit import emit_all
    from rolldesign.emit.noise import noise_model

    files: dict[str, str] = {}
    models = {}
    designs = []
    loaded = _load_all(paths)
    remote = None
    if where is not None:
        from rolldesign.analysis.fleet import ToDesign, design_fleet

        try:
            remote = design_fleet([ToDesign(spec=ls.spec, source_name=ls.source_name) for ls in loaded], where)
        except RolldesignError as exc:
            _fleet_error(exc, loaded)
            raise
    for k, ls in enumerate(loaded):
        d = _design_located(ls) if remote is None else remote[k]
        files.update(emit_all(d))
        models[d.spec.name] = noise_model(d)
        designs.append((ls, d))
    return files, models, designs


_WIDTH = 100  # the synth summary fits 100 columns


def _wrap(text: str) -> list[str]:
    """``text`` in lines of at most _WIDTH columns (longer words kept whole), continued indented."""
    import textwrap

    return textwrap.wrap(text, _WIDTH, subsequent_indent="  ", break_long_words=False, break_on_hyphens=False)


def _varying_axes(axes) -> tuple[str, ...]:
    """``("h",)`` and whichever of k and c has several values on the grid ``(hs, ks, cs)``."""
    return ("h",) + tuple(n for n, a in (("k", axes[1]), ("c", axes[2])) if len(a) > 1)


def _point_text(h: float, k: float, c: float, varying: tuple[str, ...]) -> str:
    """A grid point by the axes that vary (h always): ``h=0.85`` or ``h=0.85 k=36000``."""
    return " ".join(f"{n}={v:g}" for n, v in (("h", h), ("k", k), ("c", c)) if n in varying)


def _row_point(r, s) -> str:
    return _point_text(r.cg_height_m, r.roll_stiffness_nm_per_rad, r.roll_damping_nms_per_rad, s.varying_axes)


_MAX_TABLE_ROWS = 48  # a larger grid's synth table shows one row per CG height


def _gain_table(s) -> list[str]:
    """The lines of a ``summary.SynthSummary``'s gain table and verdict (fits _WIDTH columns)."""
    if not s.rows:
        return [f"{s.spec_name}: no `design` section, so no proportional gains to tabulate"]
    rows = s.rows
    condensed = ""
    if len(rows) > _MAX_TABLE_ROWS:
        # A large grid: per CG height, its tightest point (infeasible first, then the least margin);
        # the JSON holds every point.
        by_h: dict[float, object] = {}
        for r in rows:
            b = by_h.get(r.cg_height_m)
            if b is None or (not r.feasible, -r.margin) > (not b.feasible, -b.margin):
                by_h[r.cg_height_m] = r
        rows = [by_h[h] for h in sorted(by_h)]
        condensed = (f" ({len(s.rows)} grid points: per CG height the point with the least margin; "
                     "the JSON has every point)")

    def aligned(values) -> list[str]:  # one number of decimals per column: 0.50, 0.55, ...
        places = max((len(f"{v:g}".partition(".")[2]) for v in values), default=0)
        return [f"{v:.{places}f}" for v in values]

    cols = [("h m", aligned([r.cg_height_m for r in rows]), ">")]
    if "k" in s.varying_axes:
        cols.append(("k", aligned([r.roll_stiffness_nm_per_rad for r in rows]), ">"))
    if "c" in s.varying_axes:
        cols.append(("c", aligned([r.roll_damping_nms_per_rad for r in rows]), ">"))
    cols += [("K", [f"{r.gain:.1f}" for r in rows], ">"),
             ("maneuver", [r.maneuver for r in rows], "<"),  # + " x<fraction>" below
             ("v m/s", [f"{r.speed_mps:g}" for r in rows], ">"),
             ("peak |LTR|", [f"{r.peak_ltr:.4f}" for r in rows], ">")]
    if s.criterion == "certified":
        cols.append(("certified", [f"{r.certified_peak_ltr:.4f}" for r in rows], ">"))
    cols += [("margin", [f"{r.margin:.4f}" for r in rows], ">"),
             ("margin %", [f"{r.margin_pct:.2f}" for r in rows], ">"),
             ("peak brake kN", ["-" if r.peak_brake_force_n != r.peak_brake_force_n else
                                f"{r.peak_brake_force_n / 1000:.2f}" for r in rows], ">")]
    flags = [", ".join(f for f in ("INFEASIBLE" if not r.feasible else "at limit" if r.at_limit else "",
                                   "brake > F_max" if r.over_brake_capacity else "") if f) for r in rows]
    if any(flags):
        cols.append(("note", flags, "<"))
    m = [h for h, _, _ in cols].index("maneuver")
    fracs = [f" x{r.steering_fraction:g}" for r in rows]
    widths = [max(len(h), *(len(v) for v in vals)) for h, vals, _ in cols]
    widths[m] = max(len("maneuver"), *(len(v) + len(f) for v, f in zip(cols[m][1], fracs)))
    # Long maneuver names (a hardened corpus): cut to fit, the rest of the row stays.
    over = sum(widths) + 2 * (len(cols) - 1) - _WIDTH
    names = cols[m][1]
    if over > 0:
        widths[m] = max(len("maneuver"), widths[m] - over)
        names = [v if len(v) + len(f) <= widths[m] else v[: max(1, widths[m] - len(f) - 3)] + "..."
                 for v, f in zip(names, fracs)]
    cols[m] = ("maneuver", [v + f for v, f in zip(names, fracs)], "<")

    def line(cells) -> str:
        return "  ".join(f"{c:{a}{w}}" for c, (_, _, a), w in zip(cells, cols, widths)).rstrip()

    sign = "physical sign" if s.gain_sign == "physical" else "paper sign: the artifacts carry -K"
    units = "".join(u for a, u in (("k", ", k in N m/rad"), ("c", ", c in N m s/rad")) if a in s.varying_axes)
    out = _wrap(f"{s.spec_name}: K in N per m/s^2 ({sign}){units}; the design set's binding scenario "
                "(maneuver x steering fraction, entry speed), its peak |LTR|, the margin to "
                f"limits.ltr_limit = {s.ltr_limit:g}, its peak brake force |u| (the tyres give F_max = "
                f"mu m g / 2 = {s.brake_capacity_n / 1000:.2f} kN){condensed}")
    out += [line([h for h, _, _ in cols]), line(["-" * w for w in widths])]
    out += [line([vals[i] for _, vals, _ in cols]) for i in range(len(rows))]
    n = len(rows)
    every = "its grid point" if n == 1 else f"all {n} grid points"
    t = s.tightest
    if s.infeasible:
        bad = s.infeasible
        verdict = (f"verdict: no gain holds the design set at {len(bad)} of {n} grid point(s) "
                   f"({', '.join(_row_point(r, s) for r in bad[:4])}{', ...' if len(bad) > 4 else ''}); "
                   "emitted anyway (design.on_infeasible: emit)")
    elif s.at_limit:
        verdict = (f"verdict: the design set holds at {every}, with no margin (smallest {t.margin:.4f}, "
                   f"{t.margin_pct:.2f} %, at {_row_point(t, s)}): an input outside it will likely break the limit")
    else:
        verdict = (f"verdict: the design set holds at {every}, smallest margin {t.margin:.4f} "
                   f"({t.margin_pct:.2f} %) at {_row_point(t, s)}; `rolldesign verify` searches beyond it")
    return out + _wrap(verdict)


def _summary_warnings(s, source: str) -> list[str]:
    """The ``warning: SOURCE: ...`` messages of a ``summary.SynthSummary``, each wrapped to _WIDTH."""
    import math
    import textwrap

    from rolldesign.analysis.summary import ZERO_MARGIN

    msgs = []
    n = len(s.rows)
    if s.infeasible:
        bad = s.infeasible
        pts = (", ".join(f"{_row_point(r, s)} peak {r.peak_ltr:.4f}" for r in bad[:4])
               + (", ..." if len(bad) > 4 else ""))
        target = (f"limits.ltr_limit = {s.ltr_limit:g}" if s.ltr_margin == 0 else
                  f"limits.ltr_limit x (1 - design.ltr_margin) = {s.ltr_limit * (1 - s.ltr_margin):g}")
        msgs.append(f"{len(bad)} of {n} grid point(s) emitted infeasible under design.on_infeasible: emit ({pts}): "
                    f"no gain up to design.bisection.gain_max = {s.gain_max:g} keeps the design set within {target} "
                    "there; the artifacts carry that gain with feasible: false (the remedies, ranked: below, "
                    "and in the JSON's gains.warnings)")
    if s.over_brake_capacity:
        over = s.over_brake_capacity
        top = max(over, key=lambda r: r.peak_brake_force_n)
        pts = (", ".join(f"{_row_point(r, s)} {r.peak_brake_force_n / 1000:.2f} kN" for r in over[:4])
               + (", ..." if len(over) > 4 else ""))
        cap = s.brake_capacity_n
        if s.max_brake_force_n is None:
            fix = (f"set controller.max_brake_force_n (e.g. {math.floor(cap):d}) to design with the limit (the gains "
                   "now assume an unlimited actuator)")
        else:
            fix = (f"controller.max_brake_force_n = {s.max_brake_force_n:g} N is above F_max: lower it (e.g. to "
                   f"{math.floor(cap):d}) to design with the tyres' limit")
        ratio = top.peak_brake_force_n / cap
        above = f"{ratio:.1f} x" if ratio >= 2 else f"{100 * (ratio - 1):.1f} % above"
        msgs.append(f"the design set needs more differential brake force than the tyres can give at {len(over)} of "
                    f"{n} grid point(s) ({pts}; the binding scenario's peak |u| at the gain): up to "
                    f"{top.peak_brake_force_n:.0f} N at {_row_point(top, s)}, {above} F_max = mu m g / 2 = "
                    f"{s.tyre_road_friction:g} x {s.mass_kg:g} x {s.gravity_mps2:g} / 2 = {cap:.0f} N "
                    f"(vehicle.tyre_road_friction = {s.tyre_road_friction:g}); {fix}, or raise "
                    "vehicle.tyre_road_friction if the road grips more")
    if s.unused_maneuvers:
        many = len(s.unused_maneuvers) > 1
        names = ", ".join(f"'{m}'" for m in s.unused_maneuvers)
        msgs.append(f"maneuver{'s' if many else ''} {names} of `maneuvers` {'are' if many else 'is'} not in "
                    f"design.maneuvers: the gains are not designed for {'them' if many else 'it'}; check with "
                    f"`rolldesign simulate {shlex.quote(source)} -m {s.unused_maneuvers[0]}` or add "
                    f"{'them' if many else 'it'} to design.maneuvers")
    if s.at_limit:
        tight = s.at_limit
        t = min(tight, key=lambda r: r.margin)
        where = f"at all {n} grid points" if len(tight) == n else f"at {len(tight)} of {n} grid points"
        msgs.append(f"the design set sits at limits.ltr_limit = {s.ltr_limit:g} {where} (margin below "
                    f"{ZERO_MARGIN:.1%}, smallest {t.margin:.4f} at {_row_point(t, s)}): `rolldesign verify "
                    f"{shlex.quote(source)}` will likely find a steering input that breaks it; design.ltr_margin "
                    "(e.g. 0.01) designs with headroom")
    lines = [line for msg in msgs for line in _wrap(f"warning: {source}: {msg}")]
    # Each infeasible point's message and its ranked remedies, under its own `warning: FILE:`.
    shown = [r for r in s.infeasible if r.diagnosis]
    for r in shown[:4]:
        lines += _wrap(f"warning: {source}: {r.diagnosis[0]}")
        for item in r.diagnosis[1:]:
            indent = " " * (len(item) - len(item.lstrip()))
            lines += textwrap.wrap(item, _WIDTH, subsequent_indent=indent + "   ", break_long_words=False,
                                   break_on_hyphens=False)
    if len(shown) > 4:
        lines.append(f"warning: {source}: ... and {len(shown) - 4} more infeasible grid point(s): their remedies are "
                     "in the JSON's gains.warnings")
    return lines


def _workers_option(help_text: str):
    """``--workers N``: a local dask cluster of N processes (rolldesign.analysis.fleet)."""
    return typer.Option(None, "--workers", min=1, max=1024, help=help_text)


def _scheduler_option(help_text: str):
    """``--scheduler ADDRESS``: the workers of an existing dask scheduler."""
    return typer.Option(None, "--scheduler", metavar="ADDRESS", help=help_text)


# verify's and harden's: the unit of work is a case.
_CASES_ON_WORKERS = ("Run the cases (spec, grid point, speed, controller) on a local dask cluster of N processes "
                     "(default: in this process). Same results.",
                     "Run the cases on the workers of an existing dask scheduler (tcp://host:8786). Same results.")


def _one_place(command: str, workers: int | None, scheduler: str | None) -> None:
    if workers is not None and scheduler is not None:
        raise SpecError(f"{command}: give --workers N or --scheduler ADDRESS, not both")


@app.command(context_settings=CONTEXT)
def synth(
    specs: Optional[List[Path]] = typer.Argument(None, readable=False, help="Spec files (default: every specs/*.yaml)."),
    out: Path = typer.Option(Path("generated"), "--out", "-o", readable=False, help="Output directory."),
    workers: Optional[int] = _workers_option("Design the specs on a local dask cluster of N processes, one spec "
                                             "per task (default: in this process). Same files."),
    scheduler: Optional[str] = _scheduler_option("Design the specs on the workers of an existing dask scheduler "
                                                 "(tcp://host:8786). Same files."),
) -> None:
    """Design the controllers and write N/N.h, N/N.c, N/N.json and N/N.a2l under --out for each spec N.

    (N/N.c holds the tables; with output.c_layout: header_only they are in N/N.h and there is no N/N.c.)

    Nothing is written unless every spec validates and designs. Then, per spec, a table of the
    gains (K, the binding scenario of the design set, its peak |LTR| and the margin to
    limits.ltr_limit) and a verdict; warnings on stderr (an infeasible point emitted, a maneuver
    outside the design set, no margin). --quiet keeps the warnings only.

    Examples:

      rolldesign synth

      rolldesign synth specs/mmst_table2.yaml --out build/generated
    """

    def body():
        from rolldesign.analysis.summary import synth_summary
        from rolldesign.artifacts import read_existing, write_artifacts
        from rolldesign.emit.golden import unit_within_noise

        _one_place("synth", workers, scheduler)
        where = None
        if workers is not None or scheduler is not None:
            from rolldesign.analysis.fleet import Where

            where = Where(workers=workers, scheduler=scheduler)
        files, models, designs = _build(_spec_paths(specs), where=where)
        # A unit whose files on disk mean the same (differ only by floating-point noise: another
        # CPU's BLAS kernels) is left as it is, so regenerating elsewhere makes no git diff.
        on_disk = read_existing(files, out)
        kept = unit_within_noise(files, on_disk, models.__getitem__)
        to_write = {rel: (on_disk[rel] if rel.split("/")[0] in kept else text) for rel, text in files.items()}
        written = write_artifacts(to_write, out)
        for rel in sorted(files):
            if rel.split("/")[0] in kept and on_disk[rel] != files[rel]:
                state = "unchanged (same within floating-point noise)"
            else:
                state = "wrote" if (out / rel).resolve() in {w.resolve() for w in written} else "unchanged"
            _info(f"{state} {out / rel}")
        for ls, d in designs:
            summary = synth_summary(d)
            _info("")
            for line in _gain_table(summary):
                _info(line)
            for line in _summary_warnings(summary, ls.source_name):
                typer.echo(line, err=True)

    _run(body)


@app.command(context_settings=CONTEXT)
def check(
    specs: Optional[List[Path]] = typer.Argument(None, readable=False, help="Spec files (default: every specs/*.yaml)."),
    out: Path = typer.Option(Path("generated"), "--out", "-o", readable=False, help="Directory holding the committed artifacts."),
    exact: bool = typer.Option(False, "--exact", help="Compare byte for byte (no noise allowance)."),
    rtol: Optional[float] = typer.Option(None, "--rtol", min=0.0,
                                         help="Override: every float may differ by this relative tolerance."),
) -> None:
    """Rebuild in memory and compare with the artifacts on disk (for CI), by meaning.

    Same structure (keys, strings, integers, C text, symbols, comments) and every number within
    its floating-point noise allowance (docs/golden.md): passes on any CPU, fails on any change
    of meaning. Exit 0 if up to date, 1 naming what moved (and a diff), 2 on bad input.

    Examples:

      rolldesign check

      rolldesign check --exact

      rolldesign check specs/mmst_table2.yaml --rtol 1e-6
    """

    def body():
        from rolldesign.artifacts import check_artifacts
        from rolldesign.emit.golden import compare

        if exact and rtol is not None:
            raise SpecError("--exact and --rtol contradict each other: give one")
        paths = _spec_paths(specs)
        files, models, _ = _build(paths)

        def judge(rel: str, on_disk: str, expected: str) -> str | None:
            c = compare(rel, on_disk, expected, models.get(rel.split("/")[0]), rtol=rtol)
            if c.same:
                return None
            lines = [c.structure] if c.structure else []
            lines += [m.text() for m in c.moved[:20]]
            if len(c.moved) > 20:
                lines.append(f"... and {len(c.moved) - 20} more numbers beyond their allowance")
            lines.append(f"({c.within} numbers differ within their allowance)")
            return "\n  " + "\n  ".join(lines)

        stale = check_artifacts(files, out, judge=None if exact else judge)
        if not stale:
            how = "byte for byte" if exact else ("within --rtol" if rtol is not None else "within floating-point noise")
            _info(f"ok: {len(files)} artifacts under {out} are up to date ({how})")
            return
        for s in stale:
            typer.echo(f"stale: {out / s.rel} ({s.reason})", err=True)
            if s.diff:
                typer.echo(s.diff, err=True)
        # The same specs (none: synth finds the same specs/*.yaml) and --out, quoted for a shell.
        words = ["rolldesign", "synth", *(str(p) for p in specs or ())]
        if str(out) != "generated":
            words += ["--out", str(out)]
        typer.echo(f"{len(stale)} of {len(files)} artifacts stale; regenerate with: {shlex.join(words)}", err=True)
        raise typer.Exit(1)

    _run(body)


def _tradeoff_table(rows, name: str, unit: str) -> list[str]:
    """The threshold trade-off of ``harden`` (``harden.TradeoffRow``) as text lines."""
    import math

    def num(x: float, fmt: str) -> str:
        return "-" if math.isnan(x) else format(x, fmt)

    head = (f"{name}{unit.replace(' ', ' ') if unit else ''}", "h m", "K", "verify peak", "drive braking s",
            "elk impulse N s", "")
    cells = [(f"{r.threshold:g}", num(r.cg_height_m, ".2f"), num(r.gain, ".1f"), num(r.verify_peak, ".4f"),
              num(r.drive_braking_s, ".3f"), num(r.elk_impulse_ns, ".0f"), r.status) for r in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) if cells else len(h) for i, h in enumerate(head)]
    fmt = lambda cs: "  ".join(c.rjust(w) if i < 6 else c for i, (c, w) in enumerate(zip(cs, widths))).rstrip()
    return (["harden: the threshold trade-off (K the adaptive gain; drive braking: time braking in the ordinary "
             "drive, a 0.2 Hz sine of 20 deg at the wheel for 20 s; elk impulse: brake impulse on the elk test):"]
            + [fmt(head)] + [fmt(c) for c in cells])


@app.command(context_settings=CONTEXT)
def harden(
    specs: List[Path] = typer.Argument(..., readable=False,
                                       help="The specs to harden (each must have a design section)."),
    rounds: int = typer.Option(6, "--rounds", min=1, max=100, help="At most this many verify rounds."),
    threshold_step: Optional[float] = typer.Option(
        None, "--threshold-step", min=0.0,
        help="Threshold co-design: lower the activation law's threshold by this step (m/s^2 for "
             "activation_threshold_mps2, LTR units for roll_ltr's on_level) while a point has no feasible gain."),
    name: Optional[str] = typer.Option(None, "--name", help="Name of the hardened spec (default: NAME_hardened; "
                                                            "one SPEC only)."),
    margin: Optional[float] = typer.Option(
        None, "--margin", min=0.0, max=0.2,
        help="design.ltr_margin of the hardened spec: hold the corpus at ltr_limit x (1 - margin)."),
    workers: Optional[int] = _workers_option(_CASES_ON_WORKERS[0]),
    scheduler: Optional[str] = _scheduler_option(_CASES_ON_WORKERS[1]),
) -> None:
    """Design, verify, add every breaking input to the design set, bisect again, until verify finds
    no input above the LTR limit (exit 0) or --rounds pass (exit 3).

    Writes SPECDIR/NAME.yaml (the hardened spec, NAME = <spec name>_hardened) and its corpus of
    recorded inputs SPECDIR/NAME.corpus-<hash>/, the corpus first, so that a kill at any moment
    leaves the old pair or the new one. `rolldesign synth SPECDIR/NAME.yaml` then designs the
    hardened gains with no optimizer. With --workers or --scheduler each round's verify runs its
    cases as dask tasks (the cluster opened once for all rounds); the files are byte for byte the
    same. Several specs are hardened one after the other (on one cluster), and written once all
    are hardened: if one fails, nothing is written. Exit 2 on bad input (or an unreachable
    scheduler).

    Examples:

      rolldesign harden specs/mmst_table2.yaml --threshold-step 0.5

      rolldesign harden specs/car_*.yaml --threshold-step 0.5 --workers 2
    """

    def body():
        from rolldesign.design.harden import harden as run_harden

        _one_place("harden", workers, scheduler)
        if name is not None and len(specs) > 1:
            raise SpecError(f"harden: --name names one hardened spec, and {len(specs)} specs are given; "
                            "harden them one at a time to name each, or leave the default NAME_hardened")
        loaded = _load_all(list(specs))
        from rolldesign.spec.checks import name_problems

        new_names = []
        for ls in loaded:
            new_name = name or f"{ls.spec.name}_hardened"
            problems = name_problems(new_name)
            if problems:
                raise SpecError(f"the hardened spec's name: {problems[0]}; give another with --name")
            new_names.append(new_name)
        outputs = [p.parent.resolve() / f"{n}.yaml" for p, n in zip(specs, new_names)]
        inputs = {p.resolve() for p in specs}
        for p, out in zip(specs, outputs):
            # (Over itself is fine: a hardened spec hardened again under its own name.)
            if out in inputs and out != p.resolve():
                raise SpecError(f"harden: the hardened spec of {p} would be written over the spec {out.name} given "
                                "beside it; harden them one at a time")

        from rolldesign.design.harden import law_threshold
        from contextlib import nullcontext

        from rolldesign.analysis.fleet import ClusterError

        fleet = nullcontext(None)
        if workers is not None or scheduler is not None:
            from rolldesign.analysis.fleet import Fleet, Where

            fleet = Fleet(Where(workers=workers, scheduler=scheduler))
        def harden_one(spec, ls, new_name, cluster):
            _, unit, key = law_threshold(ls.spec)
            who = f"{ls.spec.name}: " if len(loaded) > 1 else ""

            def report(rnd):
                gains = ", ".join(f"{g:.1f}" for g in rnd.gains)
                _info(f"harden: {who}round {rnd.round}: {key.rsplit('.', 1)[-1]} {rnd.threshold:g}{unit}"
                      f"{' (lowered)' if rnd.lowered_threshold else ''}, {len(rnd.broken)} case(s) broken, "
                      f"worst peak |LTR| {rnd.worst_peak:.4f}, gains [{gains}]")

            description = f"{ls.spec.description} Hardened by rolldesign harden from {spec.name}.".strip()
            try:
                res = run_harden(ls.spec, source_name=ls.source_name, rounds=rounds, corpus_dir=f"{new_name}.corpus",
                                 threshold_step=threshold_step, margin=margin, name=new_name, description=description,
                                 run_verify=(lambda d: _verify_located(d, ls)) if cluster is None else
                                 (lambda d: _verify_on_fleet(cluster, d)),
                                 progress=report)
            except ClusterError:
                raise  # (the cluster's, not the spec's: no file to name)
            except RolldesignError as exc:
                _locate(exc, ls)
                raise
            table = _tradeoff_table(res.tradeoff, key.rsplit(".", 1)[-1], unit)
            for line in table:
                _info(f"{who}{line}" if who else line)
            return res, table, description, unit, key

        # One cluster for every round of every spec (a local cluster's start and its workers'
        # first case cost seconds), closed before anything is written, and on any error or
        # interrupt. Every spec is hardened before any is written: a failure writes nothing.
        with fleet as cluster:
            hardened = [harden_one(p, ls, n, cluster) for p, ls, n in zip(specs, loaded, new_names)]
        for spec, ls, new_name, (res, table, description, unit, key) in zip(specs, loaded, new_names, hardened):
            _write_hardened(spec, new_name, res, table, description, unit, key, margin)

    _run(body)


def _write_hardened(spec: Path, new_name: str, res, table: list[str], description: str, unit: str, key: str,
                    margin: float | None) -> None:
    """Write one hardened spec beside ``spec``: its corpus first, then the YAML (each atomic), once
    it loads back as the verified design; the corpus directories it no longer names are removed."""
    import hashlib

    import yaml

    from rolldesign.artifacts import remove_units, write_artifacts
    from rolldesign.design.harden import law_threshold
    from rolldesign.errors import DesignError
    from rolldesign.spec.loader import load_spec_text
    from rolldesign.spec.schema import spec_sha256

    digest = hashlib.sha256("".join(f"{n}\n{t}" for n, t in sorted(res.corpus.items())).encode()).hexdigest()
    corpus_dir = f"{new_name}.corpus-{digest[:12]}"
    # The hardened YAML: the user's document, with the corpus, the threshold and the name.
    doc = yaml.safe_load(spec.read_text(encoding="utf-8"))
    doc["name"] = new_name
    doc["description"] = description
    ctl = doc.setdefault("controller", {})
    if res.spec.controller.activation.law == "roll_ltr":
        act = res.spec.controller.activation
        ctl["activation"] = {**ctl.get("activation", {}), "on_level": act.on_level, "off_level": act.off_level}
    else:
        ctl["activation_threshold_mps2"] = res.spec.controller.activation_threshold_mps2
    doc.setdefault("maneuvers", {})
    for n in res.corpus:
        doc["maneuvers"][n] = {"type": "recorded", "file": f"{corpus_dir}/{n}.csv"}
    doc["design"]["maneuvers"] = list(res.spec.design.maneuvers)
    if margin is not None:
        doc["design"]["ltr_margin"] = margin
    # The record of the verify that found nothing above the limit (not in the spec hash).
    doc["verification"] = res.verification.model_dump(mode="json")
    worst = max(c.peak_ltr for p in res.verification.points for c in p.cases)
    head = (f"# Generated by `rolldesign harden {spec.name}` (edit {spec.name} and run harden again).\n"
            f"# Verify found no input above limits.ltr_limit after {len(res.rounds)} round(s) (worst peak\n"
            f"# |LTR| {worst:.4f}, the verification section); {len(res.corpus)} new worst input(s) in {corpus_dir}/.\n")
    head += "".join(f"# {line}\n" for line in table)
    text = head + yaml.safe_dump(doc, sort_keys=False, allow_unicode=False, width=100)
    out_dir = spec.parent
    target = out_dir / f"{new_name}.yaml"
    keep = {str(m["file"]).split("/", 1)[0] for m in doc["maneuvers"].values()
            if isinstance(m, dict) and m.get("type") == "recorded" and "file" in m}
    old = sorted(p.name for p in out_dir.glob(f"{new_name}.corpus-*") if p.name != corpus_dir and p.name not in keep)
    fresh = res.corpus and not (out_dir / corpus_dir).exists()
    if res.corpus:
        write_artifacts({f"{corpus_dir}/{n}.csv": t for n, t in res.corpus.items()}, out_dir)
    try:
        # What will be written loads, carries a record that applies, and designs as hardened.
        check = load_spec_text(text.encode("utf-8"), str(target))
    except SpecError as exc:
        if fresh:
            remove_units(out_dir, [corpus_dir])
        raise DesignError("harden", "the hardened spec would not load back as hardened (nothing written): "
                                    + "; ".join(p.message for p in exc.problems)) from None
    if check.spec.verification is None or spec_sha256(check.spec) != res.verification.spec_sha256:
        if fresh:
            remove_units(out_dir, [corpus_dir])
        raise DesignError("harden", "the hardened spec would not reproduce the verified design (its hash differs); "
                                    "nothing written")
    write_artifacts({target.name: text}, out_dir)
    remove_units(out_dir, old)  # the spec no longer names them
    _info(f"wrote {target} ({len(res.corpus)} recorded input(s) in {out_dir / corpus_dir if res.corpus else 'no new corpus'}); "
          f"{key} {law_threshold(res.spec)[0]:g}{unit}; worst verified peak |LTR| {worst:.4f}; "
          f"spec sha256 {check.sha256[:12]}")
    _info(f"next: rolldesign synth {target}")


@app.command(context_settings=CONTEXT)
def validate(
    specs: List[Path] = typer.Argument(..., readable=False, help="Spec files to validate."),
) -> None:
    """Validate specs: exit 0 if valid, else 2 with every problem listed.

    Example:

      rolldesign validate specs/mmst_table2.yaml specs/lmi_bus.yaml
    """

    def body():
        for ls in _load_all(list(specs)):
            _info(f"ok: {ls.source_name} ({ls.spec.name})")

    _run(body)


@app.command(context_settings=CONTEXT)
def init(
    path: Path = typer.Argument(..., readable=False, help="Where to write the example spec."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing file."),
) -> None:
    """Write a commented example spec to edit.

    Example:

      rolldesign init specs/my_car.yaml && rolldesign validate specs/my_car.yaml
    """

    def body():
        from rolldesign.artifacts import write_artifacts
        from rolldesign.spec.loader import init_spec_text

        if path.exists() and not force:
            raise SpecError(f"{path}: already exists (use --force to overwrite)")
        text = init_spec_text()
        # Name the vehicle after the file (specs/my_car.yaml -> my_car) when that is a valid
        # name: the example's own name would collide with the bundled spec's artifacts.
        from rolldesign.spec.checks import name_problems

        stem = path.stem
        if not name_problems(stem):
            text = text.replace("\nname: mmst_table2\n", f"\nname: {stem}\n", 1)
        write_artifacts({path.name: text}, path.parent if str(path.parent) else Path("."))
        _info(f"wrote {path}; edit it, then: rolldesign validate {path}")

    _run(body)


class _Progress:
    """A rich progress bar for work longer than a second or two, on stdout or (``stderr=True``, as
    verify's: stdout keeps only results) on stderr. ``with`` gives a callback ``(done, total)``, or
    None under --quiet or when that stream is not a terminal."""

    def __init__(self, description: str, *, stderr: bool = False):
        self.description = description
        self.stderr = stderr
        self.bar = None

    def __enter__(self):
        if _State.quiet or not (sys.stderr if self.stderr else sys.stdout).isatty():
            return None
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeRemainingColumn

        self.bar = Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                            TimeRemainingColumn(), console=Console(stderr=self.stderr), transient=True)
        self.bar.__enter__()
        task = self.bar.add_task(self.description, total=None)

        def update(done: int, total: int) -> None:
            self.bar.update(task, completed=done, total=total)

        return update

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc)


def _duration_text(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s} s" if s < 60 else f"{s // 60} min {s % 60:02d} s"


# IPOPT's cost per OCP interval and iteration, measured on the 2-core Xeon of docs/verify.md
# ("Cost": 30 .. 45 ms per iteration at 300 intervals interpreted, about a third compiled) while its
# batched simulator ran at _REF_NS_PER_STEP per scenario-step (what _verify_estimate times): the
# estimate scales them by this machine's simulator speed.
_REF_NS_PER_STEP = 16.0
_IPOPT_S_PER_INTERVAL_ITERATION = {False: 120e-6, True: 40e-6}


def _verify_estimate_text(d) -> str:
    """A rough estimate of ``run_verify(d)``'s time, before it starts: verify.work_estimate's counts
    at this machine's simulator speed (a batch timed here, some 10 ms) and IPOPT's typical cost
    scaled by it. Reads the clock: the CLI's business, never the library's."""
    import time

    import numpy as np

    from rolldesign.analysis.verify import _ITERATIONS_PER_SOLVE as _ITERATIONS, work_estimate
    from rolldesign.sim.kernel import Batch, LoopSettings, plant_table, simulate_batch, steering_inputs

    w = work_estimate(d)
    spec = d.spec
    n = 256  # enough scenarios for both threads' lanes, as the search's batches
    inputs = steering_inputs([(spec.maneuvers[spec.design.maneuvers[0]], 1.0)],
                             steering_ratio=float(spec.vehicle.steering_ratio),
                             time_step_s=float(spec.design.time_step_s), duration_s=2.0)
    plants = plant_table(d.vehicle, [d.points[-1].params])
    batch = Batch(plant=np.zeros(n, int), steering=np.zeros(n, int),
                  speed_mps=np.full(n, float(max(spec.design.speeds_mps))), gain=np.zeros(n))
    settings = dataclasses.replace(LoopSettings.from_spec(spec), settle_tolerance=None)  # every step
    simulate_batch(plants, inputs, batch, settings=settings, stop_at_violation=False)  # numba's load
    t0 = time.perf_counter()
    simulate_batch(plants, inputs, batch, settings=settings, stop_at_violation=False)
    per_step = (time.perf_counter() - t0) / (n * inputs.n_steps)
    scale = per_step / (_REF_NS_PER_STEP * 1e-9)
    seconds = w.scenario_steps * per_step + \
        w.interval_iterations * _IPOPT_S_PER_INTERVAL_ITERATION[w.compiled] * scale
    return (f"rough estimate {_duration_text(seconds)} (the simulator timed on this machine, "
            f"{per_step * 1e9:.0f} ns per scenario-step; IPOPT at a typical {_ITERATIONS} iterations per solve"
            f"{', compiled' if w.compiled else ''})")


class _Heartbeat:
    """Verify's progress where no bar shows (stderr is a log, a pipe, CI): the number of cases up
    front, then one line on stderr per finished step (the global search, each case), so that a run
    of many minutes is seen advancing. ``progress`` and ``on_case`` are ``run_verify``'s callbacks.
    The elapsed time and the estimate of what is left (from the cases done so far) close each
    line, in parentheses: everything before them is deterministic."""

    def __init__(self, d):
        import time

        from rolldesign.spec.grid import grid_axes

        self.clock = time.monotonic
        self.name = d.spec.name
        self.varying = _varying_axes(grid_axes(d.spec))
        self.cases = 0
        # The estimate needs the design (its gains and plants); the cluster's heartbeat has the spec
        # only (the designs are made on the workers) and gives none.
        self.estimate = _verify_estimate_text(d) if getattr(d, "gains", None) is not None else None
        self.t0 = self.clock()
        self.t_cases = self.t0  # when the cases began (after the global search)

    def on_case(self, done: int, cases: int, case) -> None:
        from rolldesign.analysis.verify import CONTROLLED

        if case is None:
            self.cases = cases
            typer.echo(f"verify: {self.name}: {cases} case(s) to search (grid point x speed x controller), "
                       "one line per finished case" + ("" if self.estimate is None else f"; {self.estimate}"),
                       err=True)
            return
        now = self.clock()
        left = "" if done >= cases else (
            f", about {_duration_text((now - self.t_cases) / done * (cases - done))} left")
        state = ("BREAKS" if case.controller in CONTROLLED else "exceeds") if case.breaks_limit else "holds"
        p = case.point.params
        typer.echo(f"verify: case {done}/{cases} {_point_text(p.h, p.k, p.c, self.varying)} v={case.speed_mps:g} "
                   f"{case.controller} peak {case.peak_ltr:.4f} {state} "
                   f"({_duration_text(now - self.t0)} elapsed{left})", err=True)

    def progress(self, done: int, total: int, what: str) -> None:
        if done <= total - self.cases:  # a step before the cases: the global search
            self.t_cases = self.clock()
            typer.echo(f"verify: {what} done ({_duration_text(self.t_cases - self.t0)} elapsed)", err=True)


def _controller_choices(names: Optional[List[str]], sliding_table: str, sliding_model: str, design):
    """--controller values (repeatable, comma-separated allowed) -> ControllerChoice tuple."""
    from rolldesign.sim.controllers import KINDS, ControllerChoice
    from rolldesign.analysis.simulate import default_controllers

    if not names:
        return tuple(ControllerChoice(c.kind, sliding_table, sliding_model) for c in default_controllers(design))
    kinds = [n.strip() for name in names for n in name.split(",") if n.strip()]
    for k in kinds:
        if k not in KINDS:
            raise SpecError(f"--controller {k!r}: choose from {', '.join(KINDS)}")
    return tuple(ControllerChoice(k, sliding_table, sliding_model) for k in dict.fromkeys(kinds))


@app.command(context_settings=CONTEXT)
def simulate(
    spec: Path = typer.Argument(..., readable=False, help="Spec file."),
    maneuver: str = typer.Option(
        ..., "--maneuver", "-m",
        help="A key of the spec's `maneuvers:`, or a library maneuver with its defaults (step_steer, sine, elk, "
             "double_lane_change, fishhook, sine_with_dwell, j_turn; docs/maneuvers.md)."),
    speed: Optional[float] = typer.Option(None, "--speed", help="Entry speed, m/s [default: limits.max_speed_mps]."),
    fraction: float = typer.Option(1.0, "--fraction",
                                   help="Amplitude as a fraction of limits.max_steering_wheel_angle_deg."),
    cg_height: Optional[float] = typer.Option(
        None, "--cg-height", help="True CG height, m, on the grid or not [default: the grid's worst case (highest)]."),
    roll_stiffness: Optional[float] = typer.Option(
        None, "--roll-stiffness", help="True roll stiffness, N m/rad [default: the worst case's (the softest)]."),
    roll_damping: Optional[float] = typer.Option(
        None, "--roll-damping", help="True roll damping, N m s/rad [default: the worst case's (the least)]."),
    controllers: Optional[List[str]] = typer.Option(
        None, "--controller", "-c",
        help="none, robust, adaptive or sliding; repeat or comma-separate [default: every one the spec designs]."),
    sliding_table: str = typer.Option("scheduled", "--sliding-table", help="sliding: scheduled or robust (one P)."),
    sliding_model: str = typer.Option("estimated", "--sliding-model",
                                      help="sliding: the estimator's model (estimated) or the worst case (worst_case)."),
    noise_std_ay: float = typer.Option(0.0, "--noise-std-ay", min=0.0, help="a_y sensor noise std, m/s^2."),
    noise_std_roll: float = typer.Option(0.0, "--noise-std-roll", min=0.0, help="Roll angle sensor noise std, deg."),
    bias_ay: float = typer.Option(0.0, "--bias-ay", help="a_y sensor bias, m/s^2."),
    bias_roll: float = typer.Option(0.0, "--bias-roll", help="Roll angle sensor bias, deg."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the sensor noise."),
    monte_carlo: int = typer.Option(
        0, "--monte-carlo", min=0,
        help="Also run the adaptive controller N times (seeds SEED, SEED+1, ...) and count how often the "
             "estimator ends on the right model."),
    duration: Optional[float] = typer.Option(None, "--duration", help="Run length, s [default: design.duration_s]."),
    out: Path = typer.Option(Path("build"), "--out", "-o", readable=False, help="Output directory."),
) -> None:
    """Closed-loop simulation of one maneuver: true vehicle (default: the grid's worst case),
    estimator bank in the loop, each controller; writes N/simulate_<maneuver>.csv (every signal)
    and PNG plots under --out and prints a summary table, values over a limit marked `!`.

    Examples:

      rolldesign simulate specs/mmst_table2.yaml --maneuver elk

      rolldesign simulate specs/mmst_table2.yaml -m fishhook        # a library maneuver, not in the spec

      rolldesign simulate specs/mmst_table2.yaml -m elk --cg-height 0.72 -c robust,adaptive

      rolldesign simulate specs/mmst_table2.yaml -m elk --noise-std-ay 0.1 --noise-std-roll 0.2 --monte-carlo 20
    """

    def body():
        import math

        from rolldesign.artifacts import write_artifacts
        from rolldesign.sim.controllers import Sensors
        from rolldesign.model.vehicle import RollParams
        from rolldesign.analysis import simulate as sim_mod
        from rolldesign.spec.checks import kmh

        (ls,) = _load_all([spec])
        base = sim_mod.worst_case_truth(ls.spec)
        truth = RollParams(h=base.h if cg_height is None else cg_height,
                           k=base.k if roll_stiffness is None else roll_stiffness,
                           c=base.c if roll_damping is None else roll_damping)
        case = sim_mod.make_case(ls.spec, maneuver, fraction=fraction, speed_mps=speed, truth=truth,
                                 duration_s=duration)  # checks the options before the (slower) design
        vmax = ls.spec.limits.max_speed_mps
        if case.speed_mps > vmax:
            for line in _wrap(f"warning: {ls.source_name}: --speed {case.speed_mps:g} m/s ({kmh(case.speed_mps)} km/h) "
                              f"is above limits.max_speed_mps = {vmax:g} m/s ({kmh(vmax)} km/h): the design does "
                              "not cover it"):
                typer.echo(line, err=True)
        d = _design_located(ls)
        choices = _controller_choices(controllers, sliding_table, sliding_model, d)
        sensors = Sensors(noise_std_ay_mps2=noise_std_ay, noise_std_phi_rad=math.radians(noise_std_roll),
                          bias_ay_mps2=bias_ay, bias_phi_rad=math.radians(bias_roll), seed=seed)
        with _Progress(f"simulating {maneuver}") as prog:
            sim = sim_mod.run_case(d, case, choices, sensors, progress=prog)
        mc = None
        if monte_carlo:
            with _Progress(f"Monte Carlo x{monte_carlo}") as prog:
                mc = sim_mod.monte_carlo(d, case, sensors, monte_carlo, progress=prog)
        from rolldesign.analysis.plots import simulation_plots

        name = d.spec.name
        prefix = f"simulate_{maneuver}"
        files: dict = {f"{name}/{prefix}.csv": sim_mod.csv_text(sim)}
        with _Progress("plotting") as prog:
            pngs = simulation_plots(sim, ltr_limit=d.spec.limits.ltr_limit, prefix=prefix,
                                    title=f"{name}, {maneuver}", progress=prog)
        files.update({f"{name}/{k}": v for k, v in pngs.items()})
        if mc is not None:
            files[f"{name}/{prefix}_monte_carlo.csv"] = sim_mod.monte_carlo_csv(mc, sim.grid_h)
        written = write_artifacts(files, out)
        for line in _wrap(sim_mod.describe_case(sim, d.spec)):
            _info(line)
        defaulted = [n for n, v in (("h", cg_height), ("k", roll_stiffness), ("c", roll_damping)) if v is None]
        if defaulted:
            which = "the true vehicle is" if len(defaulted) == 3 else f"true {', '.join(defaulted)} from"
            what = ("(its only point)" if len(d.points) == 1 else
                    "(highest CG, softest and least damped suspension: the robust gain's design point)")
            for line in _wrap(f"{which} the grid's worst case h={base.h:g} m k={base.k:g} c={base.c:g} {what}; "
                              "--cg-height, --roll-stiffness, --roll-damping choose another"):
                _info(line)
        _info("")
        red = (lambda text: typer.style(text, fg="red", bold=True)) if sys.stdout.isatty() else None
        for line in sim_mod.summary_lines(sim_mod.summary_table(sim, d.spec), width=_WIDTH, flag_style=red):
            _info(line)
        cap, over = sim_mod.over_brake_capacity(sim, d.spec)
        if over:  # one warning (wrapped as synth's): the runs that brake harder than the tyres can
            runs = ", ".join(f"{label} {peak:.0f} N" for label, peak in over)
            mu = d.spec.vehicle.tyre_road_friction
            for line in _wrap(f"warning: {ls.source_name}: the simulated brake force exceeds what the tyres can give: "
                              f"peak |u| {runs} against F_max = mu m g / 2 = {cap:.0f} N "
                              f"(vehicle.tyre_road_friction = {mu:g}); set controller.max_brake_force_n (e.g. "
                              f"{math.floor(cap):d}) to simulate and design with the limit, or raise "
                              "vehicle.tyre_road_friction if the road grips more"):
                typer.echo(line, err=True)
        if mc is not None:
            _info(sim_mod.monte_carlo_text(mc, sim.grid_h))
            if not sensors.noisy:
                _info("note: without sensor noise (--noise-std-ay, --noise-std-roll) every Monte Carlo run is the same")
        _info(f"wrote {len(written)} of {len(files)} files under {out / name} ({prefix}.csv, {len(pngs)} plots"
              + (", Monte Carlo table" if mc is not None else "") + ")")

    _run(body)


_MAX_PLOT_BYTES = 16 << 20  # a verify plot is some 100 kB


def _note(msg: str) -> None:
    """One line on stderr (progress and notes: stdout keeps the results), none under --quiet."""
    if not _State.quiet:
        typer.echo(msg, err=True)


def _reused_verify(d, out: Path):
    """The ``VerifySummary`` of ``out/N/verify.json`` if it is of this very spec (same canonical
    SHA-256 and rolldesign version), with the plots beside it; else None. A file that cannot be
    used (unreadable, not JSON, another spec or version) is named in one line on stderr."""
    import stat

    from rolldesign.analysis.verify_summary import VerifyJsonError, load_verify_json

    path = out / d.spec.name / "verify.json"
    try:
        st = os.stat(path)
    except OSError:
        return None  # no earlier run: nothing to say
    try:
        if not stat.S_ISREG(st.st_mode):
            raise VerifyJsonError("not a regular file")
        if st.st_size > _MAX_ARTIFACT_BYTES:
            raise VerifyJsonError(f"larger than {_MAX_ARTIFACT_BYTES >> 20} MiB")
        try:
            text = path.read_bytes()
        except OSError as e:
            raise VerifyJsonError(f"cannot read it: {e.strerror or e}") from None
        summary = load_verify_json(text, spec_sha256=d.spec_sha256)
    except VerifyJsonError as e:
        _note(f"report: ignoring {path}: {e}; running verify")
        return None
    plots = {}
    for name in summary.plot_names:
        png = path.parent / name
        try:
            if png.is_file() and not png.is_symlink() and png.stat().st_size <= _MAX_PLOT_BYTES:
                plots[name] = png.read_bytes()
        except OSError:
            pass  # a missing plot leaves the page without it, not without the result
    summary = load_verify_json(text, spec_sha256=d.spec_sha256, plots=plots)
    _note(f"report: reusing {path} (same spec hash)")
    return dataclasses.replace(summary, reused=True)


@app.command(context_settings=CONTEXT)
def report(
    specs: Optional[List[Path]] = typer.Argument(None, readable=False, help="Spec files (default: every specs/*.yaml)."),
    out: Path = typer.Option(Path("build"), "--out", "-o", readable=False, help="Output directory."),
    monte_carlo: int = typer.Option(10, "--monte-carlo", min=0,
                                    help="Noisy runs of the adaptive controller in the estimator study (0: none)."),
    noise_std_ay: float = typer.Option(0.1, "--noise-std-ay", min=0.0, help="Their a_y noise std, m/s^2."),
    noise_std_roll: float = typer.Option(0.2, "--noise-std-roll", min=0.0, help="Their roll angle noise std, deg."),
    duration: Optional[float] = typer.Option(None, "--duration",
                                             help="Length of the maneuver simulations, s [default: design.duration_s]."),
    with_verify: bool = typer.Option(True, "--verify/--no-verify",
                                     help="Show the adversarial verification: an earlier run's OUT/N/verify.json of "
                                          "the same spec, else run `verify` (minutes) and write it there."),
    reuse: bool = typer.Option(True, "--reuse/--no-reuse",
                               help="--no-reuse: run `verify` even when OUT/N/verify.json is of the same spec."),
) -> None:
    """One self-contained HTML page per spec, N/report.html under --out: the verdict first (the
    design set's margins, verify's result, the closed loop at the worst case, the gain schedule
    and peak |LTR_d| against CG height), then the spec, the estimator bank, the gain table, the
    LMI margins, the simulations of the spec's maneuvers at the worst-case grid point for every
    controller, the braking cost of adaptive against robust, and the adversarial verification.

    `verify` is not run again when OUT/N/verify.json (as `rolldesign verify --out OUT` writes it)
    is of the same spec (canonical SHA-256) and rolldesign version; otherwise it runs and its
    verify.json and plots are written beside the page.

    Examples:

      rolldesign report specs/mmst_table2.yaml

      rolldesign verify specs/my_car.yaml && rolldesign report specs/my_car.yaml

      rolldesign report --out build/reports --no-verify
    """

    def body():
        import math

        from rolldesign.artifacts import write_artifacts
        from rolldesign.analysis import report as rep
        from rolldesign.analysis.verify_summary import summary_of_files

        files = {}
        for ls in _load_all(_spec_paths(specs)):
            d = _design_located(ls)
            verified = None
            if with_verify and d.gains is not None:
                verified = _reused_verify(d, out) if reuse else None
                if verified is None:
                    from rolldesign.analysis.verify import verify_files

                    vfiles = verify_files(_verify_located(d, ls))
                    files.update(vfiles)
                    verified = summary_of_files(vfiles, spec_name=d.spec.name, spec_sha256=d.spec_sha256)
            with _Progress(f"{d.spec.name}: simulating") as prog:
                content = rep.report_content(d, monte_carlo_runs=monte_carlo, noise_std_ay_mps2=noise_std_ay,
                                             noise_std_phi_rad=math.radians(noise_std_roll), duration_s=duration,
                                             progress=prog, verify=verified)
            files[f"{d.spec.name}/report.html"] = rep.render_html(content)
        write_artifacts(files, out)
        for rel in sorted(files):
            if rel.endswith((".html", ".json")):
                _info(f"wrote {out / rel}")
        plots = sum(rel.endswith(".png") for rel in files)
        if plots:
            _info(f"wrote {plots} verify plot(s) beside verify.json")

    _run(body)


_GLOBAL_FLAGS = ("--debug", "--quiet", "-q")


def hoist_global_flags(argv: list[str]) -> list[str]:
    """Let the global flags stand anywhere (`rolldesign synth -q`), not only before the command:
    click only accepts a group's options before the subcommand. Arguments after `--` are kept."""
    if "--" in argv:
        cut = argv.index("--")
        head, tail = argv[:cut], argv[cut:]
    else:
        head, tail = argv, []
    flags = [a for a in head if a in _GLOBAL_FLAGS]
    rest = [a for a in head if a not in _GLOBAL_FLAGS]
    return flags + rest + tail


@app.command(context_settings=CONTEXT)
def verify(
    specs: List[Path] = typer.Argument(..., readable=False, help="Spec files (with a design section)."),
    out: Path = typer.Option(Path("build"), "--out", "-o", readable=False, help="Output directory: writes N/verify.json and plots."),
    save_worst: Optional[Path] = typer.Option(
        None, "--save-worst", readable=False, help="Also write every worst input above the LTR limit to this directory, one "
                                   "N_p<index>_v<speed>_<controller>.csv each (the `recorded` maneuver's format)."),
    workers: Optional[int] = _workers_option(_CASES_ON_WORKERS[0]),
    scheduler: Optional[str] = _scheduler_option(_CASES_ON_WORKERS[1]),
) -> None:
    """Search the steering input within the angle and rate limits that maximises peak |LTR_d|
    against the designed controllers, at every grid point and design speed (a global search on the
    batched simulator, refined by CasADi + IPOPT, every input re-simulated with the exact switched
    loop). Settings: the spec's `verify` section (docs/verify.md). With --workers or --scheduler
    the cases run as dask tasks; the results (verify.json, plots) are byte for byte the same.

    Exit 0 if no controlled case breaks limits.ltr_limit, 1 if one does, 2 on bad input (or an
    unreachable scheduler), 3 if the design fails.

    Examples:

      rolldesign verify specs/mmst_table2.yaml

      rolldesign verify specs/mmst_table2.yaml --out build/verify --save-worst build/worst

      rolldesign verify specs/*.yaml --workers 2
    """

    def body():
        from rolldesign.artifacts import write_artifacts
        from rolldesign.analysis.verify import CONTROLLED, summary_table, verify_files, worst_input_files

        _one_place("verify", workers, scheduler)
        loaded = _load_all(list(specs))
        if workers is None and scheduler is None:
            done = [(r, verify_files(r)) for r in (_verify_located(_design_located(ls), ls) for ls in loaded)]
        else:  # designed on the workers, and the plots rendered there
            done = [(f.result, f.files) for f in _verify_fleet_located(loaded, workers=workers, scheduler=scheduler)]
        results = [r for r, _ in done]
        breaks = 0
        for result, files in done:
            worst = worst_input_files(result) if save_worst is not None else {}
            write_artifacts(files, out)
            if worst:
                write_artifacts(worst, save_worst)
            _info(summary_table(result))
            for w in result.warnings:
                if not _State.quiet:
                    typer.echo(f"warning: {w}", err=True)
            _info(f"wrote {out / result.spec_name / 'verify.json'} and {len(files) - 1} plot(s)")
            if save_worst is not None:
                _info(f"wrote {len(worst)} worst input(s) to {save_worst}" if worst else
                      "no input above the LTR limit: nothing written for --save-worst")
            if result.breaks_limit:
                n = sum(c.breaks_limit for c in result.cases if c.controller in CONTROLLED)
                name = f" {result.spec_name}:" if len(results) > 1 else ""
                typer.echo(f"verify:{name} {n} controlled case(s) exceed limits.ltr_limit = {result.ltr_limit:g}",
                           err=True)
                breaks += 1
        if breaks:
            raise typer.Exit(1)

    _run(body)


def _fleet_error(exc: RolldesignError, loaded) -> None:
    """A fleet's error located in the spec it names (``design_index``), as in one process."""
    k = getattr(exc, "design_index", None)
    if k is not None:
        (_locate_design_error if getattr(exc, "in_design", False) else _locate)(exc, loaded[k])


def _verify_fleet_located(loaded, *, workers, scheduler):
    """``fleet.verify_fleet`` of the specs (each designed on a worker) on a local cluster or a
    scheduler, one heartbeat line per case in case order on stderr (nothing under --quiet), a
    failing spec's or case's error located in its spec's file; an unreachable scheduler is exit 2."""
    from types import SimpleNamespace

    from rolldesign.analysis.fleet import ToDesign, Where, verify_fleet

    beats: dict[int, _Heartbeat] = {}

    def on_case(k, done, cases, case):
        if _State.quiet:
            return
        if case is None:
            beats[k] = _Heartbeat(SimpleNamespace(spec=loaded[k].spec))  # (it reads the spec only)
        beats[k].on_case(done, cases, case)

    try:
        return verify_fleet([ToDesign(spec=ls.spec, source_name=ls.source_name) for ls in loaded],
                            Where(workers=workers, scheduler=scheduler), on_case=on_case)
    except RolldesignError as exc:
        _fleet_error(exc, loaded)
        raise


def _verify_on_fleet(fleet, d):
    """``run_verify(d)`` on an open ``fleet.Fleet`` (harden's round: one task per case, merged on a
    worker, no plots), one heartbeat line per case in case order on stderr (nothing under --quiet).
    Its errors are located by the caller (the failing case's stage, point, speed and controller)."""
    from types import SimpleNamespace

    beat: list[_Heartbeat] = []

    def on_case(_k, done, cases, case):
        if _State.quiet:
            return
        if case is None:
            # (the spec only: no up-front estimate, which times the one-process run)
            beat.append(_Heartbeat(SimpleNamespace(spec=d.spec)))
        beat[0].on_case(done, cases, case)

    (got,) = fleet.verify([d], on_case=on_case, files=False)
    return got.result


_MAX_ARTIFACT_BYTES = 256 << 20  # a 4096-model bank's JSON is some 10 MB


def _read_json(path: Path) -> object:
    """The parsed JSON of ``path``; SpecError (file, line) if it cannot be read or is not JSON."""
    import json
    import stat

    source = str(path)
    try:
        mode = os.stat(path).st_mode
        if stat.S_ISDIR(mode):
            raise SpecError([Problem("is a directory, not a JSON artifact", file=source)])
        if not stat.S_ISREG(mode):
            raise SpecError([Problem("is not a regular file (a FIFO, socket or device); name a .json file",
                                     file=source)])
        with open(path, "rb") as f:
            data = f.read(_MAX_ARTIFACT_BYTES + 1)
    except FileNotFoundError:
        raise SpecError([Problem("no such file", file=source)]) from None
    except PermissionError:
        raise SpecError([Problem("cannot read the file: permission denied", file=source)]) from None
    except OSError as e:
        raise SpecError([Problem(f"cannot read the file: {e.strerror or e}", file=source)]) from None
    if len(data) > _MAX_ARTIFACT_BYTES:
        raise SpecError([Problem(f"larger than {_MAX_ARTIFACT_BYTES >> 20} MiB: not a rolldesign artifact",
                                 file=source)])
    try:
        return json.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise SpecError([Problem(f"not UTF-8 text (invalid byte 0x{data[e.start]:02x}): not a JSON artifact",
                                 file=source, line=line)]) from None
    except json.JSONDecodeError as e:
        raise SpecError([Problem(f"not valid JSON ({e.msg}, column {e.colno}): give a spec (.yaml) or the "
                                 "N/N.json that `rolldesign synth` writes", file=source, line=e.lineno)]) from None


@app.command(context_settings=CONTEXT)
def diff(
    a: Path = typer.Argument(..., readable=False, metavar="A", help="A spec (.yaml) or a JSON artifact (N/N.json)."),
    b: Path = typer.Argument(..., readable=False, metavar="B", help="A spec (.yaml) or a JSON artifact (N/N.json)."),
) -> None:
    """Compare two designs per grid point: the gain K, the design set's peak |LTR| and the margin
    to limits.ltr_limit of A and of B, the change and the change in % of A. Points are matched by
    (h, k, c); a point of one grid only is listed as such.

    A file ending in .json is read as the JSON artifact `synth` wrote (generated/N/N.json): no
    design runs. Any other file is a spec, and is designed first, as `synth` would (it can take
    a while: seconds to minutes per spec). Compare a committed design with a change by giving
    its JSON and the changed spec. Exit 0 (also when they differ), 2 on bad input, 3 if a spec
    has no trustworthy design.

    Examples:

      rolldesign diff specs/my_car.yaml specs/my_car_heavy.yaml

      rolldesign diff generated/my_car/my_car.json specs/my_car.yaml
    """

    def body():
        from rolldesign.analysis.diff import diff_lines, diff_sides, side_from_design, side_from_json

        from rolldesign.spec.loader import load_spec

        # Every input problem of both files first, before any design runs. One by one: A and B
        # may be the same spec, or two specs of the same name.
        problems, read = [], {}
        for p in dict.fromkeys((a, b)):
            try:
                read[p] = (side_from_json(_read_json(p), source=str(p)) if p.suffix.lower() == ".json"
                           else load_spec(p))
            except SpecError as exc:
                problems.extend(exc.problems)
        for v in read.values():
            for w in getattr(v, "warnings", ()):  # a spec's plausibility warnings (not a JSON side's)
                for line in _warning_lines(w):
                    typer.echo(line, err=True)
        if problems:
            raise SpecError(problems)
        designed = {p: side_from_design(_design_located(v), source=v.source_name)
                    for p, v in read.items() if not hasattr(v, "points")}
        sides = [designed.get(p, read[p]) for p in (a, b)]
        for line in diff_lines(diff_sides(*sides)):
            _info(line)

    _run(body)


@app.command(context_settings=CONTEXT)
def schema(
    out: Optional[Path] = typer.Option(None, "--out", "-o", readable=False,
                                       help="Write the schema to this file instead of printing it."),
) -> None:
    """Print the JSON Schema of a spec file (sorted keys, the same text every run), for editors:
    completion and checking of keys, types, ranges and defaults as you type. The specs that
    `rolldesign init` writes name it in their first line
    (`# yaml-language-server: $schema=rolldesign.schema.json`, read by the YAML language server
    of VS Code, Neovim, ...): write it beside your specs once.

    Examples:

      rolldesign schema --out specs/rolldesign.schema.json

      rolldesign schema > rolldesign.schema.json
    """

    def body():
        import json

        from rolldesign.spec.schema import spec_json_schema

        text = json.dumps(spec_json_schema(), indent=2, sort_keys=True, ensure_ascii=True) + "\n"
        if out is None:
            typer.echo(text, nl=False)
            return
        from rolldesign.artifacts import write_artifacts

        if out.is_dir():
            raise SpecError([Problem("is a directory; give the schema file's path, e.g. "
                                     f"{out / 'rolldesign.schema.json'}", file=str(out))])
        write_artifacts({out.name: text}, out.parent if str(out.parent) else Path("."))
        _info(f"wrote {out}")

    _run(body)


def _on_sigint(signum, frame) -> None:
    """SIGINT: one line and exit 130 at once, from wherever the main thread is. ``os._exit`` runs no
    finalizers, so numba's and OpenMP's worker threads are not torn down under a running
    interpreter (the segfaults), and no ``except`` or ``finally`` can swallow or print the
    interrupt. Safe for the artifacts: a run stopped outside a write's swaps leaves only hidden
    staging entries, which the next write removes (as after a SIGKILL); inside them, the writer
    defers the signal until its last swap is done."""
    art = sys.modules.get("rolldesign.artifacts")
    if art is not None and art.defer_interrupt():
        return
    done = art.committed_units() if art is not None else ()
    line = ("interrupted; nothing was written" if not done else
            "interrupted; written (complete): " + ", ".join(str(p) for p in done) + "; nothing else was written")
    try:
        sys.stdout.flush()
    except Exception:  # (a flush interrupted mid-write: the line below matters more)
        pass
    os.write(2, (line + "\n").encode("utf-8", "replace"))
    os._exit(130)


def main() -> None:
    """Console-script entry point."""
    # Every matrix here is tiny (4x4 LMIs, 2x2 ZOHs): OpenBLAS's thread pool only costs, and on a
    # busy machine one expm of a 4x4 waited 9 ms for it (docs/performance.md). Set before numpy
    # loads (nothing above imports it); a user's own setting wins. Results are bit-identical.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    # Ctrl-C: first, before any command imports numpy, numba or cvxpy (issue 16).
    signal.signal(signal.SIGINT, _on_sigint)
    try:
        app(args=hoist_global_flags(sys.argv[1:]), prog_name="rolldesign")
    except SystemExit:
        raise
    sys.exit(0)
