"""The latest result of every benchmark as markdown tables, read from the files in bench/results/.

Each bench has one result file (its latest run; ``bench/README.md`` says which command writes it).
This script reads them and makes two tables: the full one for ``bench/README.md`` (the bench, its
headline figures, its target, whether the target is met, the file) and a short one for the
top-level ``README.md`` (one figure per bench). ``--write`` puts each into its file between the
``<!-- summary:begin -->`` and ``<!-- summary:end -->`` markers; ``--check`` exits 1 if either
differs from what the files give (``tests/bench/test_summarize.py`` checks the same). A bench
without a result file gets a row saying so: no figure is written by hand.

Usage::

    python bench/summarize.py [--write | --check] [--results DIR]

Without an option it prints the full table. Reads only, except ``--write``; asserts nothing.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
RESULTS_DIR = BENCH_DIR / "results"
README = BENCH_DIR / "README.md"
TOP_README = BENCH_DIR.parent / "README.md"
BEGIN = "<!-- summary:begin -->"
END = "<!-- summary:end -->"


@dataclass(frozen=True)
class Row:
    """One line of the table."""

    bench: str
    """The bench script, e.g. ``physics.py``."""
    figure: str
    """Its headline figures, as the result file holds them."""
    short: str
    """Its one headline figure, for the top-level README."""
    target: str
    """What the figure should reach (``-`` for a bench without a target)."""
    met: str
    """``yes``, ``no``, ``-`` (no target) or ``n/a`` (no result file)."""
    file: str
    """The result file, relative to ``bench/``."""


def _load_json(path: Path):
    return json.loads(path.read_text("utf-8"))


def _yes(ok: bool) -> str:
    return "yes" if ok else "no"


def _span(values, fmt: str = "{:.1f}", unit: str = "") -> str:
    """``a-b`` (or ``a`` when all are equal) of the values, each formatted with ``fmt``."""
    lo, hi = fmt.format(min(values)), fmt.format(max(values))
    return (lo if lo == hi else f"{lo}-{hi}") + unit


def _thousands(x: float) -> str:
    return f"{x:,.0f}"


def _pct(x: float) -> str:
    return f"{100.0 * x:.1f} %"


def _us(x: float) -> str:
    """Microseconds: one decimal below 100, whole numbers (thousands separated) above."""
    return f"{x:,.1f}" if x < 100 else f"{x:,.0f}"


def _physics(path: Path) -> tuple[str, str, str, str]:
    rates = {}
    for line in path.read_text("utf-8").splitlines():
        if line.strip():
            rec = json.loads(line)
            rates[rec["n"]] = rec["vehicle_steps_per_s"]
    figure = "; ".join(f"n = {n:,}: {_thousands(r)}" for n, r in sorted(rates.items())) + " vehicle-steps/s"
    short = f"{rates[1] / 1e6:.1f} M vehicle-steps/s at n = 1, {rates[100] / 1e6:.1f} M at n = 100"
    met = rates.get(1, 0) >= 10_000 and rates.get(100, 0) >= 100_000
    return figure, short, ">= 10,000 at n = 1, >= 100,000 at n = 100", _yes(met)


def _vehicle(path: Path) -> tuple[str, str, str, str]:
    d = _load_json(path)
    figure = (
        f"{d['cpu_s_per_vehicle_s_at_1x']:.3f} CPU-s per vehicle-s at 1x; {d['max_speedup']:.1f}x flat out "
        f"({d['cpu_limited_speedup']:.1f}x CPU-limited)"
    )
    short = f"{d['cpu_s_per_vehicle_s_at_1x']:.3f} CPU-s per vehicle-s; {d['max_speedup']:.0f}x flat out"
    t = d["targets"]
    met = d["cpu_s_per_vehicle_s_at_1x"] <= t["cpu_s_per_vehicle_s_at_1x"] and d["max_speedup"] >= t["max_speedup"]
    return figure, short, f"<= {t['cpu_s_per_vehicle_s_at_1x']} CPU-s, >= {t['max_speedup']}x", _yes(met)


def _node_tick(path: Path) -> tuple[str, str, str, str]:
    d = _load_json(path)
    b = d.get("breakdown_us_per_vehicle_tick", {})
    parts = ", ".join(f"{k} {v:.0f}" for k, v in b.items() if k != "poll")
    us = d["us_per_vehicle_tick"]["mean"]
    figure = (
        f"n = {d['n']}: {us:.1f} us per vehicle-tick ({parts}); "
        f"real-time factor {d['real_time_factor']:.2f} on one core"
    )
    return figure, f"{us:.0f} us per vehicle-tick at n = {d['n']}", "-", "-"


def _gcs_rx(path: Path) -> tuple[str, str, str, str]:
    d = _load_json(path)
    figure = (
        f"n = {d['n']}: {d['us_per_message']:.1f} us per message, {d['us_per_datagram']:.0f} us per datagram; "
        f"{d['cpu_s_per_vehicle_s'] * 1e3:.2f} ms CPU per vehicle-second ({d['vehicles_per_core']:.0f} vehicles "
        f"per core, receive path only)"
    )
    return figure, f"{d['us_per_message']:.1f} us per received message at n = {d['n']}", "-", "-"


def _recorder(path: Path) -> tuple[str, str, str, str]:
    d = _load_json(path)
    rate = d["mavlink_msgs_per_s_cpu"]
    figure = (
        f"{_thousands(rate)} msg/s per CPU-s; "
        f"{d['bytes_per_vehicle_minute_mavlink'] / 1e6:.2f} MB per vehicle-minute "
        f"({d['bytes_per_vehicle_minute_with_foxglove'] / 1e6:.2f} MB with the Foxglove channels)"
    )
    return figure, f"{_thousands(rate)} msg/s per CPU-s", ">= 50,000 msg/s", _yes(rate >= 50_000)


def _coordinator(path: Path) -> tuple[str, str, str, str]:
    res = _load_json(path)["results"]
    figure = "; ".join(f"n = {r['n']:,}: {_us(r['us_per_step'])} us" for r in res) + " per step"
    first = res[0]
    return figure, f"{_us(first['us_per_step'])} us per step at n = {first['n']}", "-", "-"


def _random_starts(path: Path) -> tuple[str, str, str, str]:
    c = _load_json(path)["configs"]
    robust, spec = c["robust"], c["spec"]
    figure = (
        f"angular + repulsion: {robust['converged']} of {robust['runs']} converge, min separation "
        f"{robust['min_separation_m']:.2f} m; the thesis's law: {spec['converged']} of {spec['runs']}, "
        f"{spec['min_separation_m']:.2f} m"
    )
    short = f"{robust['converged']} of {robust['runs']} converge, min separation {robust['min_separation_m']:.2f} m"
    met = robust["converged"] == robust["runs"] and robust["min_separation_m"] >= 0.5
    return figure, short, "all converge, min separation >= 0.5 m", _yes(met)


def _simulate(path: Path) -> tuple[str, str, str, str]:
    case = _load_json(path)["cases"]["thesis_5quad"]
    one, batch, cli = case["one_seed"], case["batch"], case.get("cli_jobs")
    figure = f"one seed {one['rtf_aggregate']:,.0f}x; {batch['seeds']} seeds in a batch {batch['rtf_aggregate']:,.0f}x"
    if cli:
        figure += f"; `--jobs {cli['jobs']}` {cli['rtf_aggregate']:,.0f}x"
    short = f"{batch['rtf_aggregate']:,.0f}x ({batch['seeds']}-seed batch), one seed {one['rtf_aggregate']:,.0f}x"
    return figure + " real time", short, ">= 500x (Monte-Carlo batch)", _yes(batch["rtf_aggregate"] >= 500)


_WIND_LINE = re.compile(r"n=\s*(\d+):\s*([0-9.]+) us/step")


def _wind(path: Path) -> tuple[str, str, str, str]:
    us = [
        float(m.group(2))
        for m in map(_WIND_LINE.search, path.read_text("utf-8").splitlines())
        if m and m.group(1) == "100"
    ]
    return (
        f"{_span(us)} us per step for 100 vehicles ({len(us)} cases)",
        f"{_span(us, '{:.0f}')} us per step, n = 100",
        "-",
        "-",
    )


def _mission_safety_distance_m(mission: str) -> float:
    """The guard's safety distance of the mission a bench flew (``formation.safety_distance_m``)."""
    sys.path.insert(0, str(BENCH_DIR.parent))
    from gcs.mission import load_mission

    path = Path(mission)
    return load_mission(
        path if path.is_absolute() else BENCH_DIR.parent / "missions" / path.name
    ).formation.safety_distance_m


