"""The ``iql-torch`` command line (``python -m iql_torch.cli`` runs it too).

Modules, lowest first:

* ``values`` -- the option values' converters (:class:`~iql_torch.cli.values.Opt`: one option's flag, converter, default, help);
* ``report`` -- what the commands print besides their tables (the ``--quiet`` rule, result lines, summaries);
* ``endpoints`` -- ``train`` / ``demo``'s map and endpoints, in cells or in metres, and the robot's footprint;
* ``conflicts`` -- options that cannot be given together, or apply only with another;
* ``options`` -- every command's options (:data:`OPTIONS`), the parser and defaults < config < flags;
* ``render`` -- ``iql-torch render`` and the saved runs it draws from (:func:`~iql_torch.cli.render.cmd_render`);
* ``commands`` -- the commands themselves (:func:`run_command`);
* ``main`` -- :func:`main`: parse, resolve, run, and one error line with exit status 2.

Example:
    >>> opts, _ = resolve_options("bench-maps", {"scen": "empty-8-8-even-1.scen"})
    >>> opts["rows"], opts["scen"], main(["bench-maps", "--rows", "0"])
    (10, 'empty-8-8-even-1.scen', 2)
"""

from .commands import run_command
from .main import main
from .options import COMMANDS, OPTIONS, PROG, Opt, UsageError, build_parser, resolve_options
