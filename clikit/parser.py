"""The argument parser both command lines build on.

Two behaviours differ from :class:`argparse.ArgumentParser`:

* A usage error is one line on stderr (no usage block) and exit status 2.
* An argument that starts with ``-`` followed by a digit or a decimal point is a value, never an
  option: ``--home -33.8568,151.2153,10`` and ``--start-enu-list -5,0,0;5,0,0`` parse as the
  option's value. argparse alone takes only a single bare negative number (``-3.5``) as a value
  and rejects a negative coordinate list as an unknown option, which makes the southern and the
  western hemisphere unreachable from the command line. No option of these programs is spelled
  like a number, so nothing is lost.
"""

from __future__ import annotations

import argparse
import re

#: A value that starts with a minus sign: a number, or a list of numbers (``,`` ``;`` ``:``
#: separated), exponents allowed.
NEGATIVE_VALUE = re.compile(r"^-(?:\d|\.\d)[\d.eE+\-,;:]*$")


class OneLineErrorParser(argparse.ArgumentParser):
    """Usage errors as one line, and negative numbers and number lists as values (see the module
    docstring). Subcommand parsers made by :meth:`add_subparsers` are of this class too."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # argparse consults this pattern to decide whether a leading '-' starts an option; with no
        # option that looks like a number, a match is taken as a value.
        self._negative_number_matcher = NEGATIVE_VALUE

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")
