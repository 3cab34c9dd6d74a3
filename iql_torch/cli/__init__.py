"""The ``iql-torch`` command line."""

from .main import COMMANDS, OPTIONS, PROG, Opt, UsageError, build_parser, main, resolve_options
