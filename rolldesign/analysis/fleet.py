"""Verify at fleet scale (a stage after the design, behind `rolldesign verify --workers N` and
`--scheduler ADDRESS`): the cases of one or several designs, one task per case (spec, grid
point, speed, controller), on a dask.distributed cluster; the client gathers the results and
merges them per design, in case order, into exactly what ``run_verify`` gives in one process.

Why the results are the same everywhere: a case's search draws from a generator seeded by the
design fingerprint and the case (``adversary.case_seed``), never by worker state or arrival
order, and no other case enters it (``run_verify(only=...)``); what a run computes over all of
its cases (the levers' batched bisection, the traces) is computed once more on the client over
all of them (``verify.merge_results``), as the one-process run does.

What a task carries: the design of each spec is one task, either a loaded spec designed on a
worker (``ToDesign``: what the CLI does, so a fleet's designs do not queue up in the client;
the design is deterministic, the same bytes as designing it here) or a ``Design`` given by the
caller (pickled, some 10 kB; pickle keeps every float and array bit for bit). The case tasks
depend on that task, so the design travels between workers as data, and the scheduler holds
its lineage: if the worker holding it dies, it is recomputed from the task, like any case.
(Designing again inside every case would also give the same design, but cost a design,
seconds, per case.) The workers must run the same rolldesign and solver versions as the
client, as for any dask cluster.

Several verify runs on one cluster: ``Fleet`` (``harden --workers``: one verify per round, the
cluster opened once for all rounds and closed at the end).

Faults: a worker that dies in a case (killed, out of memory) has its case rerun elsewhere by
the scheduler (up to ``distributed.scheduler.allowed-failures`` deaths, default 3); the rerun
gives the same result (it is seeded from the case). A case whose workers died every time is a
``DesignError`` of the ``verify`` stage naming the case (exit 3). A case that raises on a worker
comes back as a value, not a remote traceback: a ``RolldesignError`` as it is, anything else as
a ``DesignError`` of the ``verify`` stage naming the grid point, speed and controller (exit 3).
A scheduler lost during the run is a ClusterError (exit 2).

dask is imported only inside these functions (``rolldesign --help`` stays fast).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from rolldesign.design.compose import Design
from rolldesign.errors import DesignError, Problem, RolldesignError, clip

__all__ = ["ClusterError", "Where", "FleetResult", "ToDesign", "Fleet", "design_fleet", "verify_fleet", "verify_case",
           "local_cluster", "scheduler_overhead"]

# Seconds to wait for a scheduler (and a local cluster's workers) before giving up: an address
# that does not answer fails fast, with the address in the message.
CONNECT_TIMEOUT_S = 5.0


class ClusterError(RolldesignError):
    """The cluster cannot be reached or was lost (exit 2: nothing is written)."""

    exit_code = 2


@dataclass(frozen=True)
class Where:
    """Where the cases run: a local cluster of ``workers`` processes (one thread each), or the
    ``scheduler`` at an address (``tcp://host:8786``) with its workers. Exactly one is set."""

    workers: int | None = None
    scheduler: str | None = None
    connect_timeout_s: float = CONNECT_TIMEOUT_S

    def __post_init__(self):
        if (self.workers is None) == (self.scheduler is None):
            raise ValueError("Where: set exactly one of workers and scheduler")
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"Where: workers must be >= 1, not {self.workers}")

    @property
    def text(self) -> str:
        return f"a local cluster of {self.workers} worker(s)" if self.workers is not None else \
            f"the dask scheduler at {self.scheduler}"


@dataclass(frozen=True)
class _Failed:
    """A case that raised on a worker, as a value (a worker's traceback never reaches the user)."""

    exit_code: int
    problems: tuple[Problem, ...]

    def error(self) -> RolldesignError:
        exc = RolldesignError(self.problems)
        exc.exit_code = self.exit_code
        return exc


def verify_case(design: Design, position: int, nlp: str = "auto"):
    """One case of ``design`` (its position in ``verify.case_keys``), as a worker runs it:
    ``verify.run_cases(design, [position])`` (the case without its trace and lever, which the merge
    computes over all cases), or a ``_Failed`` if it raised."""
    from rolldesign.analysis.verify import case_keys, run_cases

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # as the CLI does: numpy's, never the user's
            return run_cases(design, [position], nlp=nlp)
    except RolldesignError as exc:
        return _Failed(exit_code=exc.exit_code, problems=tuple(exc.problems))
    except Exception as exc:  # noqa: BLE001 - reported as the case's failure, named, not as a traceback
        try:
            g, v, c = case_keys(design)[position]
            what = f"{design.points[g].label}, {v:g} m/s, {c}"
        except Exception:  # noqa: BLE001
            what = f"case {position}"
        return _failure(what, exc)


