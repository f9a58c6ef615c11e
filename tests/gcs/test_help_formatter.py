"""``gcs`` commands' --help: every option's default told once, and only where there is one to tell."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys

import pytest

from gcs.commands._help import DefaultsHelpFormatter


def _help(parser: argparse.ArgumentParser) -> str:
    return " ".join(parser.format_help().split())  # argparse wraps lines: compare on one line


def test_a_default_is_added_only_where_the_help_does_not_tell_it_and_there_is_one():
    p = argparse.ArgumentParser(formatter_class=DefaultsHelpFormatter)
    p.add_argument("--rate", type=float, default=50.0, help="setpoint rate, Hz")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: mission's)")
    p.add_argument("--out", default=None, help="output directory")
    p.add_argument("--quiet", action="store_true", help="fewer lines")
    p.add_argument("--param", action="append", default=[], help="NAME=VALUE, repeatable")
    p.add_argument("--mode", default="rx", help="rx (the default) or tx")
    p.add_argument("--loss", type=float, default=0.0, help="fraction of datagrams dropped")
    p.add_argument("--gain", type=float, default=2.0, help="Default 2: the thesis's")
    text = _help(p)
    assert "setpoint rate, Hz (default: 50.0)" in text
    assert "random seed (default: mission's) --out" in text  # nothing appended
    assert "(default: None)" not in text and "(default: False)" not in text and "(default: [])" not in text
    assert "rx (the default) or tx -h" not in text and "(default: rx)" not in text
    assert "fraction of datagrams dropped (default: 0.0)" in text  # a zero is a default worth telling
    assert "(default: 2.0)" not in text  # told already, with a capital D


@pytest.mark.parametrize("command", ["run", "fly", "report", "simulate", "replay"])
def test_no_option_of_the_gcs_commands_tells_its_default_twice_or_says_none(command):
    out = subprocess.run(
        [sys.executable, "-m", "gcs", command, "--help"], capture_output=True, text=True, timeout=60, check=True
    ).stdout
    text = " ".join(out.split())
    assert "(default: None)" not in text and "(default: False)" not in text
    # An option's help block runs from one "--option" to the next; none has two "(default" in it.
    for block in re.split(r"\s(?=-{1,2}[a-z])", text):
        assert block.count("(default") <= 1, block
