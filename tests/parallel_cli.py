"""Run several short CLI processes at once (each a Python start-up of ~1-2 s, mostly imports), so tests
of one-line error messages do not pay the start-ups one after the other. Every process is waited for
or killed before returning."""

from __future__ import annotations

import subprocess
from collections.abc import Sequence


def run_all(
    argvs: Sequence[Sequence[str]], *, timeout_s: float = 120.0, max_parallel: int = 3, **popen_kw
) -> list[subprocess.CompletedProcess]:
    """``subprocess.run(argv, capture_output=True, text=True)`` for every argv, ``max_parallel`` at a time.

    Results in argv order. ``timeout_s`` bounds each process (from its start); one that overruns is
    killed and raises :class:`subprocess.TimeoutExpired` after the others were stopped too.
    """
    results: list[subprocess.CompletedProcess | None] = [None] * len(argvs)
    pending = list(enumerate(argvs))
    while pending:
        batch, pending = pending[:max_parallel], pending[max_parallel:]
        procs = []
        try:
            for i, argv in batch:
                procs.append(
                    (
                        i,
                        argv,
                        subprocess.Popen(
                            list(argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen_kw
                        ),
                    )
                )
            for i, argv, proc in procs:
                out, err = proc.communicate(timeout=timeout_s)
                results[i] = subprocess.CompletedProcess(list(argv), proc.returncode, out, err)
        finally:
            for _, _, proc in procs:
                if proc.poll() is None:
                    proc.kill()
                    proc.communicate()
    return results  # type: ignore[return-value]
