"""The help formatter of the ``gcs`` commands."""

from __future__ import annotations

import argparse


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``(default: X)`` after an option's help, unless its help already tells the default or there is
    none worth telling (None, a flag's False, an empty list): ``--seed`` reads "random seed
    (default: mission's)", not "... (default: mission's) (default: None)"."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        nothing = default is None or default is False or default == [] or default is argparse.SUPPRESS
        if "default" in text.lower() or nothing or not action.option_strings:
            return text
        return super()._get_help_string(action)
