"""Run one job per seed, serially, on local worker processes, or on a Ray cluster.

Every number this project reports is a rate over seeded simulation episodes, and each seed is
independent: a sweep hands seeds to workers in order and gives back one ``SeedResult`` per seed,
ordered as the seeds were given, whichever worker finished first. A job is a small picklable
description of the work (``SeedJob``): ``setup`` builds the expensive state once per worker
(a simulator, a loaded policy), ``run`` does one seed. A seed whose ``run`` raises, or whose
worker process dies under it (a segfault, the OOM killer), fails alone with the reason; a
replacement worker takes the remaining seeds. A ``setup`` that fails is a configuration error and
stops the sweep (``SweepError``): it would fail every seed the same way.

Backends: ``workers=1`` runs in this process (no pickling, today's behaviour); ``workers>1``
starts that many ``spawn`` processes, each limited to ``threads`` torch/OpenMP threads; ``ray=``
``"local"`` starts a private Ray instance for the sweep, ``"auto"`` or an address joins a running
cluster (every node needs robomatch-bt installed: ``pip install robomatch-bt[cluster]``).
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import sys
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

log = logging.getLogger(__name__)


class SweepError(RuntimeError):
    """The sweep cannot go on (a job's ``setup`` failed, or the backend is unavailable)."""


class SeedJob:
    """Per-seed work: ``setup`` once per worker, then ``run(seed)`` for each seed it is given.

    Subclasses are plain picklable objects (dataclasses of paths, names and numbers); state built
    by ``setup`` lives on the instance inside the worker and is never sent back.
    """

    def setup(self) -> None:
        """Build what every seed needs (simulator, policy); runs in the worker."""

    def run(self, seed: int) -> Any:
        """One seed's result (picklable)."""
        raise NotImplementedError

    def close(self) -> None:
        """Release what ``setup`` built."""


@dataclass
class SeedResult:
    seed: int
    value: Any = None
    error: str | None = None
    """Why this seed has no value: the exception ``run`` raised, or how its worker died."""

    @property
    def ok(self) -> bool:
        return self.error is None


ResultCallback = Callable[[SeedResult], None]
StopRule = Callable[[list[SeedResult]], bool]
"""Given the results so far (in completion order): True stops handing out further seeds."""


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_sweep(
    job: SeedJob,
    seeds: Iterable[int],
    *,
    workers: int = 1,
    ray: str | None = None,
    threads: int = 1,
    on_result: ResultCallback | None = None,
    until: StopRule | None = None,
) -> list[SeedResult]:
    """Run ``job`` on every seed (see the module docstring); results in the order of ``seeds``.

    ``until`` is asked before each further seed is handed out; seeds already running finish.
    ``threads`` caps torch/OpenMP threads in each worker process (not in-process runs).
    """
    order = [int(s) for s in seeds]
    if len(set(order)) != len(order):
        raise ValueError("a sweep's seeds must be distinct")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if ray is not None:
        done = _run_ray(job, order, ray, workers, threads, on_result, until)
    elif workers == 1 or len(order) <= 1:
        done = _run_here(job, order, on_result, until)
    else:
        done = _run_processes(job, order, min(workers, len(order)), threads, on_result, until)
    rank = {s: i for i, s in enumerate(order)}
    return sorted(done, key=lambda r: rank[r.seed])


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def _finish(result: SeedResult, done: list[SeedResult], on_result: ResultCallback | None) -> None:
    if result.error is not None:
        log.warning("seed %d failed: %s", result.seed, result.error)
    done.append(result)
    if on_result is not None:
        on_result(result)


def _run_here(
    job: SeedJob, order: list[int], on_result: ResultCallback | None, until: StopRule | None
) -> list[SeedResult]:
    done: list[SeedResult] = []
    try:
        job.setup()
    except Exception as exc:
        raise SweepError(f"could not set the job up: {_describe(exc)}") from exc
    try:
        for seed in order:
            if until is not None and until(done):
                break
            try:
                result = SeedResult(seed, job.run(seed))
            except Exception as exc:  # one seed fails; the sweep goes on
                log.debug("seed %d raised", seed, exc_info=True)
                result = SeedResult(seed, error=_describe(exc))
            _finish(result, done, on_result)
    finally:
        job.close()
    return done


# -- local worker processes ---------------------------------------------------------------


def _worker_main(conn: Connection, job: SeedJob, threads: int) -> None:
    """A worker process: set up once, then answer seeds until told to stop (``None``)."""
    import signal

    # The parent owns Ctrl-C: it stops the sweep and then the workers. SIGTERM (the parent
    # stopping us) unwinds through the job's own clean-up (a half-written episode is discarded).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    # Read by torch and OpenMP when the job first imports them (importing torch here would cost
    # every worker a second and a half even for jobs that never use it).
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(threads)
    try:
        job.setup()
    except Exception as exc:
        conn.send(("fatal", None, f"could not set the job up: {_describe(exc)}\n{traceback.format_exc()}"))
        return
    _limit_torch_threads(threads)
    try:
        while True:
            seed = conn.recv()
            if seed is None:
                break
            try:
                conn.send(("ok", seed, job.run(seed)))
            except Exception as exc:
                conn.send(("error", seed, _describe(exc)))
    except (EOFError, BrokenPipeError):  # the parent went away
        pass
    finally:
        job.close()


def _limit_torch_threads(threads: int) -> None:
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(threads)


@dataclass
class _Worker:
    process: Any
    conn: Connection
    seed: int | None = None


def _exit_reason(code: int | None) -> str:
    if code is None:
        return "worker process stopped answering"
    if code < 0:
        import signal

        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"worker process killed by {name}"
    return f"worker process exited with code {code}"


def _run_processes(
    job: SeedJob,
    order: list[int],
    n: int,
    threads: int,
    on_result: ResultCallback | None,
    until: StopRule | None,
) -> list[SeedResult]:
    ctx = mp.get_context("spawn")
    pending = list(reversed(order))
    done: list[SeedResult] = []
    workers: list[_Worker] = []

    def start() -> _Worker:
        parent, child = ctx.Pipe()
        p = ctx.Process(target=_worker_main, args=(child, job, threads), daemon=True, name="robomatch-sweep")
        p.start()
        child.close()
        return _Worker(p, parent)

    def hand_out(w: _Worker) -> bool:
        if not pending or (until is not None and until(done)):
            return False
        seed = pending.pop()
        try:
            w.conn.send(seed)
        except OSError:  # it died between two seeds: the seed goes back
            pending.append(seed)
            return False
        w.seed = seed
        log.debug("seed %d -> worker %d", seed, w.process.pid)
        return True

    def retire(w: _Worker) -> None:
        """Stop ``w`` (or bury it) and start a replacement while seeds remain."""
        workers.remove(w)
        alive = w.process.is_alive()
        if alive:
            with contextlib.suppress(OSError):
                w.conn.send(None)
            w.process.join(10)
        else:
            w.process.join(1)
        w.conn.close()
        if pending and not (until is not None and until(done)):
            fresh = start()
            workers.append(fresh)
            if not hand_out(fresh):
                retire(fresh)

    try:
        for _ in range(n):
            workers.append(start())
        for w in list(workers):
            if not hand_out(w):
                retire(w)
        while workers:
            ready = wait([w.conn for w in workers] + [w.process.sentinel for w in workers])
            for w in list(workers):
                if w not in workers:
                    continue
                message = None
                if w.conn in ready:
                    try:
                        message = w.conn.recv()
                    except (EOFError, OSError):
                        message = None
                elif w.process.sentinel not in ready:
                    continue
                if message is not None:
                    kind, seed, payload = message
                    if kind == "fatal":
                        raise SweepError(payload.splitlines()[0])
                    result = SeedResult(seed, payload) if kind == "ok" else SeedResult(seed, error=payload)
                    w.seed = None
                    _finish(result, done, on_result)
                    if not (w.process.is_alive() and hand_out(w)):
                        retire(w)
                    continue
                # The process died (or closed its pipe) without answering its seed.
                w.process.join(1)
                if w.seed is not None:
                    _finish(SeedResult(w.seed, error=_exit_reason(w.process.exitcode)), done, on_result)
                    w.seed = None
                if w.process.is_alive():
                    w.process.terminate()
                retire(w)
    finally:
        for w in workers:
            if w.process.is_alive():
                w.process.terminate()
        for w in workers:
            w.process.join(5)
            log.debug("worker %d exited with %s", w.process.pid, w.process.exitcode)
            if w.process.is_alive():  # pragma: no cover - a worker ignoring SIGTERM
                w.process.kill()
                w.process.join()
    return done


# -- Ray -------------------------------------------------------------------------------------


class _RayWorker:
    """A Ray actor holding one set-up job."""

    def __init__(self, job: SeedJob, threads: int) -> None:
        self.job = job
        self.threads = threads
        self.ready = False

    def run(self, seed: int) -> tuple[str, int, Any]:
        if not self.ready:
            try:
                self.job.setup()
            except Exception as exc:
                return "fatal", seed, f"could not set the job up: {_describe(exc)}"
            _limit_torch_threads(self.threads)
            self.ready = True
        try:
            return "ok", seed, self.job.run(seed)
        except Exception as exc:
            return "error", seed, _describe(exc)


def _run_ray(
    job: SeedJob,
    order: list[int],
    address: str,
    workers: int,
    threads: int,
    on_result: ResultCallback | None,
    until: StopRule | None,
) -> list[SeedResult]:
    try:
        import ray
    except ImportError:
        raise SweepError(
            "--ray needs the 'ray' package: pip install 'robomatch-bt[cluster]' (or pip install ray)"
        ) from None
    local = address == "local"
    started_here = not ray.is_initialized()
    if started_here:
        env_vars = {"OMP_NUM_THREADS": str(threads), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
        if local:  # the workers import what this process can (as spawned processes do)
            env_vars["PYTHONPATH"] = os.pathsep.join(p for p in sys.path if p and os.path.isdir(p))
        env = {"env_vars": env_vars}
        if local:
            ray.init(num_cpus=workers * threads, include_dashboard=False, runtime_env=env, log_to_driver=False)
        else:
            ray.init(address=address, runtime_env=env, log_to_driver=False)
    try:
        n = workers if local else max(1, int(ray.cluster_resources().get("CPU", workers)) // threads)
        n = min(n, len(order))
        actor_class = ray.remote(num_cpus=threads, max_restarts=0)(_RayWorker)
        pending = list(reversed(order))
        done: list[SeedResult] = []
        running: dict[Any, tuple[Any, int]] = {}

        def hand_out(actor: Any) -> None:
            if pending and not (until is not None and until(done)):
                seed = pending.pop()
                running[actor.run.remote(seed)] = (actor, seed)

        for _ in range(n):
            hand_out(actor_class.remote(job, threads))
        while running:
            ready, _ = ray.wait(list(running), num_returns=1)
            ref = ready[0]
            actor, seed = running.pop(ref)
            try:
                kind, _, payload = ray.get(ref)
            except ray.exceptions.RayActorError as exc:
                _finish(SeedResult(seed, error=f"Ray worker died: {str(exc).splitlines()[0]}"), done, on_result)
                hand_out(actor_class.remote(job, threads))
                continue
            except ray.exceptions.RayError as exc:
                _finish(SeedResult(seed, error=f"Ray: {str(exc).splitlines()[0]}"), done, on_result)
                hand_out(actor)
                continue
            if kind == "fatal":
                raise SweepError(payload)
            _finish(SeedResult(seed, payload) if kind == "ok" else SeedResult(seed, error=payload), done, on_result)
            hand_out(actor)
        return done
    finally:
        if started_here:
            ray.shutdown()


def parse_workers(text: str) -> int:
    """``--workers`` value: a positive integer or ``auto`` (the number of cores)."""
    if text.strip().lower() == "auto":
        return default_workers()
    try:
        n = int(text)
    except ValueError:
        raise ValueError(f"--workers must be a positive integer or 'auto', got {text!r}") from None
    if n < 1:
        raise ValueError(f"--workers must be a positive integer or 'auto', got {text!r}")
    return n
