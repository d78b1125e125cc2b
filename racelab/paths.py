"""Where the shipped files live, resolved from the package so any working directory works."""
from pathlib import Path

REPO_DIR = Path(__file__).resolve().parent.parent
DATA_DIR = REPO_DIR / "data"
TRACKS_DIR = DATA_DIR / "tracks"


def repo_relative(path) -> str:
    """``path`` relative to the repository when it lies inside it (so a recorded checkpoint path
    means the same file in every clone), otherwise absolute."""
    path = Path(path).resolve()
    return str(path.relative_to(REPO_DIR)) if path.is_relative_to(REPO_DIR) else str(path)
