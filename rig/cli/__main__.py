"""``python -m rig.cli``: the same as the ``rig`` command."""

import sys

from rig.cli.main import main

sys.exit(main())
