"""Command-line pieces shared by the ``gcs`` and ``vehicle-sim`` programs (a leaf: imports neither)."""

from clikit.errors import UserError
from clikit.parser import OneLineErrorParser

__all__ = ["OneLineErrorParser", "UserError"]
