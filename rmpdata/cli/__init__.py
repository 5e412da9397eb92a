"""The ``rmpdata`` command line: :func:`main` is the console-script entry point (``rmpdata.cli:main``)."""

from rmpdata.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
