"""Every command and subcommand of both programs has help text and exits 0 on --help."""

import subprocess
import sys

import pytest

from gcs.cli import build_parser as gcs_parser
from vehicle_sim.cli import build_parser as sim_parser


def subcommands(parser):
    for action in parser._subparsers._group_actions if parser._subparsers else []:
        if hasattr(action, "choices") and action.choices:
            yield from action.choices.items()


@pytest.mark.parametrize("module,build", [("gcs", gcs_parser), ("vehicle_sim", sim_parser)])
def test_help_for_every_subcommand(module, build):
    from tests.parallel_cli import run_all

    names = []
    for name, sub in subcommands(build()):
        assert sub.description or sub.format_help().strip(), name
        for action in sub._actions:
            if action.dest != "help" and action.option_strings:
                assert action.help, f"{module} {name} {action.option_strings} has no help text"
        names.append(name)
    # The top-level and every subcommand's --help, side by side (each is a Python start-up).
    top, *subs = run_all(
        [[sys.executable, "-m", module, "--help"]] + [[sys.executable, "-m", module, name, "--help"] for name in names],
        timeout_s=60,
    )
    assert top.returncode == 0, top.stderr
    assert "usage:" in top.stdout
    for name, out in zip(names, subs):
        assert out.returncode == 0, (name, out.stderr)
        assert name in out.stdout


@pytest.mark.parametrize("module", ["gcs", "vehicle_sim"])
def test_unknown_subcommand_is_a_usage_error_not_a_traceback(module):
    out = subprocess.run([sys.executable, "-m", module, "no-such-command"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "Traceback" not in out.stderr
    assert "invalid choice" in out.stderr


def test_every_bench_script_has_help():
    """Each ``bench/*.py`` that takes options answers ``--help`` (exit 0, a usage line), side by side."""
    from pathlib import Path

    from tests.parallel_cli import run_all

    bench = Path(__file__).resolve().parents[1] / "bench"
    scripts = sorted(p for p in bench.glob("*.py") if "argparse" in p.read_text("utf-8"))
    assert len(scripts) >= 10, scripts
    outs = run_all([[sys.executable, str(p), "--help"] for p in scripts], timeout_s=120)
    for script, out in zip(scripts, outs):
        assert out.returncode == 0, (script.name, out.stderr[-2000:])
        assert "usage:" in out.stdout, script.name
