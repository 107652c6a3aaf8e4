"""``python -m ariojax.cli``: the ``ariojax`` command."""

import sys

from ariojax.cli import main

sys.exit(main())
