"""``python -m dashkb.cli``: the ``dashkb`` command."""

import sys

from dashkb.cli.app import main

sys.exit(main())
