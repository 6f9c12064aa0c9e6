"""Generated scenes of the env: a process-wide cache, and their generation ahead of time.

Generating a scene takes seconds, so the envs of a process share the scenes they generated
(:func:`generated_scene`, keyed by ``(scenario, seed, preset, duration_s)``; generation is
deterministic in that key, so a cached scene changes nothing but the time). :func:`prefetch`
generates the scenes an env will ask for next in a background worker process (a daemon thread
inside daemonic processes such as vector-env workers, which cannot start children), so that
``reset`` finds them ready.
"""

from __future__ import annotations

import collections
import concurrent.futures
import multiprocessing
import os
import threading
from multiprocessing.connection import Connection
from typing import Any

from scenegym.scene import Scene
from scenegym.world import generate_scene

__all__ = ["SCENE_CACHE_SIZE", "clear_scene_cache", "generated_scene", "prefetch"]


#: Generated scenes by ``(scenario, seed, preset, duration_s)``, shared by the envs of a process.
#: Generation is deterministic in that key, so reusing a scene changes nothing but the time:
#: ``check_env`` and ``reset(seed=s)`` loops regenerate the same scene many times otherwise.
_SCENE_CACHE: collections.OrderedDict[tuple[Any, ...], Scene] = collections.OrderedDict()
SCENE_CACHE_SIZE = 8


def _generate(scenario: str, seed: int, preset: str, duration_s: float) -> Scene:
    return generate_scene(scenario, seed=seed, preset=preset, duration_s=duration_s)


def _worker_loop(tasks: Connection, results: Connection) -> None:
    """The prefetch worker: generate the keys asked for, in order, skipping cancelled ones.

    ``tasks`` brings ``("generate", key, args)`` and ``("cancel", key, None)``; each generated
    key goes back on ``results`` as ``(key, scene, None)`` or ``(key, None, exception)``.
    """
    queue: collections.OrderedDict[tuple[Any, ...], tuple[Any, ...]] = collections.OrderedDict()
    while True:
        try:
            while not queue or tasks.poll():
                kind, key, args = tasks.recv()
                if kind == "generate":
                    queue[key] = args
                else:
                    queue.pop(key, None)
        except (EOFError, OSError):  # the env's process closed the pipe or exited
            return
        key, args = queue.popitem(last=False)
        try:
            reply: tuple[Any, ...] = (key, _generate(*args), None)
        except Exception as exc:  # sent back: the reset that needs the scene raises it
            reply = (key, None, exc)
        try:
            results.send(reply)
        except (EOFError, OSError):
            return
        except Exception as exc:  # an exception that does not pickle: its text then
            results.send((key, None, RuntimeError(f"generating {key} failed: {exc!r}")))


