"""Writing outputs so that a failure never leaves a partial file under its final name."""
from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from delta_twin.core.errors import OutputError


def current_umask() -> int:
    """The process's umask (read by setting it and putting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path beside ``path``; on success it replaces ``path`` in one rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    os.chmod(tmp, 0o666 & ~current_umask())      # mkstemp makes 0600: give the user's usual mode
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        value = float(obj)
        return value if np.isfinite(value) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    return obj


def write_json(path: str | Path, data) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(json_text(data))
    return Path(path)


def json_text(data, indent: int | None = 2) -> str:
    """The JSON text write_json writes (numpy values as plain numbers)."""
    return json.dumps(_jsonable(data), indent=indent) + "\n"


def write_text(path: str | Path, text: str) -> Path:
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def save_figure(fig, path: str | Path) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", dpi=110, bbox_inches="tight")
    return path


def check_output_folder(path: str | Path, what: str = "--out") -> Path:
    """Refuse, before any work, a folder that cannot be written: a file in its place, or no permission.

    The folder itself need not exist; its nearest existing ancestor must be a writable folder.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{what} {path}: is a file, not a folder")
    ancestor = path if path.exists() else path.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"{what} {path}: {ancestor} is a file, so the folder cannot be made")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {path}: no permission to write in {ancestor}")
    return path


def check_output_file(path: str | Path, what: str) -> Path:
    """Refuse, before any work, a file that cannot be written (a folder in its place, or no permission)."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{what} {path}: is a folder, not a file")
    check_output_folder(path.parent if str(path.parent) else Path("."), what)
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{what} {path}: no permission to write it")
    return path


#: written into every output folder delta_twin builds: which command made it (a reader can tell runs apart)
RUN_MARKER = ".delta_twin_run.json"
#: files that mark a folder as an earlier delta_twin output (written before RUN_MARKER existed)
_OUR_FILES = ("summary.json", "report.md", "comparison.json", "diagnosis.json")


def moment(label: str) -> None:
    """A named moment of an output's life ("folder-complete", "folder-replaced", "bag-complete").

    Tests make an interruption at that exact moment reproducible: DELTA_TWIN_SIGNAL_AT=label:SIGTERM
    (or :SIGINT) makes the process signal itself there. Without that variable this does nothing.
    """
    wanted = os.environ.get("DELTA_TWIN_SIGNAL_AT", "")
    if wanted and wanted.split(":")[0] == label:
        name = wanted.split(":", 1)[1] if ":" in wanted else "SIGTERM"
        os.kill(os.getpid(), getattr(signal, name))


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one atomic step (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(str(a)), at_fdcwd, os.fsencode(str(b)), rename_exchange) == 0


def _clean_stale(path: Path) -> None:
    """Leftovers of interrupted runs beside ``path``: put back an old result the swap had moved away, drop the rest."""
    olds = sorted(path.parent.glob(f".{path.name}.old-*"))
    if not path.exists() and olds:
        os.rename(olds[-1], path)          # the crash fell between the two renames of the fallback
        olds = olds[:-1]
    for stale in olds + sorted(path.parent.glob(f".{path.name}.partial-*")):
        shutil.rmtree(stale, ignore_errors=True)


def _check_ours(path: Path, what: str) -> None:
    if not path.is_dir() or not any(path.iterdir()):
        return
    if (path / RUN_MARKER).is_file() or any((path / f).is_file() for f in _OUR_FILES):
        return
    raise OutputError(f"{what} {path}: the folder holds files delta_twin did not write; its outputs replace the "
                      "whole folder, so name a new or empty folder (or an earlier delta_twin output)")


@contextmanager
def replaced_folder(path: str | Path, command: str = "", what: str = "--out"):
    """Yield a new, empty folder beside ``path``; on success it replaces ``path`` as a whole, atomically.

    One output folder holds one run: a reader sees the old complete result or the new complete
    one, never a mix. Interrupted (an exception, Ctrl-C, SIGTERM), the new folder is removed and
    the old result stays; leftovers of a run killed outright are cleaned at the next run. A folder
    holding files delta_twin did not write is refused before any work.
    """
    path = Path(path)
    check_output_folder(path, what)
    _check_ours(path, what)
    path.parent.mkdir(parents=True, exist_ok=True)
    _clean_stale(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.partial-", dir=path.parent))
    os.chmod(tmp, 0o777 & ~current_umask())
    try:
        yield tmp
        (tmp / RUN_MARKER).write_text(json.dumps({"command": command, "pid": os.getpid(),
                                                  "finished_unix_s": time.time()}) + "\n")
        moment("folder-complete")
        if not path.exists():
            os.rename(tmp, path)
        elif not _exchange(tmp, path):     # no atomic swap here: two renames (_clean_stale repairs a crash between)
            old = path.parent / f".{path.name}.old-{os.getpid()}-{time.time_ns()}"
            os.rename(path, old)
            os.rename(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        moment("folder-replaced")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)         # the new folder if interrupted, the old one after a swap
