"""Run independent items over worker processes: a local process pool, or actors on a Ray cluster.

    for r in run_parallel(fn, items, ParallelConfig(backend="ray", workers=8)):
        ...  # r.index, r.value or r.error, r.attempts, as items finish (any order)

``fn(item)`` must be a module-level function (or a `functools.partial` of one) so that it pickles by
reference; a worker process lives for the whole run, so what ``fn`` caches in module globals (an env: its
creation costs seconds) is reused by the items that worker runs next.

- ``process`` (default): a ``spawn`` multiprocessing pool on this machine (one worker: this process).
- ``ray``: one actor per worker (one CPU each) on the cluster at ``ray_address`` (``auto``: the running
  cluster this machine belongs to, else a local one started for the run). An actor that crashes or loses
  its node, or an item running past ``item_timeout`` seconds (its actor is killed), gets a fresh actor,
  and the item is retried ``retries`` times before it comes back as an error. Nothing here imports Ray
  unless that backend is chosen; install it with ``pip install -e .[cluster]``.

An exception raised by ``fn`` itself is not retried (it would raise again): it comes back as the item's
error, on either backend.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import signal
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any

BACKENDS = ("process", "ray")


@dataclass(frozen=True)
class ParallelConfig:
    backend: str = "process"
    """"process" (a local multiprocessing pool) or "ray" (actors on a Ray cluster)."""
    workers: int = 2
    ray_address: str = "auto"
    """Ray only: "auto" (the running cluster, else a local one), "local" (always a new local one) or a
    head's ``HOST:PORT``."""
    item_timeout: float | None = None
    """Ray only: seconds one item may run before its actor is killed and the item retried (None: no limit)."""
    retries: int = 1
    """Ray only: times an item whose actor crashed, was lost with its node or timed out is run again."""

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.workers < 1:
            raise ValueError(f"workers must be at least 1, got {self.workers}")
        if self.item_timeout is not None and self.item_timeout <= 0:
            raise ValueError(f"item_timeout must be positive seconds, got {self.item_timeout}")


@dataclass
class ItemResult:
    index: int
    """Position of the item in the input."""
    value: Any = None
    error: str | None = None
    """Why the item has no value: what ``fn`` raised, or that its worker crashed or it timed out."""
    attempts: int = 1


class BackendUnavailable(RuntimeError):
    """The chosen backend cannot run here (Ray not installed, or no cluster at the address)."""


class GenerationError(RuntimeError):
    """Some items of a generator run failed (the others' outputs are written)."""


def add_parallel_arguments(parser: argparse.ArgumentParser, workers: int = 2) -> None:
    """``--workers``, ``--backend``, ``--ray-address`` and ``--item-timeout``, for `config_from_args`."""
    parser.add_argument("--workers", type=int, default=workers, help=f"worker processes (default {workers})")
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="process",
        help="process: a pool on this machine (default); ray: one actor per worker on a Ray cluster "
        "(needs pip install -e .[cluster])",
    )
    parser.add_argument(
        "--ray-address",
        default="auto",
        help="with --backend ray: the head's HOST:PORT, 'auto' (the running cluster, else a local one; "
        "default) or 'local'",
    )
    parser.add_argument(
        "--item-timeout",
        type=float,
        default=None,
        help="with --backend ray: seconds one item may run before its worker is replaced and the item "
        "retried once (default: no limit)",
    )


def config_from_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> ParallelConfig:
    """The `ParallelConfig` of parsed `add_parallel_arguments` flags (a bad value is a usage error)."""
    if args.backend == "process" and args.item_timeout is not None:
        parser.error("--item-timeout needs --backend ray (the process pool does not replace workers)")
    try:
        config = ParallelConfig(args.backend, args.workers, args.ray_address, args.item_timeout)
    except ValueError as e:
        parser.error(f"--{str(e).split()[0].replace('_', '-')}: {e}")
    if config.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            parser.error("--backend ray needs Ray: pip install -e .[cluster]")
    return config


def run_parallel(
    fn: Callable[[Any], Any], items: Iterable[Any], config: ParallelConfig = ParallelConfig()
) -> Iterator[ItemResult]:
    """``fn(item)`` for every item on ``config.workers`` workers, yielded as each finishes."""
    items = list(items)
    if not items:
        return iter(())
    if config.backend == "ray":
        return _run_ray(fn, items, config)
    return _run_pool(fn, items, config)


