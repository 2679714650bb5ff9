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

from rolldesign import __version__
from rolldesign.errors import RolldesignError, SpecError

CONTEXT = {"help_option_names": ["-h", "--help"]}

app = typer.Typer(
    name="rolldesign",
    help=(
        "Control-design compiler for rollover prevention by differential braking.\n\n"
        "A YAML vehicle spec goes in; a C header and a JSON gain table come out under generated/.\n\n"
        "Examples:\n\n"
        "  rolldesign synth                       # every specs/*.yaml -> generated/\n\n"
        "  rolldesign check                       # CI: are the committed artifacts up to date?\n\n"
        "  rolldesign validate specs/my_car.yaml\n\n"
        "  rolldesign init specs/my_car.yaml      # a commented example spec to edit"
    ),
    context_settings=CONTEXT,
    no_args_is_help=True,
    add_completion=False,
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


def _load_all(paths: list[Path]):
    """Load every spec, reporting the problems of all of them at once."""
    from rolldesign.spec.loader import load_spec

    loaded, problems = [], []
    for p in paths:
        try:
            loaded.append(load_spec(p))
        except SpecError as exc:
            problems.extend(exc.problems)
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


def _design_located(ls):
    """``design.design`` of a loaded spec, its errors located in the spec's file."""
    from rolldesign.design.compose import design

    try:
        return design(ls.spec, source_name=ls.source_name)
    except RolldesignError as exc:
        _locate(exc, ls)
        raise


def _verify_located(d, ls):
    """``verify.run_verify`` of a design with a progress bar, its errors located in the spec's file."""
    from rolldesign.analysis.verify import run_verify

    try:
        with _Progress(f"{d.spec.name}: verify") as prog:
            return run_verify(d, progress=None if prog is None else lambda done, total, what: prog(done, total))
    except RolldesignError as exc:
        _locate(exc, ls)
        raise


def _build(paths: list[Path]):
    """``({relative path: text}, {unit N: NoiseModel})`` of every spec."""
    from rolldesign.emit import emit_all
    from rolldesign.emit.noise import noise_model

    files: dict[str, str] = {}
    models = {}
    for ls in _load_all(paths):
        d = _design_located(ls)
        files.update(emit_all(d))
        models[d.spec.name] = noise_model(d)
    return files, models


@app.command(context_settings=CONTEXT)
def synth(
    specs: Optional[List[Path]] = typer.Argument(None, help="Spec files (default: every specs/*.yaml)."),
    out: Path = typer.Option(Path("generated"), "--out", "-o", help="Output directory."),
) -> None:
    """Design the controllers and write N/N.h and N/N.json under --out for each spec N.

    Nothing is written unless every spec validates and designs.

    Examples:

      rolldesign synth

      rolldesign synth specs/mmst_table2.yaml --out build/generated
    """

    def body():
        from rolldesign.artifacts import read_existing, write_artifacts
        from rolldesign.emit.golden import unit_within_noise

        files, models = _build(_spec_paths(specs))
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

    _run(body)


@app.command(context_settings=CONTEXT)
def check(
    specs: Optional[List[Path]] = typer.Argument(None, help="Spec files (default: every specs/*.yaml)."),
    out: Path = typer.Option(Path("generated"), "--out", "-o", help="Directory holding the committed artifacts."),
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
        files, models = _build(paths)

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


@app.command(context_settings=CONTEXT)
def harden(
    spec: Path = typer.Argument(..., help="The spec to harden (it must have a design section)."),
    rounds: int = typer.Option(6, "--rounds", min=1, max=100, help="At most this many verify rounds."),
    threshold_step: Optional[float] = typer.Option(
        None, "--threshold-step", min=0.0,
        help="Threshold co-design: lower the activation law's threshold by this step (m/s^2 for "
             "activation_threshold_mps2, LTR units for roll_ltr's on_level) while a point has no feasible gain."),
    name: Optional[str] = typer.Option(None, "--name", help="Name of the hardened spec (default: NAME_hardened)."),
    margin: Optional[float] = typer.Option(
        None, "--margin", min=0.0, max=0.2,
        help="design.ltr_margin of the hardened spec: hold the corpus at ltr_limit x (1 - margin)."),
) -> None:
    """Design, verify, add every breaking input to the design set, bisect again, until verify finds
    no input above the LTR limit (exit 0) or --rounds pass (exit 3).

    Writes SPECDIR/NAME.yaml (the hardened spec, NAME = <spec name>_hardened) and its corpus of
    recorded inputs SPECDIR/NAME.corpus-<hash>/, the corpus first, so that a kill at any moment
    leaves the old pair or the new one. `rolldesign synth SPECDIR/NAME.yaml` then designs the
    hardened gains with no optimizer.

    Example:

      rolldesign harden specs/mmst_table2.yaml --threshold-step 0.5
    """

    def body():
        import hashlib

        import yaml

        from rolldesign.artifacts import remove_units, write_artifacts
        from rolldesign.design.harden import harden as run_harden
        from rolldesign.spec.loader import load_spec

        (ls,) = _load_all([spec])
        new_name = name or f"{ls.spec.name}_hardened"
        from rolldesign.spec.checks import name_problems

        problems = name_problems(new_name)
        if problems:
            raise SpecError(f"the hardened spec's name {new_name!r} {problems[0]}; give another with --name")
        staging_dir = f"{new_name}.corpus"

        from rolldesign.design.harden import law_threshold

        _, unit, key = law_threshold(ls.spec)

        def report(rnd):
            gains = ", ".join(f"{g:.1f}" for g in rnd.gains)
            _info(f"harden: round {rnd.round}: {key.rsplit('.', 1)[-1]} {rnd.threshold:g}{unit}"
                  f"{' (lowered)' if rnd.lowered_threshold else ''}, {len(rnd.broken)} case(s) broken, "
                  f"worst peak |LTR| {rnd.worst_peak:.4f}, gains [{gains}]")

        try:
            res = run_harden(ls.spec, source_name=ls.source_name, rounds=rounds, corpus_dir=staging_dir,
                             threshold_step=threshold_step, margin=margin,
                             run_verify=lambda d: _verify_located(d, ls),
                             progress=report)
        except RolldesignError as exc:
            _locate(exc, ls)
            raise
        digest = hashlib.sha256("".join(f"{n}\n{t}" for n, t in sorted(res.corpus.items())).encode()).hexdigest()
        corpus_dir = f"{new_name}.corpus-{digest[:12]}"
        # The hardened YAML: the user's document, with the corpus, the threshold and the name.
        doc = yaml.safe_load(spec.read_text(encoding="utf-8"))
        doc["name"] = new_name
        doc["description"] = (f"{ls.spec.description} Hardened by rolldesign harden from {spec.name}: "
                              f"{len(res.corpus)} recorded worst input(s) in {len(res.rounds)} round(s).").strip()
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
        head = (f"# Generated by `rolldesign harden {spec.name}` (edit {spec.name} and run harden again).\n"
                f"# Verify found no input above limits.ltr_limit after {len(res.rounds)} round(s); the corpus of\n"
                f"# worst inputs is {corpus_dir}/.\n")
        text = head + yaml.safe_dump(doc, sort_keys=False, allow_unicode=False, width=100)
        out_dir = spec.parent
        old = sorted(p.name for p in out_dir.glob(f"{new_name}.corpus-*") if p.name != corpus_dir)
        if res.corpus:
            write_artifacts({f"{corpus_dir}/{n}.csv": t for n, t in res.corpus.items()}, out_dir)
        target = out_dir / f"{new_name}.yaml"
        write_artifacts({target.name: text}, out_dir)
        remove_units(out_dir, old)  # the spec no longer names them
        check = load_spec(target)  # what was written loads, and designs as hardened
        _info(f"wrote {target} ({len(res.corpus)} recorded input(s) in {out_dir / corpus_dir if res.corpus else 'no corpus'}); "
              f"{key} {law_threshold(res.spec)[0]:g}{unit}; "
              f"spec sha256 {check.sha256[:12]}")
        _info(f"next: rolldesign synth {target}")

    _run(body)


@app.command(context_settings=CONTEXT)
def validate(
    specs: List[Path] = typer.Argument(..., help="Spec files to validate."),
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
    path: Path = typer.Argument(..., help="Where to write the example spec."),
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
    """A rich progress bar (on stdout) for work longer than a second or two. ``with`` gives a
    callback ``(done, total)``, or None under --quiet or when stdout is not a terminal."""

    def __init__(self, description: str):
        self.description = description
        self.bar = None

    def __enter__(self):
        if _State.quiet or not sys.stdout.isatty():
            return None
        from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeRemainingColumn

        self.bar = Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(),
                            TimeRemainingColumn(), transient=True)
        self.bar.__enter__()
        task = self.bar.add_task(self.description, total=None)

        def update(done: int, total: int) -> None:
            self.bar.update(task, completed=done, total=total)

        return update

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.__exit__(*exc)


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
    spec: Path = typer.Argument(..., help="Spec file."),
    maneuver: str = typer.Option(..., "--maneuver", "-m", help="A key of the spec's `maneuvers:`."),
    speed: Optional[float] = typer.Option(None, "--speed", help="Entry speed, m/s [default: limits.max_speed_mps]."),
    fraction: float = typer.Option(1.0, "--fraction",
                                   help="Amplitude as a fraction of limits.max_steering_wheel_angle_deg."),
    cg_height: Optional[float] = typer.Option(
        None, "--cg-height", help="True CG height, m, on the grid or not [default: the grid's first (lowest)]."),
    roll_stiffness: Optional[float] = typer.Option(
        None, "--roll-stiffness", help="True roll stiffness, N m/rad [default: the grid's first]."),
    roll_damping: Optional[float] = typer.Option(
        None, "--roll-damping", help="True roll damping, N m s/rad [default: the grid's first]."),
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
    out: Path = typer.Option(Path("build"), "--out", "-o", help="Output directory."),
) -> None:
    """Closed-loop simulation of one maneuver: true vehicle, estimator bank in the loop, each
    controller; writes N/simulate_<maneuver>.csv (every signal) and PNG plots under --out and
    prints a summary table.

    Examples:

      rolldesign simulate specs/mmst_table2.yaml --maneuver elk

      rolldesign simulate specs/mmst_table2.yaml -m elk --cg-height 0.72 -c robust,adaptive

      rolldesign simulate specs/mmst_table2.yaml -m elk --noise-std-ay 0.1 --noise-std-roll 0.2 --monte-carlo 20
    """

    def body():
        import math

        from rolldesign.artifacts import write_artifacts
        from rolldesign.sim.controllers import Sensors
        from rolldesign.model.vehicle import RollParams
        from rolldesign.analysis import simulate as sim_mod

        (ls,) = _load_all([spec])
        base = sim_mod.default_truth(ls.spec)
        truth = RollParams(h=base.h if cg_height is None else cg_height,
                           k=base.k if roll_stiffness is None else roll_stiffness,
                           c=base.c if roll_damping is None else roll_damping)
        case = sim_mod.make_case(ls.spec, maneuver, fraction=fraction, speed_mps=speed, truth=truth,
                                 duration_s=duration)  # checks the options before the (slower) design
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
        _info(sim_mod.describe_case(sim, d.spec))
        _info(sim_mod.text_table(sim_mod.SUMMARY_COLUMNS, sim_mod.summary_rows(sim)))
        if mc is not None:
            _info(sim_mod.monte_carlo_text(mc, sim.grid_h))
            if not sensors.noisy:
                _info("note: without sensor noise (--noise-std-ay, --noise-std-roll) every Monte Carlo run is the same")
        _info(f"wrote {len(written)} of {len(files)} files under {out / name} ({prefix}.csv, {len(pngs)} plots"
              + (", Monte Carlo table" if mc is not None else "") + ")")

    _run(body)


@app.command(context_settings=CONTEXT)
def report(
    specs: Optional[List[Path]] = typer.Argument(None, help="Spec files (default: every specs/*.yaml)."),
    out: Path = typer.Option(Path("build"), "--out", "-o", help="Output directory."),
    monte_carlo: int = typer.Option(10, "--monte-carlo", min=0,
                                    help="Noisy runs of the adaptive controller in the estimator study (0: none)."),
    noise_std_ay: float = typer.Option(0.1, "--noise-std-ay", min=0.0, help="Their a_y noise std, m/s^2."),
    noise_std_roll: float = typer.Option(0.2, "--noise-std-roll", min=0.0, help="Their roll angle noise std, deg."),
    duration: Optional[float] = typer.Option(None, "--duration",
                                             help="Length of the maneuver simulations, s [default: design.duration_s]."),
    with_verify: bool = typer.Option(True, "--verify/--no-verify",
                                     help="Run `verify` and show its result (about a minute for the paper's spec)."),
) -> None:
    """One self-contained HTML page per spec, N/report.html under --out: the spec, the estimator
    bank, the gain table, the LMI margins, the paper reproductions, the simulations of the
    spec's maneuvers for every controller, and the adversarial verification (`verify`).

    Examples:

      rolldesign report specs/mmst_table2.yaml

      rolldesign report --out build/reports
    """

    def body():
        import math

        from rolldesign.artifacts import write_artifacts
        from rolldesign.analysis import report as rep

        files = {}
        for ls in _load_all(_spec_paths(specs)):
            d = _design_located(ls)
            verified = _verify_located(d, ls) if with_verify and d.gains is not None else None
            with _Progress(f"{d.spec.name}: simulating") as prog:
                content = rep.report_content(d, monte_carlo_runs=monte_carlo, noise_std_ay_mps2=noise_std_ay,
                                             noise_std_phi_rad=math.radians(noise_std_roll), duration_s=duration,
                                             progress=prog, verify_result=verified)
            files[f"{d.spec.name}/report.html"] = rep.render_html(content)
        write_artifacts(files, out)
        for rel in sorted(files):
            _info(f"wrote {out / rel}")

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
    spec: Path = typer.Argument(..., help="Spec file (with a design section)."),
    out: Path = typer.Option(Path("build"), "--out", "-o", help="Output directory: writes N/verify.json and plots."),
    save_worst: Optional[Path] = typer.Option(
        None, "--save-worst", help="Also write every worst input above the LTR limit to this directory, one "
                                   "N_p<index>_v<speed>_<controller>.csv each (the `recorded` maneuver's format)."),
) -> None:
    """Search the steering input within the angle and rate limits that maximises peak |LTR_d|
    against the designed controllers, at every grid point and design speed (a global search on the
    batched simulator, refined by CasADi + IPOPT, every input re-simulated with the exact switched
    loop). Settings: the spec's `verify` section (docs/verify.md).

    Exit 0 if no controlled case breaks limits.ltr_limit, 1 if one does, 2 on bad input, 3 if
    the design fails.

    Examples:

      rolldesign verify specs/mmst_table2.yaml

      rolldesign verify specs/mmst_table2.yaml --out build/verify --save-worst build/worst
    """

    def body():
        from rolldesign.artifacts import write_artifacts
        from rolldesign.analysis.verify import CONTROLLED, summary_table, verify_files, worst_input_files

        (ls,) = _load_all([spec])
        result = _verify_located(_design_located(ls), ls)
        files = verify_files(result)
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
            typer.echo(f"verify: {n} controlled case(s) exceed limits.ltr_limit = {result.ltr_limit:g}", err=True)
            raise typer.Exit(1)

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