def _failure(what: str, exc: Exception, stage: str = "verify") -> _Failed:
    err = DesignError(stage, f"{what}: {type(exc).__name__}: {clip(str(exc))} (on a dask worker)")
    return _Failed(exit_code=err.exit_code, problems=tuple(err.problems))


def _done_of(part):
    """What the client learns of a finished case (a few hundred bytes): its CaseDone, or the failure."""
    from rolldesign.analysis.verify import CaseDone

    if isinstance(part, _Failed):
        return part
    c = part.cases[0]
    return CaseDone(point=c.point, speed_mps=c.speed_mps, controller=c.controller, gain=c.gain,
                    peak_ltr=c.peak_ltr, breaks_limit=c.breaks_limit)


@dataclass(frozen=True)
class FleetResult:
    """One design's verify: ``result`` (``run_verify``'s, byte for byte) and ``files``
    (``verify.verify_files(result)``: verify.json and the plots, rendered on a worker, for the
    client's ``write_artifacts``)."""

    result: object
    files: dict


def _merge(design: Design, parts: list, files: bool = True):
    """On a worker: the design's result from its cases (``verify.merge_results``: the levers and
    traces over all cases) and its files (the plots rendered there, not on the client; none
    without ``files``), or the first failure in case order."""
    from rolldesign.analysis.verify import merge_results, verify_files

    for p in parts:
        if isinstance(p, _Failed):
            return p
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            result = merge_results(design, parts)
            return FleetResult(result=result, files=verify_files(result) if files else {})
    except RolldesignError as exc:
        return _Failed(exit_code=exc.exit_code, problems=tuple(exc.problems))
    except Exception as exc:  # noqa: BLE001
        return _failure(f"{design.spec.name}: the merge of its cases", exc)


def _hold(design: Design) -> Design:
    """The task a design's cases depend on (its lineage lets the scheduler recompute it)."""
    return design


@dataclass(frozen=True)
class ToDesign:
    """A loaded spec to design on a worker: ``design.compose.design(spec, source_name=...)`` (the
    design is deterministic: the same bytes as designing it here)."""

    spec: object
    source_name: str


def _design_task(item: ToDesign):
    """On a worker: the design of ``item``, or a ``_Failed`` (a DesignError as it is)."""
    from rolldesign.design.compose import design

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return design(item.spec, source_name=item.source_name)
    except RolldesignError as exc:
        return _Failed(exit_code=exc.exit_code, problems=tuple(exc.problems))
    except Exception as exc:  # noqa: BLE001
        return _failure(f"{item.spec.name}", exc, stage="design")


def _submit_designs(client, items, *, run: int = 1) -> list:
    """A future per item: a Design held as it is, a ToDesign designed on a worker (``run``: the
    verify run of a ``Fleet``, in the keys)."""
    out = []
    for k, it in enumerate(items):
        if isinstance(it, ToDesign):
            out.append(client.submit(_design_task, it, key=f"rolldesign-design-{run}.{k}-{it.spec.name}", pure=False))
        else:
            out.append(client.submit(_hold, it, key=f"rolldesign-design-{run}.{k}-{it.spec.name}-"
                                                     f"{it.spec_sha256[:16]}"))
    return out


def _raise_first(values) -> None:
    """Raise the first ``_Failed`` design of ``values`` (in order), its ``design_index`` set and
    ``in_design`` true (the CLI names a spec's implausible values as the likely cause)."""
    for k, v in enumerate(values):
        if isinstance(v, _Failed):
            err = v.error()
            err.design_index = k
            err.in_design = True
            raise err


