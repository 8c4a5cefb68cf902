"""``python -m acvstereo`` (also what ``torchrun -m acvstereo`` runs)."""
import sys

from .cli import main

sys.exit(main())
