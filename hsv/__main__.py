"""``python -m hsv``: the same as the ``hsv`` command."""

import sys

from hsv.cli import main

sys.exit(main())