def _lost(where: Where, exc: Exception, client=None) -> ClusterError:
    """The cluster lost during the run. A lost scheduler shows in the client as its futures
    cancelled (``FutureCancelledError``, its text naming an internal task key): reason
    ``scheduler-connection-lost`` if the connection closed while they ran, none ("unknown") if
    they were submitted while the client was reconnecting, and it gave up (closed). Said as what
    happened, not as that text."""
    reason = getattr(exc, "reason", None)
    status = str(getattr(getattr(client, "status", None), "name", getattr(client, "status", ""))).lower()
    if reason == "scheduler-connection-lost" or (reason is not None and status in ("connecting", "closing", "closed")):
        why = "the connection to it closed"
    elif reason is not None:
        why = f"its tasks were cancelled: {clip(str(reason))}"
    else:
        text = str(exc).strip().splitlines()
        why = f"{type(exc).__name__}: {clip(text[0])}" if text else type(exc).__name__
    return ClusterError(f"lost {where.text} during the run ({why}); nothing was written")


def _gather_designs(client, items, futs, where: Where) -> list:
    """``client.gather(futs)`` of ``_submit_designs(client, items)``; the cluster's own failures
    as errors: a design whose workers died every time (``KilledWorker``) as that spec's
    DesignError, anything else (a lost scheduler) as ClusterError."""
    try:
        return client.gather(futs)
    except Exception as exc:  # noqa: BLE001 - the cluster's own failures
        if type(exc).__name__ == "KilledWorker":
            task = getattr(exc, "task", None)
            k = next((i for i, f in enumerate(futs) if f.key == task), 0)
            raise _killed(f"{items[k].spec.name}: its design", k, stage="design") from None
        raise _lost(where, exc, client) from None


def design_fleet(items: Sequence[ToDesign], where: Where) -> list[Design]:
    """The design of every spec, one task per spec on ``where`` (``synth --workers``): the same
    designs as in one process, in order. Raises the first failing spec's error (in order,
    ``.design_index`` set), or ClusterError."""
    with _Session(where) as client:
        got = _gather_designs(client, items, _submit_designs(client, items), where)
    _raise_first(got)
    return list(got)


def local_cluster(workers: int):
    """A ``distributed.LocalCluster`` of ``workers`` processes as ``--workers`` starts it: one thread
    per process, and one thread for numba and BLAS inside it (the parallelism is the processes';
    numba's threads in every process would oversubscribe the cores), quiet logs."""
    import logging
    import sys

    from distributed import LocalCluster

    # Ctrl-C ends the CLI at once with os._exit (cli._on_sigint; the workers exit with it, as their
    # parent is gone); the cluster's semaphores are then removed by multiprocessing's resource
    # tracker, a process that outlives this one and would warn about them on stderr after the
    # "interrupted" line. It takes this interpreter's -W options when it starts (the first cluster
    # starts it): the warning is filtered there, the clean-up is not.
    quiet = "ignore::UserWarning:multiprocessing.resource_tracker"
    if quiet not in sys.warnoptions:
        sys.warnoptions.append(quiet)
    one = {"NUMBA_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    # (dashboard_address ":0": the scheduler's HTTP server on a free port, never a fixed 8787 that
    # a second cluster on the machine would collide with.)
    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                        silence_logs=logging.CRITICAL, env=one)


class _Session:
    """A dask client on a local cluster or a scheduler, closed on exit; unreachable: ClusterError.
    While it is open, distributed's own log lines are silenced: a lost scheduler makes the client
    log its reconnection attempts with tracebacks, and what happened reaches the user as one
    ClusterError instead (a local cluster silences its scheduler's and workers' logs itself)."""

    def __init__(self, where: Where):
        self.where = where
        self.cluster = None
        self.client = None
        self.quiet = None

    def __enter__(self):
        import logging

        from distributed import Client
        from distributed.utils import silence_logging_cmgr

        w = self.where
        self.quiet = silence_logging_cmgr(logging.CRITICAL)
        self.quiet.__enter__()
        try:
            if w.workers is not None:
                self.cluster = local_cluster(w.workers)
                self.client = Client(self.cluster, timeout=w.connect_timeout_s)
            else:
                self.client = Client(w.scheduler, timeout=w.connect_timeout_s)
        except (OSError, TimeoutError, ValueError) as exc:
            self.__exit__(None, None, None)
            why = f"no answer within {w.connect_timeout_s:g} s" if isinstance(exc, (OSError, TimeoutError)) else \
                f"{type(exc).__name__}: {clip(str(exc), limit=200)}"
            raise ClusterError(f"cannot reach {w.text} ({why}); nothing was written") from None
        except BaseException:  # (an interrupt while a local cluster starts: its processes go too)
            self.__exit__(None, None, None)
            raise
        return self.client

    def __exit__(self, *exc) -> None:
        for obj in (self.client, self.cluster):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: BLE001 - closing a lost cluster may fail; nothing to keep
                    pass
        self.client = self.cluster = None
        if self.quiet is not None:
            self.quiet.__exit__(None, None, None)
            self.quiet = None


