"""``python -m delta_twin`` is ``delta-twin``."""
import sys

from delta_twin.cli.main import main

sys.exit(main())