def _faults(path: Path) -> tuple[str, str, str, str]:
    d = _load_json(path)
    cells = d["cells"]
    converged = sum(c["outcome"].startswith("converged") for c in cells)
    runs = cells + ([d["one_vehicle_blackout"]] if d.get("one_vehicle_blackout") else [])
    endings = [e for c in runs for e in c.get("endings", {}).values()]
    down = sum(e in ("landed_disarmed", "landed_by_failsafe") for e in endings)
    safety_m = _mission_safety_distance_m(d["mission"])
    min_sep = min((c["min_separation_m"] for c in runs if c.get("min_separation_m") is not None), default=None)
    figure = (
        f"{converged} of {len(cells)} loss/delay cells converge "
        f"(loss up to {100 * max(c['loss'] for c in cells):.0f} %, "
        f"delay up to {max(c['delay_ms'] for c in cells):.0f} ms); {down} of {len(endings)} vehicle endings "
        "landed and disarmed"
    )
    short = f"{converged} of {len(cells)} cells converge, {down} of {len(endings)} vehicles landed"
    if min_sep is not None:
        figure += f"; minimum separation {min_sep:.2f} m"
    b = d.get("one_vehicle_blackout")
    lost_s = None
    if b:
        lost_s = b["gcs_declared_lost_after_cut_s"]
        figure += (
            f"; blackout: failsafe hold {b['vehicle_failsafe_after_cut_s']:.1f} s, declared lost "
            f"{lost_s:.2f} s after the cut"
        )
        short += f"; lost {lost_s:.2f} s after a cut"
    met = (
        bool(cells)
        and down == len(endings) > 0
        and lost_s is not None
        and lost_s <= 3.0
        and min_sep is not None
        and min_sep >= safety_m
    )
    return (
        figure,
        short,
        (f"every vehicle landed in every cell, separation >= {safety_m:g} m; lost within 3 s"),
        _yes(met),
    )


