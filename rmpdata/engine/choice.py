"""Which engine runs a stage's parts: ``local`` (this machine) or ``ray`` (a Ray cluster).

Every stage function takes ``engine=`` (``"local"``, ``"ray"``, an :class:`Engine`, or ``None`` for local)
beside ``workers=``, and the command line takes ``--engine local|ray [--address ADDR]``. The output does
not depend on the engine: a part's files depend only on its task (tests compare them byte for byte).

- ``local``: ``workers`` processes on this machine (1: in this process);
- ``ray``: one Ray task per part on the cluster at ``address`` (see
  :func:`rmpdata.engine.ray_executor.connect`); ``workers`` > 1 caps the parts running at once, the
  default (1) uses every CPU of the cluster.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the executors load only when a stage runs (the command line imports this module)
    from rmpdata.engine.executor import Executor

#: The engines a stage can run on.
ENGINES = ("local", "ray")


@dataclass(frozen=True)
class Engine:
    """Where a stage's parts run.

    Attributes:
        kind: ``local`` or ``ray``.
        address: the Ray cluster (``host:port``, ``ray://host:port`` or ``auto``; ``None``: ``RAY_ADDRESS``,
            else the cluster last started on this machine if it answers, else a new local one). Only for ``ray``.
    """

    kind: str = "local"
    address: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in ENGINES:
            raise ValueError(f"unknown engine {self.kind!r}; choose one of {', '.join(ENGINES)}")
        if self.address is not None and self.kind != "ray":
            raise ValueError("an address is only for the ray engine (--engine ray --address ...)")

    def executor(self, workers: int = 1, num_items: int | None = None) -> Executor:
        """The executor for ``workers`` and ``num_items`` items (see the module docstring)."""
        if self.kind == "local":
            from rmpdata.engine.executor import executor_for

            return executor_for(workers, num_items)
        from rmpdata.engine.ray_executor import RayExecutor

        return RayExecutor(self.address, max_in_flight=workers if workers > 1 else None)

    def as_dict(self) -> dict[str, str | None]:
        """The engine as JSON: ``{"kind": ..., "address": ...}`` (address ``None`` for a local engine)."""
        return {"kind": self.kind, "address": self.address}


#: What ``engine=`` accepts.
EngineLike = Engine | str | None


def as_engine(engine: EngineLike) -> Engine:
    """An :class:`Engine` from ``"local"``, ``"ray"``, an :class:`Engine` or ``None`` (local)."""
    if engine is None:
        return Engine()
    if isinstance(engine, Engine):
        return engine
    if isinstance(engine, str):
        return Engine(engine)
    raise TypeError(f"engine must be 'local', 'ray' or an Engine, not {type(engine).__name__}")


def executor_for_engine(engine: EngineLike, workers: int = 1, num_items: int | None = None) -> Executor:
    """The executor of ``engine`` for ``workers`` and ``num_items`` (``as_engine(engine).executor(...)``)."""
    return as_engine(engine).executor(workers, num_items)
