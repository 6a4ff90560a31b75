"""The paper's tables reproduced in simulation, one command each (``robomatch experiment``).

- ``paper``: the published figures put beside ours (Tables III and V).
- ``methods``: the methods each table compares and the defaults (plain data, for the CLI's parser).
- ``plan``: the methods a table compares, its budget, and the ``robomatch`` commands (collect,
  train, eval) that produce it, each marked done, to resume or to run.
- ``run``: runs the pending commands through an executor, keeps their wall time across
  interruptions, then writes the report.
- ``report``: the table as JSON, Markdown and a plot.
- ``index``: ``docs/results.md``, every measured table on one page with Table V's tasks side by
  side and each table's discussion.

Nothing here trains or evaluates by itself: every step is an ordinary ``robomatch`` command.
"""
