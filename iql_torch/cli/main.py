"""The ``iql-torch`` command line: :func:`main`.

The options of every command are in :mod:`~iql_torch.cli.options`, the commands in
:mod:`~iql_torch.cli.commands`. Commands:

* ``iql-torch reproduce`` -- the paper's Table I and Figs. 2-5: 30 paired seeds each of
  CQL, SARSA and IQL (and, with ``--ablations``, four ablations) in ONE batched run on the
  reconstructed 25x25 map; writes tables, ``results.json``, ``config.toml`` and figures.
* ``iql-torch train`` -- one algorithm on one start/goal, optionally with checkpoints
  (``--checkpoint FILE --checkpoint-every STEPS``) and ``--resume``.
* ``iql-torch bench-maps`` -- the first N rows of a Moving AI scenario file as one batch;
  learned path vs the exact optimum per row.
* ``iql-torch demo`` -- a few seconds of IQL on a shipped map, the learned path as ASCII.
* ``iql-torch render`` -- pictures of a saved run (``--run DIR``, trained again from its
  ``results.json``) or checkpoint: value heatmap, policy arrows, paths, episode and learning GIFs.
* ``iql-torch evaluate`` -- a saved map-conditioned policy (``--checkpoint FILE``) on the rows of
  a scenario file (``--map``/``--scen``, ``--rows``) or on freshly drawn maps (``--pool
  random:16x16:0.2 --episodes N --seed S``): success rate and optimality gap against the planner.
* ``iql-torch sweep --config sweep.toml`` -- a grid of algorithms x hyperparameters x maps x
  seeds, cut into shards run as Ray tasks (or in-process, ``--ray none``), resumable, into one
  results table (see docs/sweeps.md).

Every option can also come from ``--config FILE`` (TOML; YAML if PyYAML is installed):
built-in defaults < config file < explicit flags; ``reproduce`` and ``train`` save the
effective options as ``config.toml`` and the given file verbatim as ``config_used.<suffix>``.
Bad arguments or files (a ValueError, e.g. :class:`~iql_torch.experiments.ConfigError`,
:class:`~iql_torch.world.MapFormatError`, :class:`~iql_torch.world.EndpointError`, or an
OSError) print one line, ``iql-torch: error: ...``, and exit with status 2; anything else
is a bug and raises with its traceback.

Example:
    >>> main(["reproduce", "--seeds", "0"])
    2
"""

from __future__ import annotations

import logging
import os
import sys

from iql_torch.experiments import read_config_bytes

from .commands import run_command
from .options import OWN_CONFIG_COMMANDS, PROG, UsageError, build_parser, resolve_options

__all__ = ["main"]


def _err(msg: str) -> int:
    sys.stderr.write(f"{PROG}: error: {msg}\n")
    return 2


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 2 bad arguments or files).

    User errors (bad flags, config files, maps, endpoints; unreadable files) print one
    line and return 2; any other exception is a bug and propagates with its traceback.

    Example:
        >>> main(["train", "--alpha", "2"])
        2
    """
    # TorchRL's INFO notes (storage set-up) are not the CLI's output: TorchRL sets its level from
    # RL_LOGGING_LEVEL when it is imported, which the commands do lazily, after this line
    os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    parser = build_parser()
    try:
        ns = parser.parse_args(argv)
    except UsageError as e:
        return _err(str(e))
    except SystemExit as e:  # --help
        return int(e.code or 0)
    if ns.command is None:
        parser.print_help(sys.stderr)
        return 2
    explicit = {k: v for k, v in vars(ns).items() if k not in ("command", "config")}
    config_path = getattr(ns, "config", None)
    try:
        own = ns.command in OWN_CONFIG_COMMANDS  # its --config is its input (the sweep file), not options
        opts, _ = resolve_options(ns.command, explicit, None if own else config_path)
        if own:
            opts["config"] = config_path
        # the file as used, saved verbatim beside the results
        config_file = None if config_path is None else (config_path, read_config_bytes(config_path))
        return run_command(ns.command, opts, config_file)
    except FileNotFoundError as e:
        return _err(f"{e.filename}: {e.strerror or e}" if e.filename else (e.strerror or str(e)))
    except OSError as e:
        return _err(f"{e.filename + ': ' if e.filename else ''}{e.strerror or e}")
    except ValueError as e:  # ConfigError, MapFormatError, EndpointError and the library's other checks
        return _err(str(e).splitlines()[0] if str(e) else type(e).__name__)
    except KeyboardInterrupt:
        sys.stderr.write(f"\n{PROG}: interrupted\n")
        return 130


if __name__ == "__main__":
    sys.exit(main())
