"""CLI subcommands. Each module defines ``NAME``, ``HELP``, ``add_arguments(parser)``
and ``run(args) -> int``; the CLI stays thin and calls the public API."""

COMMANDS = ["synth", "ingest", "fit", "calibrate", "simulate", "report", "demo"]