def _scale(path: Path) -> tuple[str, str, str, str]:
    res = {r["n"]: r for r in _load_json(path)["results"]}
    parts = []
    for n, r in sorted(res.items()):
        if n in (100, max(res)):
            cpu = r["cpu_load"]
            parts.append(
                f"n = {n}: real-time factor {r['real_time_factor']:.4f}, setpoint latency p99 "
                f"{r['setpoint_latency_ms']['p99']:.1f} ms, loop p99 {r['gcs_loop_ms']['p99']:.1f} ms, "
                f"CPU {cpu['gcs']:.2f} / {cpu['vehicle_process_max']:.2f} core (ground station / vehicles)"
            )
    r100, r250 = res.get(100), res.get(250)
    short = "; ".join(
        f"n = {n} at real-time factor {r['real_time_factor']:.2f}" for n, r in ((100, r100), (250, r250)) if r
    )
    met = (
        r100 is not None
        and r250 is not None
        and r100["real_time_factor"] >= 0.99
        and max(r100["cpu_load"].values()) < 0.5
        and r250["real_time_factor"] >= 0.99
        and r250["setpoint_latency_ms"]["p99"] <= 20.0
        and r250["messages"]["vehicle_to_gcs"]["dropped"] == 0
        and r250["converged"]
    )
    target = "n = 250: real-time factor >= 0.99, p99 <= 20 ms, none dropped; n = 100: each process < 0.5 core"
    return "; ".join(parts), short or "n = 100 and 250 not flown", target, _yes(met)


def _fast_runs(path: Path) -> list[dict]:
    return [r for r in _load_json(path)["runs"] if r["speedup_requested"] > 1.0]


SPEEDUP_SLOW_STRETCH_MS = 55.0
"""A flight whose ``yardstick_ms_before`` reads at least this flew on an ordinary (not fast) stretch."""