class Fleet:
    """An open cluster for several verify runs: ``with Fleet(where) as fleet:`` connects once
    (ClusterError if it cannot), ``fleet.verify(designs)`` as often as needed (``harden --workers``:
    one verify per round, each round's design only known after the last round's verify), and
    closes on leaving the block, whatever ends it (an error, KeyboardInterrupt). Starting a local
    cluster costs seconds and its workers' first case loads numba and casadi again: opened once,
    a harden run pays that once, not per round."""

    def __init__(self, where: Where):
        self.where = where
        self._session = _Session(where)
        self._client = None
        self._runs = 0  # keys unique per run: a round's tasks never meet the last round's on the scheduler

    def __enter__(self) -> "Fleet":
        self._client = self._session.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self._client = None
        self._session.__exit__(*exc)

    def verify(self, designs: Sequence[Design | ToDesign], *, nlp: str = "auto",
               on_case: Callable[[int, int, int, object], None] | None = None,
               files: bool = True) -> list[FleetResult]:
        """``verify_fleet`` on this open cluster (its parameters, returns and raises);
        ``files=False``: the results only (``FleetResult.files`` empty), no plots rendered."""
        if self._client is None:
            raise RuntimeError("Fleet.verify: the cluster is not open (use `with Fleet(where) as fleet:`)")
        self._runs += 1
        keys = None if any(isinstance(d, ToDesign) for d in designs) else _keys_of(designs)
        return _verify_on(self._client, self.where, designs, keys, nlp=nlp, on_case=on_case, files=files,
                          run=self._runs)


def _keys_of(designs) -> list:
    """``verify.case_keys`` of each design (the spec errors of run_verify, ``design_index`` set)."""
    from rolldesign.analysis.verify import case_keys

    out = []
    for k, d in enumerate(designs):
        try:
            out.append(case_keys(d))
        except RolldesignError as exc:
            exc.design_index = k
            raise
    return out


def verify_fleet(designs: Sequence[Design | ToDesign], where: Where, *, nlp: str = "auto",
                 on_case: Callable[[int, int, int, object], None] | None = None) -> list[FleetResult]:
    """``run_verify`` of every design, the cases (spec, grid point, speed, controller) as tasks of
    a dask cluster; results merged per design in case order (``verify.merge_results``, one task
    per design), so that each result and its files are byte for byte the one-process run's.

    Parameters
    ----------
    designs : sequence of Design or ToDesign
        Designs with gains, or specs to design on the workers first (one task per spec; the
        designs then come to the client, some 10 kB each, to count their cases).
    where : Where
        A local cluster of N processes or a scheduler's address.
    nlp : str
        ``run_verify``'s ``nlp``.
    on_case : callable ``(design index, done, cases, CaseDone or None)`` or None
        ``run_verify``'s ``on_case`` per design: ``(k, 0, cases, None)`` once connected, then once
        per case in case order as soon as it and every case before it are done (so the lines are
        the same whatever order the workers finish in).

    Returns
    -------
    list of FleetResult, one per design, in order.

    Raises
    ------
    ClusterError
        The cluster cannot be reached, or was lost during the run (exit 2).
    RolldesignError
        The first failing case, in design and case order (``.design_index`` names the design):
        as ``run_verify`` raises it (exit 2 or 3), or a ``DesignError`` of the ``verify`` stage;
        a case whose workers died every time it ran (``distributed.KilledWorker``) is such a
        DesignError too, saying so.
    """
    keys = None if any(isinstance(d, ToDesign) for d in designs) else _keys_of(designs)  # (before any cluster)
    with _Session(where) as client:
        return _verify_on(client, where, designs, keys, nlp=nlp, on_case=on_case, files=True, run=1)


def _killed(what: str, k: int, *, stage: str = "verify", also: str = "") -> DesignError:
    """A task whose workers died every time it ran (``distributed.KilledWorker``: more deaths than
    ``distributed.scheduler.allowed-failures``), as the failure of what it computed."""
    err = DesignError(stage, f"{what}: the workers running it died every time it was tried (out of memory?){also}")
    err.design_index = k
    return err


