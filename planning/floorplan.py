"""Every room of a floor planned in parallel: ``uvc plan FLOOR.yaml --rooms FILE|auto -o DIR``.

:func:`plan_floor` loads the floor map once and reads its rooms file once (or segments
the map once, ``auto``), then makes one job per room. A job extracts its room from the
map by its label (:func:`planning.pipeline.load_room_of_zones`: the geometry ``uvc plan
FLOOR --rooms FILE --room LABEL`` plans, so the same plan hash), and plans, routes and
audits it with :func:`planning.pipeline.make_plan`. Jobs run on a local process pool
(:class:`concurrent.futures.ProcessPoolExecutor`, each worker given the map once when it
starts) or, with ``ray_address``, as tasks of a Ray cluster (the map put in its object
store once; Ray is imported only then).

A worker writes its room's files (:func:`planning.planfile.write_plan`, as one-room
``uvc plan`` writes them, plus :data:`DOSE_RASTER`, the audit's dose for the floor
picture) into a temporary folder of its own and sends their bytes back; the parent
writes them into ``DIR/.LABEL.partial-PID/`` and renames that to ``DIR/LABEL/`` (an
older ``DIR/LABEL/`` is renamed aside first, SIGINT and SIGTERM held during the two
renames), so ``DIR/LABEL/`` is always one whole plan, whatever stops the run.

**Cache.** A room whose ``DIR/LABEL/plan.json`` carries the hash the job computes for
it (:func:`planning.pipeline.plan_identity`: the room's geometry, the settings, the
start) and, if audited, whose :data:`DOSE_RASTER` is there is not planned again: the job returns
"cached" after extracting the room, and the row is read from the saved ``plan.json``.
A changed map, rooms file or setting changes the hash of the rooms it touches only.

Progress: a worker reports ``(label, stage, fraction)`` through a queue (a
:mod:`multiprocessing` ``SimpleQueue`` for the pool, a ``ray.util.queue.Queue`` for Ray), at most
every :data:`REPORT_INTERVAL_S` per stage and at every change of stage; the parent
passes them to ``on_progress`` while it waits, and every finished room to ``on_done``.

A room that fails (nothing reachable, nothing to dose, a solver error, a room of the
file without free cells) is an outcome with its error; the others are still planned. An
interrupt of the parent (KeyboardInterrupt, as the command line's signal handlers raise
it) terminates the workers (pool) or cancels the tasks (Ray), removes the partial folder
being written, and propagates. Workers ignore SIGINT (a terminal's Ctrl-C reaches the
whole process group; the parent decides).

``DIR/floor.json`` (format ``uvc-floor/1``, written atomically when every room is done;
an earlier run's is removed when a run starts) lists every room's
outcome and the totals; ``DIR/floor.png`` (:func:`planning.maps.render.render_floor_dose`)
is the floor map with every planned room's audited dose, its stops and its label.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import shutil
import signal
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import shape

from planning import interrupt
from planning.atomicfile import fsync_dir, write_json_atomic
from planning.dose.audit import RasterTransform
from planning.errors import InputError, PlanningError
from planning.maps.loader import load_map
from planning.maps.occupancy import OccupancyGrid
from planning.maps.rooms import RoomZone, room_zones
from planning.pipeline import PlanRequest, is_geojson, load_room_of_zones, make_plan, plan_identity
from planning.planfile import write_plan

log = logging.getLogger(__name__)

FORMAT = "uvc-floor/1"
#: The audit's dose of a room (dose / threshold on the audit raster), for ``floor.png``:
#: ``ratio`` (float32, NaN outside the room) and the raster's transform.
DOSE_RASTER = "dose_ratio.npz"
#: A worker reports a stage's progress at most this often (s); a new stage at once.
REPORT_INTERVAL_S = 0.25
#: How long the parent waits for news before it looks again (s).
POLL_S = 0.1
#: A Ray address ``HOST:PORT`` is refused when nothing answers on it within this time (s).
RAY_CONNECT_TIMEOUT_S = 3.0
#: Room labels name folders: these characters only, not starting with a dot.
LABEL_PATTERN = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")

#: ``on_progress(label, stage, fraction)``
ProgressEvent = Callable[[str, str, float], None]


@dataclass(frozen=True)
class RoomJob:
    """One room to plan: the request (its room spec names the floor map, the rooms and
    the label), the room's zone, where the zones came from, and the hash of the plan
    saved in ``DIR/LABEL`` (None: none, or incomplete)."""

    label: str
    request: PlanRequest
    zone: RoomZone
    rooms_source: str
    saved_hash: str | None


@dataclass(frozen=True)
class RoomOutcome:
    """What a job sends back: ``status`` ``planned`` (with its files' bytes by name),
    ``cached`` (its saved plan is this plan) or ``failed`` (with ``error``, one line)."""

    label: str
    status: str
    plan_hash: str | None
    files: dict[str, bytes] = field(default_factory=dict, repr=False)
    error: str | None = None
    job_s: float = 0.0


@dataclass(frozen=True)
class RoomRow:
    """A room of the floor as the summary shows it (figures from its ``plan.json``)."""

    label: str
    status: str
    plan_hash: str | None
    area_m2: float
    stops: int | None = None
    dwell_s: float | None = None
    coverage_pct: float | None = None
    audited_coverage_pct: float | None = None
    solve_s: float | None = None
    job_s: float = 0.0
    error: str | None = None
    #: the room's dearest cell (``summary.dearest_cells[0]`` of its plan.json: place, area,
    #: share of the room's dwell by the LP duals, the stops that dose it whole), if any
    dearest: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        return {k: _finite(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class FloorResult:
    rows: list[RoomRow]
    wall_s: float
    files: dict[str, Path]
    executor: str

    @property
    def failed(self) -> list[RoomRow]:
        return [r for r in self.rows if r.status == "failed"]


def _finite(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# ------------------------------------------------------------------ the worker's side
class _Reporter:
    """``progress(stage, fraction)`` of one room, sent on as ``(label, stage, fraction)``
    at most every :data:`REPORT_INTERVAL_S` per stage (a new stage and a stage's end
    always)."""

    def __init__(self, label: str, send: Callable[[tuple[str, str, float]], None]) -> None:
        self.label = label
        self.send = send
        self._stage: str | None = None
        self._sent_at = -math.inf

    def __call__(self, stage: str, fraction: float) -> None:
        now = time.monotonic()
        if stage == self._stage and fraction < 1.0 and now - self._sent_at < REPORT_INTERVAL_S:
            return
        self._stage, self._sent_at = stage, now
        try:
            self.send((self.label, stage, float(fraction)))
        except Exception:  # progress is news, never a reason to fail a plan
            log.debug("progress of %s not sent", self.label, exc_info=True)


def plan_room_job(job: RoomJob, grid: OccupancyGrid, send: Callable[[tuple[str, str, float]], None]) -> RoomOutcome:
    """Plan one room of the floor (in a worker): extract it, compare its hash with the
    saved plan's, plan it if they differ and return its files' bytes. A planning error
    (or any other exception: a bug must not lose the floor) is a ``failed`` outcome."""
    t0 = time.perf_counter()
    report = _Reporter(job.label, send)
    try:
        report("room", 0.0)
        loaded = load_room_of_zones(job.request.room, grid, [job.zone], job.rooms_source)
        digest = plan_identity(job.request, loaded)[3]
        report("room", 1.0)
        if digest == job.saved_hash:
            return RoomOutcome(job.label, "cached", digest, job_s=time.perf_counter() - t0)
        result = make_plan(job.request, progress=report, loaded=loaded)
        report("write", 0.0)
        with tempfile.TemporaryDirectory(prefix="uvc-floor-") as tmp:
            folder = Path(tmp)
            paths = write_plan(folder, result)
            if result.audit is not None:
                t = result.audit.raster_transform
                np.savez_compressed(folder / DOSE_RASTER, ratio=result.audit.raster.astype(np.float32),
                                    transform=np.array([t.x0_m, t.y_top_m, t.spacing_m, t.n_rows, t.n_cols]))
                paths["dose_raster"] = folder / DOSE_RASTER
            files = {p.name: p.read_bytes() for p in paths.values()}
        report("write", 1.0)
        return RoomOutcome(job.label, "planned", result.plan_hash, files, job_s=time.perf_counter() - t0)
    except PlanningError as err:
        return RoomOutcome(job.label, "failed", None, error=str(err), job_s=time.perf_counter() - t0)
    except Exception as err:
        log.exception("room %s: unexpected error", job.label)
        text = " ".join(str(err).split())
        return RoomOutcome(job.label, "failed", None, error=f"internal error: {type(err).__name__}: {text}",
                           job_s=time.perf_counter() - t0)


_worker_state: dict[str, Any] = {}


def _init_pool_worker(grid: OccupancyGrid, news: Any) -> None:
    """A pool worker's start: the map and the news queue kept for its jobs; SIGINT
    ignored and SIGTERM the default (the parent terminates workers), no stop request
    inherited from the parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    interrupt.clear()
    _worker_state["grid"] = grid
    _worker_state["news"] = news


def _pool_job(job: RoomJob) -> RoomOutcome:
    return plan_room_job(job, _worker_state["grid"], _worker_state["news"].put)


def _ray_job(job: RoomJob, grid: OccupancyGrid, news: Any) -> RoomOutcome:
    """A Ray task: ``grid`` comes from the object store (put once), ``news`` is a
    ``ray.util.queue.Queue``."""
    return plan_room_job(job, grid, news.put_nowait)


# ------------------------------------------------------------------ the parent's side
def floor_jobs(base: PlanRequest, out_dir: Path) -> tuple[OccupancyGrid, list[RoomJob]]:
    """The floor map (loaded once) and one job per room of ``base.room.rooms``.

    ``base.room`` names the floor map (``source``, or ``grid`` when given) and the rooms
    (a rooms file or ``"auto"``); its seed, zone and label must be unset. Labels must be
    folder names (:data:`LABEL_PATTERN`); a bad one is an :class:`InputError` naming the
    rooms file."""
    spec = base.room
    if spec.rooms is None:
        raise InputError("a floor plan needs the floor's rooms (a rooms file or auto)", field="--rooms")
    if spec.seed_xy is not None or spec.zone_path is not None or spec.room_label is not None:
        raise InputError("a floor plan plans every room: give no seed, zone or room label", field="--rooms",
                         value=spec.rooms)
    if is_geojson(Path(spec.source)):
        raise InputError("a floor plan needs a map (FLOOR.yaml), not a room polygon", file=spec.source,
                         field="--rooms", value=spec.rooms)
    if base.start_xy is not None or base.end_xy is not None:
        raise InputError("each room of a floor starts at its own default point: give no start or end",
                         field="--start/--end")
    grid = spec.grid if spec.grid is not None else load_map(Path(spec.source), max_pixels=spec.max_pixels)
    zones, rooms_source = room_zones(grid, spec.rooms, spec.closing_radius_m)
    jobs: list[RoomJob] = []
    for zone in zones:
        if not LABEL_PATTERN.match(zone.label):
            raise InputError("a room label names its folder: letters, digits, _ . - only, not starting with a dot",
                             file=None if spec.rooms == "auto" else spec.rooms, field="label", value=zone.label)
        request = replace(base, room=replace(spec, room_label=zone.label, grid=None))
        jobs.append(RoomJob(zone.label, request, zone, rooms_source, saved_hash(out_dir / zone.label)))
    return grid, jobs


def saved_hash(folder: Path) -> str | None:
    """The plan hash of ``folder/plan.json`` when the folder holds a floor room's whole
    plan (an audited plan's :data:`DOSE_RASTER` too), else None."""
    try:
        doc = json.loads((folder / "plan.json").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(doc, dict) or not isinstance(doc.get("summary"), dict):
        return None
    digest = doc.get("plan_hash")
    audited = doc["summary"].get("audited_coverage_pct") is not None
    if not isinstance(digest, str) or (audited and not (folder / DOSE_RASTER).is_file()):
        return None
    return digest


def plan_floor(
    base: PlanRequest,
    out_dir: Path,
    *,
    jobs: int | None = None,
    ray_address: str | None = None,
    on_progress: ProgressEvent | None = None,
    on_done: Callable[[RoomRow], None] | None = None,
    on_start: Callable[[list[str]], None] | None = None,
) -> FloorResult:
    """Plan every room of the floor ``base.room`` names into ``out_dir`` (see the module
    docstring); returns the rows in the rooms file's order, the wall time and the floor
    files written. ``jobs``: the pool's worker count (default: the CPU count), or the
    CPUs of a local Ray cluster (``ray_address="local"``). ``on_start`` is given the
    rooms' labels before the first job starts."""
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    _remove_leftovers(out_dir)
    grid, room_jobs = floor_jobs(base, out_dir)
    files = {"floor": out_dir / "floor.json", "picture": out_dir / "floor.png"}
    for path in files.values():  # an earlier run's summary is not this run's (if it is stopped)
        path.unlink(missing_ok=True)
    workers = max(1, min(jobs or os.cpu_count() or 1, len(room_jobs)))
    rows: dict[str, RoomRow] = {}
    if on_start is not None:
        on_start([j.label for j in room_jobs])

    def finished(outcome: RoomOutcome) -> None:
        row = _settle(out_dir, outcome)
        rows[outcome.label] = row
        if on_done is not None:
            on_done(row)

    if ray_address is None:
        executor = f"process pool ({workers} workers)"
        _run_pool(grid, room_jobs, workers, on_progress, finished)
    else:
        executor = f"ray ({ray_address})"
        _run_ray(grid, room_jobs, ray_address, jobs, on_progress, finished)
    ordered = [rows[j.label] for j in room_jobs]
    wall_s = time.perf_counter() - t0
    write_json_atomic(files["floor"], floor_document(ordered, base, wall_s, executor), indent=1)
    _render_picture(files["picture"], grid, out_dir, ordered, {j.label: j.zone for j in room_jobs})
    return FloorResult(ordered, wall_s, files, executor)


def _run_pool(grid: OccupancyGrid, jobs: Sequence[RoomJob], workers: int, on_progress: ProgressEvent | None,
              finished: Callable[[RoomOutcome], None]) -> None:
    import multiprocessing

    ctx = multiprocessing.get_context()
    # a SimpleQueue's put writes to its pipe before it returns: a room's last report is
    # there before its result, so the drain after a finished job gets it
    news = ctx.SimpleQueue()
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_pool_worker,
                               initargs=(grid, news))
    try:
        pending: dict[Future[RoomOutcome], RoomJob] = {pool.submit(_pool_job, j): j for j in jobs}
        while pending:
            _drain(news, on_progress)
            done, _ = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
            for fut in done:
                job = pending.pop(fut)
                try:
                    outcome = fut.result()
                except Exception as err:  # a worker died (BrokenProcessPool, a pickling error)
                    log.info("room %s: worker failed", job.label, exc_info=True)
                    outcome = RoomOutcome(job.label, "failed", None,
                                          error=f"worker failed: {type(err).__name__}: {' '.join(str(err).split())}")
                _drain(news, on_progress)
                finished(outcome)
        pool.shutdown(wait=True)
    except BaseException:
        _terminate_pool(pool)
        raise
    finally:
        news.close()


def _terminate_pool(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: pending jobs cancelled, running workers terminated (SIGTERM,
    then SIGKILL after a second) and reaped."""
    processes = list(getattr(pool, "_processes", {}).values())  # no public handle on 3.11
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        proc.terminate()
    for proc in processes:
        proc.join(1.0)
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)


def _drain(news: Any, on_progress: ProgressEvent | None) -> None:
    while not news.empty():
        label, stage, fraction = news.get()
        if on_progress is not None:
            on_progress(label, stage, fraction)


def check_ray_address(address: str) -> None:
    """Refuse (one line) a ``HOST:PORT`` (or ``ray://HOST:PORT``) address on which
    nothing answers within :data:`RAY_CONNECT_TIMEOUT_S`; ``local`` and ``auto`` pass."""
    if address in ("local", "auto"):
        return
    hostport = address.removeprefix("ray://")
    host, sep, port_text = hostport.rpartition(":")
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise InputError("expected local, auto, HOST:PORT or ray://HOST:PORT", field="--ray", value=address)
    try:
        with socket.create_connection((host, int(port_text)), timeout=RAY_CONNECT_TIMEOUT_S):
            pass
    except OSError as err:
        raise InputError(f"no Ray cluster answers there ({err.strerror or err})", field="--ray",
                         value=address) from None


def _run_ray(grid: OccupancyGrid, jobs: Sequence[RoomJob], address: str, cpus: int | None,
             on_progress: ProgressEvent | None, finished: Callable[[RoomOutcome], None]) -> None:
    check_ray_address(address)
    try:
        import ray
        from ray.util.queue import Empty as RayEmpty
        from ray.util.queue import Queue as RayQueue
    except ImportError:
        raise InputError("Ray is not installed: pip install 'uvc-mission[cluster]'", field="--ray",
                         value=address) from None
    started = not ray.is_initialized()
    if started:
        try:
            with _signal_handlers_kept():
                _ray_init(ray, address, cpus)
        except BaseException as err:  # whatever stopped the start-up: what init started is shut down
            _ray_shutdown(ray)
            if isinstance(err, SystemExit):
                # Ray's own SIGTERM handler (in place while init runs) raised it: a SIGTERM
                # during start-up stops the plan like any other
                raise interrupt.Interrupted(signal.SIGTERM) from err
            if isinstance(err, Exception):
                raise InputError(f"cannot join the Ray cluster: {type(err).__name__}: {' '.join(str(err).split())}",
                                 field="--ray", value=address) from None
            raise  # an interrupt (SIGINT, the command's SIGTERM)
    refs: dict[Any, RoomJob] = {}
    try:
        news = RayQueue()
        grid_ref = ray.put(grid)
        task = ray.remote(num_cpus=1)(_ray_job)
        refs = {task.remote(j, grid_ref, news): j for j in jobs}
        while refs:
            _drain_ray(news, RayEmpty, on_progress)
            done, _ = ray.wait(list(refs), num_returns=1, timeout=POLL_S)
            for ref in done:
                job = refs.pop(ref)
                try:
                    outcome = ray.get(ref)
                except Exception as err:  # a task or its worker failed (RayTaskError, WorkerCrashedError)
                    log.info("room %s: ray task failed", job.label, exc_info=True)
                    outcome = RoomOutcome(job.label, "failed", None,
                                          error=f"worker failed: {type(err).__name__}: {' '.join(str(err).split())}")
                _drain_ray(news, RayEmpty, on_progress)
                finished(outcome)
    except BaseException:
        for ref in refs:
            try:
                ray.cancel(ref, force=True)
            except Exception:
                log.debug("cancel failed", exc_info=True)
        raise
    finally:
        if started:
            ray.shutdown()


def _ray_shutdown(ray: Any) -> None:
    """``ray.shutdown`` after a start-up that did not finish (it stops what ``init`` had
    started; a failure to is logged, the start-up's own error is the one told)."""
    try:
        with _signal_handlers_kept():
            ray.shutdown()
    except Exception:
        log.debug("ray.shutdown after a failed start-up failed", exc_info=True)


def _ray_init(ray: Any, address: str, cpus: int | None) -> None:
    if address == "local":
        # address "local": a new cluster of this process's own, even when `ray start` left
        # one running on this machine (with no address Ray would join that one)
        ray.init(address="local", num_cpus=cpus or os.cpu_count() or 1, include_dashboard=False,
                 log_to_driver=False)
    else:
        ray.init(address=address, log_to_driver=False)


@contextmanager
def _signal_handlers_kept() -> Iterator[None]:
    """The Python handlers of SIGINT and SIGTERM put back after the block: ``ray.init``
    installs its own SIGTERM handlers (one in Python that raises SystemExit while it runs,
    then its core worker's, which logs and exits with 1), so a
    SIGTERM would leave the tasks running and the partial folder behind instead of
    stopping the plan (tasks cancelled, the cluster it started shut down, exit 130)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            if handler is not None:
                signal.signal(sig, handler)


def _drain_ray(news: Any, empty: type[Exception], on_progress: ProgressEvent | None) -> None:
    while True:
        try:
            label, stage, fraction = news.get_nowait()
        except empty:
            return
        if on_progress is not None:
            on_progress(label, stage, fraction)


# ------------------------------------------------------------------ files
def _remove_leftovers(out_dir: Path) -> None:
    """Partial and set-aside room folders an earlier run left when it was killed."""
    for path in out_dir.glob(".*.partial-*"):
        shutil.rmtree(path, ignore_errors=True)
    for path in out_dir.glob(".*.old-*"):
        shutil.rmtree(path, ignore_errors=True)


@contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM held (delivered after the block) in the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held = {signal.SIGINT, signal.SIGTERM}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def write_room_folder(out_dir: Path, label: str, files: dict[str, bytes]) -> Path:
    """``files`` as ``out_dir/label/``, all or nothing: written and fsync'd into a
    partial folder, then renamed into place (an older folder set aside and removed)."""
    final = out_dir / label
    partial = out_dir / f".{label}.partial-{os.getpid()}"
    old = out_dir / f".{label}.old-{os.getpid()}"
    shutil.rmtree(partial, ignore_errors=True)
    try:
        partial.mkdir()
        for name, data in files.items():
            with (partial / name).open("wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
        fsync_dir(partial)
        with _signals_held():
            if final.exists():
                os.rename(final, old)
            os.rename(partial, final)
        fsync_dir(out_dir)
    finally:
        shutil.rmtree(partial, ignore_errors=True)
    shutil.rmtree(old, ignore_errors=True)
    return final


def _settle(out_dir: Path, outcome: RoomOutcome) -> RoomRow:
    """Write a planned room's folder; the row of any outcome (a cached or planned room's
    figures read from its plan.json). A failed room's stale folder is removed (every
    room folder holds the plan of the current inputs)."""
    folder = out_dir / outcome.label
    if outcome.status == "failed":
        if folder.exists():
            stale = out_dir / f".{outcome.label}.old-{os.getpid()}"
            with _signals_held():
                os.rename(folder, stale)
            shutil.rmtree(stale, ignore_errors=True)
        return RoomRow(outcome.label, "failed", None, math.nan, job_s=outcome.job_s, error=outcome.error)
    if outcome.status == "planned":
        write_room_folder(out_dir, outcome.label, outcome.files)
    doc = json.loads((folder / "plan.json").read_text(encoding="utf-8"))
    s = doc["summary"]
    return RoomRow(
        label=outcome.label, status=outcome.status, plan_hash=outcome.plan_hash, area_m2=float(s["room_area_m2"]),
        stops=int(s["stops"]), dwell_s=float(s["dwell_s"]), coverage_pct=s.get("coverage_pct"),
        audited_coverage_pct=s.get("audited_coverage_pct"), solve_s=s.get("solve_s"), job_s=outcome.job_s,
        dearest=(s.get("dearest_cells") or [None])[0],
    )


def floor_totals(rows: Sequence[RoomRow]) -> dict[str, Any]:
    """Totals over the rooms planned or cached: area, stops, dwell, solve time, and the
    claimed and audited coverage weighted by room area."""
    ok = [r for r in rows if r.status != "failed"]
    area = sum(r.area_m2 for r in ok)

    def weighted(key: str) -> float | None:
        values = [(getattr(r, key), r.area_m2) for r in ok]
        if not values or any(v is None for v, _ in values) or area <= 0:
            return None
        return float(sum(v * a for v, a in values) / area)

    return {
        "rooms": len(rows), "planned": sum(r.status == "planned" for r in rows),
        "cached": sum(r.status == "cached" for r in rows), "failed": sum(r.status == "failed" for r in rows),
        "area_m2": area, "stops": sum(r.stops or 0 for r in ok), "dwell_s": sum(r.dwell_s or 0.0 for r in ok),
        "coverage_pct": weighted("coverage_pct"), "audited_coverage_pct": weighted("audited_coverage_pct"),
        "solve_s": sum(r.solve_s or 0.0 for r in ok),
    }


def floor_document(rows: Sequence[RoomRow], base: PlanRequest, wall_s: float, executor: str) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "map": str(base.room.source),
        "rooms_source": base.room.rooms,
        "executor": executor,
        "wall_s": wall_s,
        "rooms": [r.to_json() for r in rows],
        "total": {k: _finite(v) for k, v in floor_totals(rows).items()},
    }


def _render_picture(path: Path, grid: OccupancyGrid, out_dir: Path, rows: Sequence[RoomRow],
                    zones: dict[str, RoomZone]) -> None:
    """``floor.png`` from the room folders (plan.json and :data:`DOSE_RASTER`), written
    to a temporary name and renamed into place."""
    from planning.maps.render import FloorRoom, render_floor_dose

    rooms: list[FloorRoom] = []
    for row in rows:
        if row.status == "failed":
            rooms.append(FloorRoom(row.label, zones[row.label].geometry, failed=True))
            continue
        folder = out_dir / row.label
        doc = json.loads((folder / "plan.json").read_text(encoding="utf-8"))
        stops = np.array([[w["x"], w["y"]] for w in doc["waypoints"]], dtype=np.float64).reshape(-1, 2)
        dwell = np.array([w["dwell_s"] for w in doc["waypoints"]], dtype=np.float64)
        if not (folder / DOSE_RASTER).is_file():  # not audited (--no-audit, a lower bound)
            rooms.append(FloorRoom(row.label, shape(doc["room"]), stops_xy=stops, dwell_s=dwell))
            continue
        with np.load(folder / DOSE_RASTER) as npz:
            ratio = np.asarray(npz["ratio"], dtype=np.float64)
            x0, y_top, spacing, n_rows, n_cols = (float(v) for v in npz["transform"])
        rooms.append(FloorRoom(row.label, shape(doc["room"]), ratio,
                               RasterTransform(x0, y_top, spacing, int(n_rows), int(n_cols)), stops, dwell))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.png")
    render_floor_dose(tmp, grid, rooms)
    os.replace(tmp, path)
