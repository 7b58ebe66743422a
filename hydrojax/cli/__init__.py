"""The ``hydrojax`` command (``docs/cli.md``). ``app``: the parser, ``main`` and the console
script's ``entry``; one module per command (``demo``, ``simulate``, ``verify``, ``sweep``,
``make_log``, ``fit``, ``info``, ``plant``), each with ``add_parser``, ``check`` and ``run``;
``checks`` (argument types and limits), ``output`` (JSON and progress), ``runs`` (the
digging task's stored program), ``programs`` (stored compiled programs), ``plots`` and
``plant_report`` (what the commands draw and print)."""

from hydrojax.cli.app import build_parser, entry, main

__all__ = ["build_parser", "entry", "main"]