def progress_bar(total: int, desc: str | None = None, disable: bool = False):
    """A tqdm bar on stderr: items done of ``total``, elapsed and estimated time (and what the caller
    puts in its postfix); lines printed with its ``write`` do not break it."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="item", dynamic_ncols=True, mininterval=2.0, disable=disable)


def run_episodes(
    fn: Callable[[int], Any], episodes: int, config: ParallelConfig, desc: str, progress: bool = True
) -> list[Any]:
    """``fn(e)`` for e = 0 … episodes − 1 (a generator's episodes), with a progress bar; the values in
    episode order. Raises `GenerationError` naming every failed episode once all have run."""
    values, failed = [None] * episodes, []
    with progress_bar(episodes, desc, disable=not progress) as bar:
        for r in run_parallel(fn, range(episodes), config):
            if r.error is not None:
                failed.append((r.index, r.error))
                bar.write(f"episode {r.index} failed: {r.error.splitlines()[0]}")
            values[r.index] = r.value
            bar.set_postfix(failed=len(failed), refresh=False)
            bar.update()
    if failed:
        first = failed[0][1].strip()
        raise GenerationError(
            f"{len(failed)} of {episodes} episodes failed (episodes {sorted(i for i, _ in failed)}); "
            f"the others are written. First error: {first}"
        )
    return values


def _call(fn: Callable[[Any], Any], index: int, item: Any) -> ItemResult:
    try:
        return ItemResult(index, fn(item))
    except Exception as e:
        return ItemResult(index, error=f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=-3)}")


def _call_packed(args: tuple) -> ItemResult:
    return _call(*args)


def _run_pool(fn, items: list, config: ParallelConfig) -> Iterator[ItemResult]:
    if config.workers == 1:  # in this process: nothing to gain from a child
        yield from (_call(fn, i, item) for i, item in enumerate(items))
        return
    with mp.get_context("spawn").Pool(min(config.workers, len(items))) as pool:
        yield from pool.imap_unordered(_call_packed, [(fn, i, item) for i, item in enumerate(items)])


# --- Ray ----------------------------------------------------------------------------------------------
class _Worker:
    """A Ray actor: one process that runs items one after the other (and keeps what they cache)."""

    def run(self, fn, index: int, item) -> ItemResult:
        return _call(fn, index, item)

    def pid(self) -> int:
        return os.getpid()


def connect_ray(address: str = "auto", num_cpus: int | None = None) -> None:
    """Join the Ray cluster at ``address`` ("auto": the running one, else start a local one with
    ``num_cpus``; "local": always a local one). A no-op when this process is already connected."""
    try:
        import ray
    except ImportError as e:
        raise BackendUnavailable("the ray backend needs Ray: pip install -e .[cluster]") from e
    if ray.is_initialized():
        return
    quiet = dict(log_to_driver=False, logging_level="ERROR", include_dashboard=False)
    # ray.init installs its own SIGTERM handler (exit 15): the caller's (a benchmark's "stop, write the
    # aggregates, exit 130") must stay in charge
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if address == "local":
            ray.init(num_cpus=num_cpus, **quiet)
            return
        try:
            ray.init(address=address, **quiet)
        except ConnectionError as e:
            if address != "auto":
                raise BackendUnavailable(f"no Ray cluster at {address!r}: {e}") from e
            ray.init(num_cpus=num_cpus, **quiet)
    finally:
        if threading.current_thread() is threading.main_thread():
            for s, handler in handlers.items():
                signal.signal(s, handler)


def _run_ray(fn, items: list, config: ParallelConfig) -> Iterator[ItemResult]:
    import ray
    from ray.exceptions import GetTimeoutError, RayActorError, RayError, RayTaskError

    connect_ray(config.ray_address, num_cpus=max(config.workers, os.cpu_count() or 1))
    worker_cls = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(_Worker)
    pending = deque(range(len(items)))
    attempts = [0] * len(items)
    running: dict = {}  # item ObjectRef -> [actor, index, start time (None until the actor is up)]
    starting: dict = {}  # the ping ObjectRef of an actor not yet up -> its item's ObjectRef

    def submit(actor, new: bool = False) -> None:
        if not pending:  # nothing left for this actor
            ray.kill(actor)
            return
        i = pending.popleft()
        attempts[i] += 1
        ping = actor.pid.remote() if new else None  # an actor's tasks run in order: the ping comes first
        ref = actor.run.remote(fn, i, items[i])
        running[ref] = [actor, i, None if new else time.monotonic()]
        if ping is not None:
            starting[ping] = ref

    def lost(i: int, why: str) -> ItemResult | None:
        """The item's worker is gone: run it again on a fresh one, or give up with ``why``."""
        retry = attempts[i] <= config.retries
        if retry:
            pending.appendleft(i)
        if pending:
            submit(worker_cls.remote(), new=True)
        return None if retry else ItemResult(i, error=why, attempts=attempts[i])

    try:
        for _ in range(min(config.workers, len(items))):
            submit(worker_cls.remote(), new=True)
        while running:
            wait = None
            started = [t for _, _, t in running.values() if t is not None]
            if config.item_timeout is not None and started:
                wait = max(0.0, min(started) + config.item_timeout - time.monotonic())
            ready, _ = ray.wait([*starting, *running], num_returns=1, timeout=wait)
            if not ready:  # the oldest item ran out of time
                now = time.monotonic()
                for ref, (actor, i, t) in list(running.items()):
                    if t is not None and now - t >= config.item_timeout:
                        del running[ref]
                        ray.kill(actor)
                        why = f"timed out after {config.item_timeout:g} s on {attempts[i]} attempts"
                        if (result := lost(i, why)) is not None:
                            yield result
                continue
            ref = ready[0]
            if ref in starting:  # an actor is up: its item's clock starts
                item_ref = starting.pop(ref)
                if item_ref in running:
                    running[item_ref][2] = time.monotonic()
                continue
            actor, i, _ = running.pop(ref)
            try:
                result = ray.get(ref, timeout=60)
            except RayTaskError as e:  # fn raised outside _call's guard (e.g. unpicklable value)
                result = ItemResult(i, error=str(e))
            except (RayActorError, GetTimeoutError, RayError) as e:
                why = f"worker lost on {attempts[i]} attempts ({type(e).__name__}: {str(e).splitlines()[0]})"
                if (result := lost(i, why)) is not None:
                    yield result
                continue
            result.attempts = attempts[i]
            yield result
            submit(actor)
    finally:
        for actor, _, _ in running.values():
            ray.kill(actor)
        starting.clear()
