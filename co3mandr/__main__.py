"""``python -m co3mandr``: the ``co3mandr`` command."""

import sys

from co3mandr.cli import main

sys.exit(main())
