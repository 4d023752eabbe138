"""The research tooling: what trains, measures and tabulates the project, not what it is made of.

- ``experiments``: the suites (``paper``, ``sparsity``, ``panels``) that train their rows and
  write ``results/*.md`` and the README's results blocks;
- ``summary``: a multirun's table;
- ``diagnose``: why a trained run's failing grid starts fail;
- ``bench``: the benchmarks (commands that print JSON).

The core never imports this package (``tests/test_architecture.py`` checks it), so a user who
only trains, evaluates, deploys or exports never loads it, and it may depend on anything in the core.
"""