def _speedup(path: Path) -> tuple[str, str, str, str]:
    runs = _fast_runs(path)
    by_s: dict[float, list[float]] = {}
    for r in runs:
        by_s.setdefault(r["speedup_requested"], []).append(r["achieved_speedup"])
    parts = [f"{_span(v)}x for {s:g}x asked" for s, v in sorted(by_s.items())]
    rms = max(abs(x) for r in runs for x in r["rms_rel_diff"].values())
    spans = [abs(r["log_span_rel_diff"]) for r in runs if "log_span_rel_diff" in r]
    slow = [r for r in runs if r.get("yardstick_ms_before", 0.0) >= SPEEDUP_SLOW_STRETCH_MS]
    met = sum(r["target_met"] for r in runs)
    figure = (
        f"{met} of {len(runs)} flights met the target: " + ", ".join(parts) + f"; RMS within {_pct(rms)} of the 1x run"
    )
    if spans:
        figure += f"; log span within {_pct(max(spans))} of the 1x log's"
    if slow:
        figure += f"; {len(slow)} flights on a stretch with yardstick >= {SPEEDUP_SLOW_STRETCH_MS:g} ms: " + ", ".join(
            f"{r['achieved_speedup']:.2f}x at {r['yardstick_ms_before']:.0f} ms" for r in slow
        )
    speeds = " / ".join(f"{s:g}x" for s in sorted(by_s))
    short = f"{met} of {len(runs)} flights at {speeds} met it ({len(slow)} at yardstick >= 55 ms)"
    short += f"; RMS within {_pct(rms)}"
    ok = (
        met == len(runs)
        and rms <= 0.01
        and bool(slow)
        and all(r["achieved_speedup"] >= 20.0 for r in slow)
        and (not spans or max(spans) <= 0.01)
    )
    target = ">= 20x on a stretch with yardstick >= 55 ms, RMS and log span within 1 % of the 1x run"
    return figure, short, target, _yes(ok)


def _speedup_ceiling(path: Path) -> tuple[str, str, str, str]:
    by_s: dict[float, list[float]] = {}
    for r in _fast_runs(path):
        by_s.setdefault(r["speedup_requested"], []).append(r["formation_speedup"])
    figure = "setpoint stream " + ", ".join(f"{_span(v)}x for {s:g}x asked" for s, v in sorted(by_s.items()))
    top = max(max(v) for v in by_s.values())
    return figure, f"setpoint stream up to {top:.1f}x", "-", "-"


