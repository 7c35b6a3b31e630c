"""``python -m sb3_selfreflect ...``: the same as the ``sb3-selfreflect`` command."""

import sys

from sb3_selfreflect.experiments.cli import main

sys.exit(main())
