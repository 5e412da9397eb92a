"""``python -m rmpdata.cli``: the same as the ``rmpdata`` command."""

import sys

from rmpdata.cli.main import main

sys.exit(main())
