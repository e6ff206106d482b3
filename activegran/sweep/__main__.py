"""``python -m activegran.sweep SWEEP_FILE DIR [options]`` (the same as ``activegran sweep``)."""

import sys

from .cli import main

sys.exit(main())
