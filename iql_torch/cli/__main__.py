"""``python -m iql_torch.cli``: the same as the ``iql-torch`` command."""

import sys

from .main import main

sys.exit(main())
