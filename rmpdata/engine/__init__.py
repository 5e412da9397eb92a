"""How parts run: the executors (serial, a process pool, Ray), the stage runner over them, progress bars.

- :mod:`rmpdata.engine.executor`: the :class:`~rmpdata.engine.executor.Executor` protocol, with an ordered
  and an unordered map, both bounded in flight; :class:`SerialExecutor` and :class:`ProcessExecutor`;
- :mod:`rmpdata.engine.ray_executor`: :class:`~rmpdata.engine.ray_executor.RayExecutor`, the same protocol
  over plain Ray tasks on a cluster (the only module that imports ``ray``, an optional extra);
- :mod:`rmpdata.engine.choice`: ``engine="local"|"ray"`` (:class:`~rmpdata.engine.choice.Engine`) -> executor;
- :mod:`rmpdata.engine.stage`: :func:`~rmpdata.engine.stage.run_stage` (tasks -> parts -> manifest);
- :mod:`rmpdata.engine.progress`: when progress bars are shown.
"""
