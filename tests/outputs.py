"""What the output tests share: a folder's files by content, to prove nothing changed or was mixed."""
import hashlib
from pathlib import Path


def digest(folder: Path) -> dict:
    """{relative path: sha256} of every file under folder."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}
