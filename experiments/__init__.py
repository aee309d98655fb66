"""The thesis's tables and figures, and the studies past it, as a package.

Each experiment is a module with ``run(...) -> results`` and a thin command line,
``python -m experiments.NAME [--frames N] ...``; its report (markdown, JSON, figures)
goes to ``docs/results/`` by default, overwriting the last. ``protocol`` holds what
they share (datasets, splits, combinations, caches), ``report`` how they write, and
``thesis`` the thesis's own figures to print beside ours.
"""
