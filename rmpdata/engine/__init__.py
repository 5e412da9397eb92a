"""How parts run: the executor (serial or a process pool), the stage runner over it, progress bars.

- :mod:`rmpdata.engine.executor`: the :class:`~rmpdata.engine.executor.Executor` protocol, with an ordered
  and an unordered map, both bounded in flight; :class:`SerialExecutor` and :class:`ProcessExecutor`;
- :mod:`rmpdata.engine.stage`: :func:`~rmpdata.engine.stage.run_stage` (tasks -> parts -> manifest);
- :mod:`rmpdata.engine.progress`: when progress bars are shown.
"""
