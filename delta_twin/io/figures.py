"""matplotlib without a display (Agg), and figures written atomically (PNG)."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from delta_twin.io.files import save_figure  # noqa: E402

__all__ = ["plt", "save_figure"]
