"""``python -m native.farm <folder of scene files> --frames 1-240 [--scheduler ...]``: the farm without Blender."""

import sys
from pathlib import Path

from .cli import main

sys.exit(main(sys.argv[1:], Path.cwd()))
