"""Where the shipped files live, resolved from the package so any working directory works."""
from pathlib import Path

REPO_DIR = Path(__file__).resolve().parent.parent
DATA_DIR = REPO_DIR / "data"
TRACKS_DIR = DATA_DIR / "tracks"
