"""A progress bar over simulated time (tqdm, on stderr), for the core's long runs."""
from __future__ import annotations

import sys


def sim_time_bar(desc: str, disable: bool = False):
    """A tqdm bar over simulated time; returns (callback, close)."""
    from tqdm import tqdm

    bar = tqdm(total=1000, desc=desc, unit="‰", leave=False, disable=disable, file=sys.stderr,
               bar_format="{desc}: {percentage:3.0f}%|{bar}| [{elapsed}{postfix}]")
    state = {"last": 0}

    def callback(t: float, t_end: float) -> None:
        done = int(1000 * min(max(t / t_end, 0.0), 1.0)) if t_end > 0 else 1000
        if done > state["last"]:
            bar.update(done - state["last"])
            bar.set_postfix_str(f"sim t {t:.4f} s", refresh=False)
            state["last"] = done

    return callback, bar.close
