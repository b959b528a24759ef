import sys

from .apps.cli import run

sys.exit(run())
