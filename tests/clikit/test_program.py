"""clikit.program: the parser and main that ``gcs`` and ``vehicle-sim`` share."""

import sys
import types

import pytest

from clikit.errors import UserError
from clikit.program import EXIT_INTERRUPTED, build_program_parser, run_program


@pytest.fixture
def program(monkeypatch):
    """A program ``demo`` with one subcommand ``go`` whose behaviour ``--do`` chooses."""
    module = types.ModuleType("clikit_test_commands")

    def go(args):
        if args.do == "fail":
            raise UserError("no such thing")
        if args.do == "interrupt":
            raise KeyboardInterrupt
        return 7

    def register(sub):
        p = sub.add_parser("go", help="go somewhere")
        p.add_argument("--do", default="ok", help="what to do")
        p.set_defaults(func=go)

    module.register = register
    monkeypatch.setitem(sys.modules, module.__name__, module)
    return build_program_parser("demo", "A demonstration.", [module.__name__])


def test_the_subcommands_exit_status_is_the_programs(program):
    assert run_program(program, ["go"], say_interrupted=True) == 7


def test_a_user_error_is_one_line_naming_program_and_command(program, capsys):
    assert run_program(program, ["go", "--do", "fail"], say_interrupted=True) == 2
    assert capsys.readouterr().err == "demo go: error: no such thing\n"


@pytest.mark.parametrize("say", [True, False])
def test_ctrl_c_exits_130_and_says_so_when_asked(program, capsys, say):
    assert run_program(program, ["go", "--do", "interrupt"], say_interrupted=say) == EXIT_INTERRUPTED == 130
    assert capsys.readouterr().err == ("demo go: interrupted\n" if say else "")


def test_no_subcommand_prints_help_and_exits_2(program, capsys):
    assert run_program(program, [], say_interrupted=True) == 2
    out = capsys.readouterr().out
    assert "usage: demo" in out and "go somewhere" in out