def _load_thesis_module():
    spec = importlib.util.spec_from_file_location("bench_thesis", BENCH_DIR / "thesis.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _thesis(path: Path) -> tuple[str, str, str, str]:
    thesis = _load_thesis_module()
    scenarios = _load_json(path)["scenarios"]
    converged = sum(bool((s.get("report") or {}).get("formation", {}).get("converged")) for s in scenarios.values())
    position = attitude = 0
    for (n, wind), (t_att, t_xy, t_z) in thesis.TARGETS.items():
        vs = scenarios[thesis.scenario_name(n, "ib", wind)]["report"]["vehicles"].values()
        attitude += max(max(v["rms"][a] for a in ("phi", "theta", "psi")) for v in vs) <= t_att
        position += max(max(v["rms"]["x"], v["rms"]["y"]) for v in vs) <= t_xy and max(v["rms"]["z"] for v in vs) <= t_z
    k = len(thesis.TARGETS)
    figure = (
        f"{converged} of {len(scenarios)} scenarios converge; IB position targets met in {position} of {k}, "
        f"attitude in {attitude} of {k}"
    )
    short = f"{converged} of {len(scenarios)} converge; IB position {position} of {k}, attitude {attitude} of {k}"
    return figure, short, "the thesis's IB RMS (Tables 5.2-5.7)", _yes(position == attitude == k)


def _simulate_cluster(path: Path) -> tuple[str, str, str, str]:
    d = _load_json(path)
    r, c = d["reports"], d["cluster"]
    killed = c["worker_killed"] is not None
    figure = (
        f"{r['identical']} of {d['seeds']} seeds' reports identical to one process on a two-worker cluster, "
        f"{'one worker killed after ' + format(c['killed_after_s'], '.1f') + ' s' if killed else 'no worker killed'}; "
        f"{c['wall_s']:.1f} s against {d['one_process']['wall_s']:.1f} s in one process"
    )
    short = f"{r['identical']} of {d['seeds']} seeds identical on 2 workers, one killed"
    met = killed and c["exit_status"] == 0 and r["identical"] == d["seeds"] == r["cluster"] and not r["differing_seeds"]
    return figure, short, "every seed identical, a killed worker's seeds re-run", _yes(met)


def _cluster(path: Path) -> tuple[str, str, str, str]:
    d = _load_json(path)
    parts = []
    for name in ("dask", "ray"):
        e = d.get(name, {})
        if e.get("installed"):
            parts.append(
                f"{name}: start {e['startup_s']:.1f} s, {e['rss_mb']:.0f} MB, {e['batches_s']:.2f} s for "
                f"{d['batches']} tasks ({d['ideal_batches_s']:.1f} s ideal), "
                f"{'re-ran' if e['recovered'] else 'lost'} a killed worker's"
            )
    dask = d["dask"]
    short = f"Dask: {dask['startup_s']:.1f} s to start, {dask['rss_mb']:.0f} MB, a killed worker's batch re-run"
    return "; ".join(parts), short, "the engine gcs simulate runs on (Dask)", _yes(bool(dask.get("recovered")))


#: (bench script, result file relative to bench/results/, reader) in the table's order.
BENCHES = [
    ("physics.py", "physics.jsonl", _physics),
    ("vehicle.py", "vehicle.json", _vehicle),
    ("node_tick.py", "node_tick.json", _node_tick),
    ("recorder.py", "recorder.json", _recorder),
    ("gcs_rx.py", "gcs_rx.json", _gcs_rx),
    ("wind.py", "wind.txt", _wind),
    ("coordinator.py", "coordinator.json", _coordinator),
    ("coordinator_random_starts.py", "coordinator_random_starts.json", _random_starts),
    ("simulate.py", "simulate.json", _simulate),
    ("cluster.py", "cluster.json", _cluster),
    ("simulate_cluster.py", "simulate_cluster.json", _simulate_cluster),
    ("faults.py", "faults.json", _faults),
    ("scale.py", "scale.json", _scale),
    ("speedup.py", "speedup.json", _speedup),
    ("speedup.py --speedup 30 40", "speedup_ceiling.json", _speedup_ceiling),
    ("thesis.py", "thesis/thesis.json", _thesis),
]


def rows(results_dir: Path = RESULTS_DIR) -> list[Row]:
    """One row per bench, from the files in ``results_dir``."""
    out = []
    for bench, name, read in BENCHES:
        path = results_dir / name
        if path.is_file():
            figure, short, target, met = read(path)
        else:
            figure, short, target, met = "no committed result", "no committed result", "-", "n/a"
        out.append(Row(bench, figure, short, target, met, f"results/{name}"))
    return out


def table(results_dir: Path = RESULTS_DIR) -> str:
    """bench/README.md's table: every headline figure and the result file (ends with a newline)."""
    lines = ["| bench | latest result | target | met | result file |", "| --- | --- | --- | --- | --- |"]
    for r in rows(results_dir):
        lines.append(f"| `{r.bench}` | {r.figure} | {r.target} | {r.met} | [`{r.file}`]({r.file}) |")
    return "\n".join(lines) + "\n"


def short_table(results_dir: Path = RESULTS_DIR) -> str:
    """The top-level README's table: one figure per bench, linking to bench/README.md (ends with a newline)."""
    lines = ["| bench | latest result | target | met |", "| --- | --- | --- | --- |"]
    for r in rows(results_dir):
        lines.append(f"| [`{r.bench}`](bench/README.md) | {r.short} | {r.target} | {r.met} |")
    return "\n".join(lines) + "\n"


#: The files whose marked region this script writes, and which table goes there.
TARGETS = {README: table, TOP_README: short_table}


def region(text: str) -> str:
    """What lies between the markers in ``text`` (without the newline after the begin marker)."""
    start, end = text.index(BEGIN) + len(BEGIN), text.index(END)
    return text[start:end].lstrip("\n")


def with_table(text: str, new_table: str) -> str:
    """``text`` with the region between the markers replaced by ``new_table``."""
    start, end = text.index(BEGIN) + len(BEGIN), text.index(END)
    return text[:start] + "\n" + new_table + text[end:]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="rewrite the tables in bench/README.md and README.md")
    mode.add_argument("--check", action="store_true", help="exit 1 if a table there differs from the files")
    ap.add_argument("--results", type=Path, default=RESULTS_DIR, help="result directory (default bench/results)")
    args = ap.parse_args(argv)
    if not (args.write or args.check):
        sys.stdout.write(table(args.results))
        return 0
    stale = []
    for path, make in TARGETS.items():
        new, text = make(args.results), path.read_text("utf-8")
        if args.write:
            path.write_text(with_table(text, new), "utf-8")
            print(f"wrote the table into {path}")
        elif region(text) != new:
            stale.append(path)
            print(f"{path}: the table differs from bench/results; run bench/summarize.py --write")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
