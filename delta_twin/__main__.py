"""``python -m delta_twin`` is ``delta-twin``."""
import sys

from .cli import main

sys.exit(main())
