"""A Dask cluster for ``hoi process --workers N`` that opens no HTTP port at all.

distributed's scheduler and workers start an HTTP server (prometheus, JSON, health, proxy
routes) even with ``dashboard=False`` and ``dashboard_address=None``: there is no option that
turns it off (dask/distributed issues #5634, #7207, #8136; "there is currently no way to not
start an HTTP server", PR #4942). A batch on one machine needs none of it, so here the
scheduler and worker classes skip :meth:`distributed.node.ServerNode.start_http_server`: no
socket is bound, ``services`` stays empty and ``dashboard_link`` is ``""``.

Only the classes hoi itself starts are changed (a ``--scheduler`` cluster is the user's own).
The worker class is importable by name (``hoi._dask_nohttp.NoHTTPWorker``), so the worker
processes, which import hoi anyway, construct it.
"""

from __future__ import annotations

from typing import Any

from distributed import LocalCluster, Nanny, Scheduler, Worker
from distributed.http.routing import RoutingApplication


class _NoHTTPMixin:
    """Replaces ``start_http_server``: an empty routing application, no server, no port."""

    def start_http_server(self, routes: Any, dashboard_address: Any, default_port: int = 0,
                          ssl_options: Any = None) -> None:
        self.http_application = RoutingApplication([])  # read by stop_services; serves nothing


class NoHTTPScheduler(_NoHTTPMixin, Scheduler):
    """A :class:`distributed.Scheduler` without an HTTP server (``dashboard`` must be False)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["dashboard"] = False
        kwargs["dashboard_address"] = None
        super().__init__(*args, **kwargs)


class NoHTTPWorker(_NoHTTPMixin, Worker):
    """A :class:`distributed.Worker` without an HTTP server."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["dashboard"] = False
        kwargs["dashboard_address"] = None
        super().__init__(*args, **kwargs)


class NoHTTPNanny(Nanny):
    """A :class:`distributed.Nanny` whose worker process runs :class:`NoHTTPWorker`."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["worker_class"] = NoHTTPWorker
        super().__init__(*args, **kwargs)


class NoHTTPLocalCluster(LocalCluster):
    """:class:`distributed.LocalCluster` with :class:`NoHTTPScheduler` and :class:`NoHTTPNanny`
    worker processes (``processes=True`` only); other keyword arguments as LocalCluster's."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        if kwargs.get("processes", True) is not True:
            raise ValueError("NoHTTPLocalCluster: expected processes=True (worker processes)")
        kwargs["processes"] = True
        kwargs["worker_class"] = NoHTTPNanny
        kwargs["dashboard_address"] = None
        kwargs.pop("scheduler_kwargs", None)
        super().__init__(*args, **kwargs)

    async def _start(self) -> None:
        if self.scheduler is None and self.scheduler_spec is not None:
            opts = dict(self.scheduler_spec.get("options", {}))
            self.scheduler_spec = {"cls": NoHTTPScheduler, "options": opts}
        await super()._start()