class _SceneWorker:
    """One background generator of scenes per process, for ``prefetch``.

    A daemonic subprocess (killed, not waited for, when the process exits), or a daemon thread
    inside a daemonic process (an ``AsyncVectorEnv`` worker), which may not start children.
    A subprocess starts with ``forkserver`` (``spawn`` where there is none), never ``fork``.
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.futures: dict[tuple[Any, ...], concurrent.futures.Future[Scene]] = {}
        self.in_thread = multiprocessing.current_process().daemon
        self.alive = True
        self.process: Any = None
        if self.in_thread:
            task_r, self.tasks = multiprocessing.Pipe(duplex=False)
            self.results, result_w = multiprocessing.Pipe(duplex=False)
            worker = threading.Thread(
                target=_worker_loop, args=(task_r, result_w), name="scenegym-prefetch", daemon=True
            )
            worker.start()
        else:
            methods = multiprocessing.get_all_start_methods()
            ctx: Any = multiprocessing.get_context(
                "forkserver" if "forkserver" in methods else "spawn"
            )
            task_r, self.tasks = ctx.Pipe(duplex=False)
            self.results, result_w = ctx.Pipe(duplex=False)
            self.process = ctx.Process(
                target=_worker_loop, args=(task_r, result_w), name="scenegym-prefetch", daemon=True
            )
            self.process.start()
            task_r.close()  # the child's ends: a dead child is then an EOF here
            result_w.close()
        collector = threading.Thread(target=self._collect, name="scenegym-prefetch-results")
        collector.daemon = True
        collector.start()

    def _collect(self) -> None:
        while True:
            try:
                key, scene, exc = self.results.recv()
            except (EOFError, OSError):  # the worker died: fail what it was asked
                with self.lock:
                    self.alive = False
                    futures, self.futures = self.futures, {}
                for lost in futures.values():
                    if lost.set_running_or_notify_cancel():
                        lost.set_exception(RuntimeError("the prefetch worker stopped"))
                return
            with self.lock:
                future = self.futures.pop(key, None)
            if future is not None and future.set_running_or_notify_cancel():
                if exc is None:
                    future.set_result(scene)
                else:
                    future.set_exception(exc)

    def submit(
        self, key: tuple[Any, ...], args: tuple[Any, ...]
    ) -> concurrent.futures.Future[Scene]:
        future: concurrent.futures.Future[Scene] = concurrent.futures.Future()
        with self.lock:
            self.futures[key] = future
            self.tasks.send(("generate", key, args))
        return future

    def cancel(self, key: tuple[Any, ...]) -> None:
        with self.lock:
            future = self.futures.pop(key, None)
            if future is not None:
                future.cancel()
                self.tasks.send(("cancel", key, None))


#: Scenes asked of the prefetch worker, by cache key, and the worker; a forked child (of a
#: process with a worker) starts afresh.
_PENDING: dict[tuple[Any, ...], concurrent.futures.Future[Scene]] = {}
_WORKER: _SceneWorker | None = None
_WORKER_PID = -1


def _pending() -> dict[tuple[Any, ...], concurrent.futures.Future[Scene]]:
    """The background generations of this process (forgetting a parent's after a fork)."""
    global _WORKER, _WORKER_PID
    if _WORKER_PID != os.getpid():
        _PENDING.clear()
        _WORKER, _WORKER_PID = None, os.getpid()
    return _PENDING


def _cancel(key: tuple[Any, ...]) -> None:
    future = _pending().pop(key, None)
    if future is not None and _WORKER is not None:
        _WORKER.cancel(key)


def clear_scene_cache() -> None:
    """Forget the generated scenes kept for reuse and those being prefetched."""
    _SCENE_CACHE.clear()
    for key in list(_pending()):
        _cancel(key)


def prefetch(keys: list[tuple[Any, ...]], stale: set[tuple[Any, ...]]) -> None:
    """Generate ``keys`` in the background (those neither cached nor pending); drop ``stale``."""
    global _WORKER
    pending = _pending()
    for key in stale - set(keys):
        _cancel(key)
    for key in keys:
        if key in _SCENE_CACHE or key in pending:
            continue
        scenario, seed, preset, duration_s = key
        if scenario.endswith(".toml") or os.path.isfile(scenario):
            scenario = os.path.abspath(scenario)  # the worker's directory may differ
        # A worker that died before its results thread noticed (its pipe is broken) is
        # replaced at once; if the new one fails too, the next prefetch tries again.
        for _ in range(2):
            try:
                if _WORKER is None or not _WORKER.alive:
                    _WORKER = _SceneWorker()
                pending[key] = _WORKER.submit(key, (scenario, seed, preset, duration_s))
                break
            except OSError:
                _WORKER = None
        else:
            return


def generated_scene(scenario: str, seed: int, preset: str, duration_s: float) -> Scene:
    key = (scenario, seed, preset, duration_s)
    scene = _SCENE_CACHE.get(key)
    if scene is None:
        future = _pending().pop(key, None)
        if future is not None:  # generating or done in the background: wait for it
            try:
                scene = future.result()
            except Exception:  # a dead worker or a failure: generate (and raise) here
                scene = None
        if scene is None:
            scene = _generate(scenario, seed, preset, duration_s)
        _SCENE_CACHE[key] = scene
        while len(_SCENE_CACHE) > SCENE_CACHE_SIZE:
            _SCENE_CACHE.popitem(last=False)
    else:
        _SCENE_CACHE.move_to_end(key)
    return scene
