"""Many sessions at once: in this process, or as tasks on a Dask distributed cluster.

One task = one session through :func:`hoi.pipeline.process_session`. Every path runs that same
function and writes the artifacts to the session folders (or ``--out``), so results depend only
on the inputs, not on where they ran:

- ``workers <= 1`` and no scheduler: sessions run one after the other in this process;
- ``workers > 1``: a :class:`distributed.LocalCluster` with ``workers`` single-threaded worker
  processes is started for the batch and closed at the end;
- ``scheduler="tcp://host:8786"``: tasks go to an existing cluster. The workers must be able to
  import hoi and read/write the session paths (shared storage); see ``docs/cluster.md``.

Workers send back only a small JSON summary per session (:meth:`ProcessResult.summary`); the
arrays stay in the artifact files. A failed session does not stop the others: its summary has
``ok: false`` and the failing stage's message.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hoi.types import ProcessConfig

log = logging.getLogger(__name__)

#: ``on_done(summary)`` is called once per finished session, in completion order.
DoneCallback = Callable[[dict[str, Any]], None]


@dataclass(frozen=True)
class BatchConfig:
    """Where a batch runs.

    Parameters
    ----------
    workers : int
        Local worker processes (1 = in this process, no Dask).
    scheduler : str or None
        Address of a running Dask scheduler (``tcp://HOST:8786``); overrides ``workers``.
    threads_per_worker : int
        Threads per local worker (1 keeps numba/BLAS from oversubscribing the cores).
    """

    workers: int = 1
    scheduler: str | None = None
    threads_per_worker: int = 1

    def __post_init__(self) -> None:
        if int(self.workers) < 1:
            raise ValueError(f"BatchConfig.workers: expected >= 1, got {self.workers}")
        if self.scheduler is not None and "://" not in self.scheduler:
            raise ValueError(f"BatchConfig.scheduler: expected an address like tcp://HOST:8786, got {self.scheduler!r}")
        if int(self.threads_per_worker) < 1:
            raise ValueError(f"BatchConfig.threads_per_worker: expected >= 1, got {self.threads_per_worker}")

    @property
    def distributed(self) -> bool:
        return self.scheduler is not None or self.workers > 1


def process_task(session_path: str, config: dict[str, Any], on_event: Any = None) -> dict[str, Any]:
    """One batch task (what a Dask worker runs): process a session, return its summary.

    Module-level so that workers import it by name; arguments and result are plain JSON data.
    ``on_event`` (progress callback) is only used in-process.
    """
    from hoi._threads import apply_thread_limits

    apply_thread_limits()
    from hoi.pipeline import process_session

    try:
        res = process_session(session_path, ProcessConfig.from_dict(config), raise_on_error=False,
                              on_event=on_event)
    except Exception as exc:  # noqa: BLE001 - a broken session must not stop the batch
        log.error("session %s: %s", session_path, exc)
        return {"session": str(session_path), "ok": False, "error": f"{type(exc).__name__}: {exc}",
                "stages": [], "derived_dir": None, "n_frames": None}
    return res.summary()


def process_batch(sessions: Sequence[str | Path], config: ProcessConfig | None = None,
                  batch: BatchConfig | None = None, *, on_done: DoneCallback | None = None,
                  on_event: Any = None,
                  cluster_kwargs: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """Process many sessions; returns one summary per session in input order.

    Parameters
    ----------
    sessions : sequence of path
        Session folders or bag files.
    config : ProcessConfig
        Pipeline options (shared by all sessions).
    batch : BatchConfig
        Local or distributed execution.
    on_done : callable, optional
        Called with each summary as soon as its session finishes.
    on_event : callable, optional
        Per-stage progress callback (:data:`hoi.pipeline.EventCallback`), in-process runs only.
    cluster_kwargs : dict, optional
        Extra keyword arguments for the local cluster (:class:`distributed.LocalCluster`'s; the
        dashboard and HTTP server stay off whatever they say).
    """
    config = config or ProcessConfig()
    batch = batch or BatchConfig()
    paths = [str(Path(s).resolve()) for s in sessions]
    missing = [p for p in paths if not Path(p).exists()]
    if missing:
        raise FileNotFoundError(f"sessions not found: {missing}")
    if len(set(paths)) != len(paths):
        raise ValueError("sessions: expected distinct paths, got duplicates")
    if config.model is not None and Path(config.model).exists():
        from hoi.model_store import load_model

        load_model(config.model)  # a malformed model is bad input for the whole batch (exit 2)
    if config.out is not None:  # claimed here, in input order, before workers race for them
        from hoi.artifacts import claim_out_folder

        for p in paths:
            claim_out_folder(p, config.out)
    cfg = config.to_dict()
    if not batch.distributed:
        out = []
        for p in paths:
            s = process_task(p, cfg, on_event)
            out.append(s)
            if on_done:
                on_done(s)
        return out
    return _run_dask(paths, cfg, batch, on_done, cluster_kwargs or {})


def _run_dask(paths: list[str], cfg: dict[str, Any], batch: BatchConfig, on_done: DoneCallback | None,
              cluster_kwargs: dict[str, Any]) -> list[dict[str, Any]]:
    from distributed import Client, as_completed

    from hoi._dask_nohttp import NoHTTPLocalCluster

    cluster = None
    restore = _quiet_dask_logging()
    if batch.scheduler is None:
        cluster = NoHTTPLocalCluster(**local_cluster_kwargs(batch, cluster_kwargs))
        client = Client(cluster)
    else:
        client = Client(batch.scheduler)
    try:
        log.info("dask: %s", client)
        futures = {client.submit(process_task, p, cfg, key=f"hoi-process-{i}-{Path(p).name}", pure=False): i
                   for i, p in enumerate(paths)}
        results: list[dict[str, Any] | None] = [None] * len(paths)
        for fut in as_completed(list(futures)):
            i = futures[fut]
            try:
                s = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker is reported per session
                s = {"session": paths[i], "ok": False, "error": f"{type(exc).__name__}: {exc}",
                     "stages": [], "derived_dir": None, "n_frames": None}
            results[i] = s
            if on_done:
                on_done(s)
        return [r for r in results if r is not None]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
        restore()


def local_cluster_kwargs(batch: BatchConfig, extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Keyword arguments of the local batch's cluster (:class:`hoi._dask_nohttp.NoHTTPLocalCluster`).

    Worker processes on the loopback interface, no dashboard and no HTTP server at all: the
    cluster class opens no HTTP port (distributed itself always would, see
    :mod:`hoi._dask_nohttp`).
    """
    kw: dict[str, Any] = {"n_workers": batch.workers, "threads_per_worker": batch.threads_per_worker,
                          "processes": True, "dashboard_address": None, "host": "127.0.0.1"}
    kw.update(extra or {})
    return kw


def _quiet_dask_logging() -> Callable[[], None]:
    """distributed's loggers at WARNING unless hoi runs with ``-v``; returns the undo.

    In this process through the loggers, in the worker processes through
    ``DASK_LOGGING__DISTRIBUTED`` (read when they import distributed).
    """
    import logging as _logging
    import os

    if _logging.getLogger().isEnabledFor(_logging.INFO):  # -v: keep Dask's INFO lines
        return lambda: None
    names = ("distributed", "distributed.scheduler", "distributed.nanny", "distributed.worker",
             "distributed.core", "distributed.http.proxy")
    levels = {n: _logging.getLogger(n).level for n in names}
    env = os.environ.get("DASK_LOGGING__DISTRIBUTED")
    for n in names:
        _logging.getLogger(n).setLevel(_logging.WARNING)
    os.environ["DASK_LOGGING__DISTRIBUTED"] = "warning"

    def restore() -> None:
        for n, lvl in levels.items():
            _logging.getLogger(n).setLevel(lvl)
        if env is None:
            os.environ.pop("DASK_LOGGING__DISTRIBUTED", None)
        else:
            os.environ["DASK_LOGGING__DISTRIBUTED"] = env

    return restore