def _verify_on(client, where: Where, designs, keys, *, nlp: str, on_case, files: bool, run: int) -> list[FleetResult]:
    """The body of ``verify_fleet`` on an open ``client``; ``keys``: ``_keys_of(designs)``, or None
    when some design is a ToDesign (then counted once the designs are made)."""
    from distributed import as_completed

    helds = _submit_designs(client, designs, run=run)
    if keys is None:
        designs = _gather_designs(client, designs, helds, where)
        _raise_first(designs)
        keys = _keys_of(designs)
    if on_case is not None:
        for k, ks in enumerate(keys):
            on_case(k, 0, len(ks), None)
    done_of = {}
    merged = []
    for k, d in enumerate(designs):
        tag = f"{run}.{k}-{d.spec.name}-{d.spec_sha256[:16]}"
        held = helds[k]
        parts = [client.submit(verify_case, held, j, nlp, key=f"rolldesign-verify-{tag}-{j}")
                 for j in range(len(keys[k]))]
        for j, p in enumerate(parts):
            done_of[client.submit(_done_of, p, key=f"rolldesign-done-{tag}-{j}")] = (k, j)
        merged.append(client.submit(_merge, held, parts, files, key=f"rolldesign-merge-{tag}"))
    got: dict[tuple[int, int], object] = {}
    shown = [0] * len(designs)
    at = (0, None)  # (design, case or None: its merge) of the future being read

    def what(k: int, j: int) -> str:
        g, v, c = keys[k][j]
        return f"{designs[k].points[g].label}, {v:g} m/s, {c}"

    try:
        for fut in as_completed(list(done_of)):
            at = done_of[fut]
            k, j = at
            try:
                got[(k, j)] = fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker is a case's failure; the rest below
                if type(exc).__name__ != "KilledWorker":
                    raise
                # (a value, like a case that raised: the cases still running finish, and the first
                # failure in case order is reported, whatever order the workers died in)
                got[(k, j)] = _DIED
            while on_case is not None and shown[k] < len(keys[k]) and (k, shown[k]) in got:
                r = got[(k, shown[k])]
                shown[k] += 1
                if not isinstance(r, _Failed) and r is not _DIED:
                    on_case(k, shown[k], len(keys[k]), r)
        for k, j in sorted(got):  # the first failure in design and case order
            if got[(k, j)] is _DIED:
                # A worker's death fails every case it was given (the one it runs and those queued
                # for it), so each case that died with it is named: any of them may be the cause.
                others = [what(*kj) for kj in sorted(got) if got[kj] is _DIED and kj != (k, j)]
                also = "" if not others else (
                    f"; {len(others)} other case(s) died with them ({'; '.join(others[:3])}"
                    f"{'; ...' if len(others) > 3 else ''}): a dying worker fails every case given to it, so any "
                    "of these may be the cause")
                raise _killed(what(k, j), k, also=also)
            if isinstance(got[(k, j)], _Failed):
                err = got[(k, j)].error()
                err.design_index = k
                raise err
        results = []
        for k, m in enumerate(merged):
            at = (k, None)
            r = m.result()
            if isinstance(r, _Failed):
                err = r.error()
                err.design_index = k
                raise err
            results.append(r)
        return results
    except RolldesignError:
        raise
    except Exception as exc:  # noqa: BLE001 - the cluster's own failures (lost scheduler, killed workers)
        if type(exc).__name__ == "KilledWorker":  # (only a merge's can come here)
            raise _killed(f"{designs[at[0]].spec.name}: the merge of its cases", at[0]) from None
        raise _lost(where, exc, client) from None


_DIED = object()  # a case whose workers died every time it ran (KilledWorker)


def _nothing(i: int) -> int:
    return i


def scheduler_overhead(where: Where, *, tasks: int = 200) -> float:
    """Seconds per trivial task (submit, run, gather) on ``where``: the scheduler's cost per case,
    for benchmarks/bench_fleet.py."""
    import time

    with _Session(where) as client:
        client.gather(client.map(_nothing, range(20), key=[f"warm-{i}" for i in range(20)]))  # workers warm
        t0 = time.perf_counter()
        client.gather(client.map(_nothing, range(tasks), key=[f"nothing-{i}" for i in range(tasks)]))
        return (time.perf_counter() - t0) / tasks
