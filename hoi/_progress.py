"""rich progress display for the pipeline commands (rates and ETA), silent when asked."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


class NullProgress:
    """Progress sink that shows nothing (``--quiet`` / ``--json``)."""

    def on_event(self, kind: str, payload: dict[str, Any]) -> None:
        pass

    def add(self, description: str, total: float | None) -> int:
        return 0

    def advance(self, task: int, n: float = 1.0, description: str | None = None) -> None:
        pass

    def done(self, task: int) -> None:
        pass

    def log(self, msg: str) -> None:
        pass


class RichProgress(NullProgress):
    """rich Progress with a bar per stage/batch: count, rate and ETA."""

    def __init__(self, progress: Any) -> None:
        self._p = progress
        self._stage_tasks: dict[tuple[str, str], int] = {}

    def on_event(self, kind: str, payload: dict[str, Any]) -> None:
        key = (payload.get("session", ""), payload.get("stage", ""))
        if kind == "stage_start":
            if key not in self._stage_tasks:
                self._stage_tasks[key] = self._p.add_task(f"{key[0]}: {key[1]}", total=None)
        elif kind == "stage_progress":
            t = self._stage_tasks.get(key)
            if t is None:
                t = self._stage_tasks[key] = self._p.add_task(f"{key[0]}: {key[1]}", total=None)
            self._p.update(t, completed=payload.get("done", 0), total=payload.get("total"))
        elif kind == "stage_end":
            t = self._stage_tasks.get(key)
            status = payload.get("status", "")
            if t is None:
                t = self._stage_tasks[key] = self._p.add_task(f"{key[0]}: {key[1]}", total=1)
            total = self._p.tasks[[x.id for x in self._p.tasks].index(t)].total or 1
            self._p.update(t, completed=total, total=total,
                           description=f"{key[0]}: {key[1]} [{status}]")

    def add(self, description: str, total: float | None) -> int:
        return int(self._p.add_task(description, total=total))

    def advance(self, task: int, n: float = 1.0, description: str | None = None) -> None:
        if description is None:
            self._p.advance(task, n)
        else:
            self._p.update(task, advance=n, description=description)

    def done(self, task: int) -> None:
        t = self._p.tasks[[x.id for x in self._p.tasks].index(task)]
        self._p.update(task, completed=t.total or 1, total=t.total or 1)

    def log(self, msg: str) -> None:
        self._p.console.print(msg)


@contextmanager
def progress_for(args: Any) -> Iterator[NullProgress]:
    """A progress sink honouring ``--quiet``/``--json`` (and a non-terminal stderr)."""
    if getattr(args, "quiet", False) or getattr(args, "json", False):
        yield NullProgress()
        return
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        ProgressColumn,
        TaskProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.text import Text

    class RateColumn(ProgressColumn):
        def render(self, task: Any) -> Text:
            speed = task.finished_speed or task.speed
            return Text("" if speed is None else f"{speed:.2f}/s", style="progress.data.speed")

    console = Console(stderr=True)
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TaskProgressColumn(), RateColumn(), TimeElapsedColumn(), TextColumn("ETA"),
                  TimeRemainingColumn(), console=console, transient=False) as p:
        yield RichProgress(p)
