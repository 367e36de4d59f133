"""Where the build's per-object tasks run: in this process, in a local process pool, or on Ray.

A task is a plain dict (see :func:`run_task`); its result holds the shard arrays, which come
back to the driver (the only writer of the codebook folder). The same task gives the same
result everywhere: features are bit-identical at the same torch thread count.

* ``local``: ``workers`` processes (1 = this process), each with ``threads`` torch threads. With
  one worker, tasks that render their model have the next object's views rendered in a thread
  (Blender, a process of its own) while this one is cut and encoded (:class:`RenderAhead`).
* ``ray``: one Ray task per object on a local Ray instance, or on an existing cluster given
  its ``address``; a model travels in the task (its bytes), the worker renders its views in a
  temporary folder of its own (no shared file system), and only the arrays come back. An
  address where nothing answers is refused within :data:`CONNECT_TIMEOUT_S` seconds
  (:func:`check_address`), before anything is written.
"""
from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time
from pathlib import Path

from gen.errors import ConfError, InputError


def run_task(task: dict) -> dict:
    """Do one object's work: render its views if the task carries a model, then cut, vote and
    encode (:func:`codebook.entries.cut_object`). Task keys: obj_id, views (folder) or model
    ({'name', 'data': bytes} or {'path'}), render (view conf), blender, descriptor ({'path'} or
    {'data': bytes}), step, metric_size_mm, feature_dtype, threads, render_threads (the render's,
    default threads)."""
    import torch

    from .descriptors import load_descriptor
    from .entries import cut_object

    if task.get("threads"):
        torch.set_num_threads(int(task["threads"]))
    t0 = time.time()
    with tempfile.TemporaryDirectory(prefix="patchvote-build-") as tmp:
        desc = task["descriptor"]
        if "data" in desc:
            wpath = Path(tmp) / "descriptor.safetensors"
            wpath.write_bytes(desc["data"])
        else:
            wpath = desc["path"]
        model = load_descriptor(wpath)
        views = task.get("views")
        render_s = 0.0
        if views is None and task.get("rendered") is not None:   # rendered ahead (:class:`RenderAhead`)
            views, render_s = task["views_out"], float(task["rendered"])
        elif views is None:
            views = render_model(task, Path(tmp))
            render_s = time.time() - t0
        out = cut_object(views, model, task["step"], task["metric_size_mm"], task["feature_dtype"],
                         inplane=task.get("inplane", (0.0,)))
    out["obj_id"] = int(task["obj_id"])
    out["views"] = str(task.get("views") or task.get("views_record") or task.get("views_out") or "")
    out["seconds"]["render"] = round(render_s, 3)
    out["seconds"]["total"] = round(time.time() - t0, 3)
    out["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    return out


def render_model(task: dict, tmp: Path) -> Path:
    """Render a task's model into ``task['views_out']`` (resumable) or, without one, into ``tmp``."""
    from gen import views as gviews

    m = task["model"]
    if "data" in m:
        src = tmp / m["name"]
        src.write_bytes(m["data"])
    else:
        src = Path(m["path"])
    out = Path(task.get("views_out") or tmp / "views")
    # the render's threads (the task's render_threads, else its threads), split over Blender processes
    # (gen.views.processes_for); not recorded in the views
    n = task.get("render_threads") or task.get("threads")
    gviews.main(task["render"], src, out, blender=task.get("blender"), log=open(os.devnull, "w"),
                obj_id=int(task["obj_id"]), threads=int(n) if n else None)
    return out


MAX_WORKERS = 4   # worker processes workers=0 starts at most


def check(executor: str, workers: int, threads: int, tasks: int | None = None) -> tuple[int, int]:
    """(workers, threads per worker) of a build, checked (:func:`share_cores`). Workers of one
    thread each build fastest on 2 cores: one object's render (Blender, mostly serial) and
    another's cut and encode fill the cores, and no torch threads wait on each other
    (benchmarks/report/speed.md)."""
    if executor not in ("local", "ray"):
        raise ConfError(f"executor {executor!r}: expected 'local' or 'ray'")
    return share_cores(workers, threads, tasks)


def share_cores(workers: int, threads: int, tasks: int | None = None, flags: bool = False) -> tuple[int, int]:
    """(workers, threads each) for this machine's cores. workers 0: one per core (one per
    ``threads`` cores when threads is given), at most :data:`MAX_WORKERS`, then at most ``tasks``;
    threads 0: the cores shared out over the workers 0 would start before the cap by ``tasks``, so
    the thread count (on which the features depend) does not change with the number of tasks left.
    ConfError naming the value (as the flag ``--workers`` with ``flags``, else as ``workers=``)."""
    for name, v in (("workers", workers), ("threads", threads)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            zero = "one per core" if name == "workers" else "the cores shared out"
            what = f"--{name} {v!r}" if flags else f"{name}={v!r}"
            raise ConfError(f"{what}: expected a non-negative integer (0: {zero})")
    cores = os.cpu_count() or 1
    n = workers or max(1, min(MAX_WORKERS, cores // threads if threads else cores))
    threads = threads or max(1, cores // n)
    return (n if workers else max(1, min(n, tasks if tasks is not None else n))), threads


CONNECT_TIMEOUT_S = 5.0   # how long a Ray cluster's address may take to answer before the build is refused


def check_address(address, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Refuse, within ``timeout`` seconds, a Ray ``address`` (HOST:PORT or ray://HOST:PORT) where
    nothing answers (Ray itself would wait for minutes); None, 'auto' and 'local' pass."""
    import re
    import socket

    if address in (None, "auto", "local"):
        return
    m = re.fullmatch(r"(?:ray://)?(\[[^\]]+\]|[^:/\s]+):(\d{1,5})", str(address))
    if not m or not 0 < int(m.group(2)) < 65536:
        raise ConfError(f"--address {address!r}: expected HOST:PORT or ray://HOST:PORT of a Ray cluster (or leave "
                        f"it out for a local Ray instance)")
    host, port = m.group(1).strip("[]"), int(m.group(2))
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        raise InputError(f"--address {address}: no Ray cluster answers there within {timeout:g} s ({exc}); start "
                         f"one (ray start --head) or check the address") from None


def run_local(tasks: list[dict], workers: int, on_result, log=None) -> None:
    """Run ``tasks`` here (workers 1) or in a process pool; ``on_result(result)`` in the driver
    as each finishes (in completion order)."""
    log = sys.stderr if log is None else log
    if workers == 1:
        with RenderAhead(tasks) as ahead:
            for t in tasks:
                t0 = time.time()
                t = ahead.wait(t)
                r = run_task(t)
                r["seconds"]["wait_render"] = round(time.time() - t0 - (r["seconds"]["total"]), 3)
                on_result(r)
        return
    import concurrent.futures as cf
    import multiprocessing as mp

    with cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                initializer=exit_with_parent, initargs=(os.getpid(),)) as pool:
        futs = [pool.submit(run_task, t) for t in tasks]
        try:
            for f in cf.as_completed(futs):
                on_result(f.result())
        except BaseException:
            for f in futs:
                f.cancel()
            raise


def exit_with_parent(parent: int, every_s: float = 0.5) -> None:
    """Pool worker initializer: a daemon thread that ends this worker once process ``parent`` (the
    build) is gone, so a build killed with SIGKILL leaves no worker holding its memory and cores
    (they would otherwise wait on a dead pipe for good)."""
    import threading

    def watch():
        while os.getppid() == parent:
            time.sleep(every_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


class RenderAhead:
    """Render the views of a list of tasks in a thread, in order, while the caller cuts and encodes
    the objects already rendered: Blender's render of one object uses about 1.2 of 2 cores, so the
    next object's render fills the cores the cut and the encoder leave idle. Only tasks that carry
    a model and render into a folder of their own (``views_out``: a local build) are rendered
    ahead; others are left to :func:`run_task`. The thread starts the next render only after the
    last one finished and stops after the current one when the block exits (error or not).

    Use as ``with RenderAhead(tasks) as ahead: task = ahead.wait(task)``: ``wait`` returns the
    task with ``rendered`` (its render's seconds) set once its views are there, and raises the
    render's exception if it failed."""

    def __init__(self, tasks: list[dict]):
        import threading

        self.todo = [t for t in tasks if t.get("model") is not None and t.get("views_out") and not t.get("views")]
        self.done: dict[int, tuple[float | None, BaseException | None]] = {}
        self.cond = threading.Condition()
        self.stop = False
        self.thread = threading.Thread(target=self._run, name="patchvote-render-ahead", daemon=True)

    def __enter__(self) -> "RenderAhead":
        if self.todo:
            self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        with self.cond:
            self.stop = True
        if self.thread.is_alive():
            self.thread.join()

    def _run(self) -> None:
        for t in self.todo:
            with self.cond:
                if self.stop:
                    return
            t0 = time.time()
            try:
                render_model(t, Path(t["views_out"]))
                res = (time.time() - t0, None)
            except BaseException as exc:   # handed to the waiting caller, which raises it
                res = (None, exc)
            with self.cond:
                self.done[id(t)] = res
                self.cond.notify_all()
            if res[1] is not None:
                return

    def wait(self, task: dict) -> dict:
        if not any(t is task for t in self.todo):
            return task
        with self.cond:
            while id(task) not in self.done:
                if not self.thread.is_alive():   # it stopped at an earlier task's failure
                    raise RuntimeError(f"object {task['obj_id']}: its views were not rendered (an earlier "
                                       f"render failed)")
                self.cond.wait(timeout=1.0)
            seconds, exc = self.done[id(task)]
        if exc is not None:
            raise exc
        return dict(task, rendered=round(seconds, 3))


@contextlib.contextmanager
def _fd2_to(fh):
    """Send file descriptor 2 (what C++ libraries print) to open file ``fh`` for the block."""
    sys.stderr.flush()
    saved = os.dup(2)
    os.dup2(fh.fileno(), 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


@contextlib.contextmanager
def ray_session(address: str | None, log=None):
    """Yield the ``ray`` module, joined to the cluster at ``address`` (a local instance of this
    machine's cores without one); shut down on exit if this call started it. InputError when Ray
    is not installed or nothing answers at ``address`` (within :data:`CONNECT_TIMEOUT_S`)."""
    try:
        import ray
    except ImportError as exc:
        raise InputError("the Ray executor needs Ray: pip install -e '.[ray]' (or pip install 'ray==2.*')") from exc
    started = not ray.is_initialized()
    if started:
        check_address(address)
        import logging
        with tempfile.TemporaryFile() as noise, _fd2_to(noise):   # Ray's C++ retries print a line a second
            try:
                ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR,
                         **({} if address else {"num_cpus": os.cpu_count() or 1}))
            except (ConnectionError, TimeoutError, RuntimeError) as exc:
                failed = exc
            else:
                failed = None
        if failed is not None:
            raise InputError(f"--address {address}: cannot join a Ray cluster there ({failed}); start one "
                             f"(ray start --head) or check the address") from None
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def run_ray(tasks: list[dict], address: str | None, threads: int, on_result, log=None) -> None:
    """Run ``tasks`` as Ray tasks (a local instance without ``address``); models and weights
    travel inside the tasks, so workers need no shared file system."""
    log = sys.stderr if log is None else log
    with ray_session(address, log) as ray:
        remote = ray.remote(num_cpus=max(1, threads))(run_task)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            on_result(ray.get(done[0]))
