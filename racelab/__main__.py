"""``python -m racelab ...``: the same command line as the ``racelab`` console script (`racelab.cli`)."""
import sys

from racelab.cli import main

sys.exit(main())
