"""The generated tables of docs/results.md, from bench/results/*.json.

    python tools/results_tables.py            # rewrite every generated block of docs/results.md
    python tools/results_tables.py --check    # exit 1 if a block differs from what the results give

A block is the text between ``<!-- table:NAME -->`` and ``<!-- /table -->``; NAME is a
function below (realtime, realtime_one_core, soak, gap), each reading its results file.
test/test_docs.py keeps the committed page equal to what this writes.
"""
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
PAGE = ROOT / "docs" / "results.md"
BLOCK = re.compile(r"(<!-- table:(\w+) -->\n)(.*?)(<!-- /table -->)", re.S)


def fmt_lat(lat):
    return f"{lat['p50_ms']:.2f} / {lat['p99_ms']:.2f} / {lat['max_ms']:.1f}" if lat else "–"


def host(r: dict) -> str:
    """The host facts a run was measured on (comparable between hosts)."""
    env = r.get("environment", {})
    h = env.get("host_speed") or {}
    facts = [env.get("cpu_model") or "?", f"{len(r.get('cpus') or []) or env.get('cpus_usable')} CPU(s) used"]
    if h:
        facts.append(f"clock read {h['clock_read_ns']:.0f} ns, 10⁷-step Python loop {h['python_loop_1e7_s']:.2f} s")
    return "Host: " + ", ".join(facts) + f" ({env.get('timestamp', '?')}, commit {str(env.get('git_commit'))[:7]})."


def _g(x, fmt: str) -> str:
    return "–" if x is None else format(x, fmt)


def _pct(x) -> str:
    return "–" if x is None else f"{100 * x:.2f} %"


def _cpu(x: dict) -> str:
    p = x.get("processes") or {}
    names = [n for n in ("plant", "controller", "recorder") if n in p]
    if not names:
        return "–"
    return " / ".join(f"{p[n]['cpu_cores']:.2f}" for n in names) + f" ({sum(p[n]['cpu_cores'] for n in names):.2f})"


def realtime(name: str = "realtime") -> str:
    r = json.loads((RESULTS / f"{name}.json").read_text())
    L = r["lockstep"]
    rows = [f"{r['runs']} runs × {r['seconds']:g} s at {r['rate_hz']:g} Hz, `{Path(r['config']).name}`, every "
            f"process on CPU(s) {r.get('cpus')}; lockstep reference over [5, {r['seconds']:g}] s: max |e_p| "
            f"{L['max_abs_position_error_rad']:.3g} rad, max |λ̃| {L['max_abs_force_error_N']:.3g} N, TV "
            f"{' / '.join(f'{x:.1f}' for x in L['torque_total_variation_Nm_per_s'])} N·m/s. Latency is state stamp "
            "→ command arrival at the plant, ms. " + host(r), "",
            "| scheduling | run | outcome | max \\|e_p\\| rad | max \\|λ̃\\| N | TV N·m/s | on time | "
            "answered in time | latency p50 / p99 / max | re-starts | recorder missed | "
            "CPU cores plant / controller / recorder (total) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for key, runs in r["realtime"].items():
        for i, x in enumerate(runs):
            tv = " / ".join(f"{v:.1f}" for v in x["torque_total_variation_Nm_per_s"] or []) or "–"
            rows.append(f"| {key} | {i + 1} | {x.get('outcome', '–')} | {_g(x['max_abs_position_error_rad'], '.3g')} | "
                        f"{_g(x['max_abs_force_error_N'], '.3g')} | {tv} | {_pct(x['on_time_fraction'])} | "
                        f"{_pct(x['answered_in_time_fraction'])} | {fmt_lat(x['command_latency_ms'])} | "
                        f"{x.get('restarts', '–')} | {sum(x['recorder_missed'].values())} | {_cpu(x)} |")
        e = r["echo"][key]
        rows.append(f"| {key} | echo | | | | | {_pct(e['on_time_fraction'])} | "
                    f"{_pct(e['answered_in_time_fraction'])} | {fmt_lat(e['command_latency_ms'])} | | | {_cpu(e)} |")
    rows += ["", "| target | " + " | ".join(r["targets"]) + " |", "|---|" + "---|" * len(r["targets"])]
    first = next(iter(r["targets"].values()))
    want = first.get("targets", {"on_time": 0.999, "answered_in_time": 0.995, "cpu_total_cores": 1.2})
    spec = [("divergences", "0 divergences", "divergences", "{:d}"),
            ("tracking", "tracking within 1.2× lockstep (e_p; λ̃)", None, None),
            ("tv", "TV within 2× lockstep", "tv_ratio", "{:.2f}×"),
            ("on_time", f"≥ {100 * want['on_time']:g} % states on time", "on_time_min", None),
            ("answered", f"≥ {100 * want['answered_in_time']:g} % answered in time", "answered_in_time_min", None),
            ("latency", "latency p99 ≤ 1.2× echo p99", "latency_ratio_to_echo", "{:.2f}×"),
            ("recorder", "recorder loses 0", "recorder_missed_total", "{:d}"),
            ("cpu", f"total ≤ {want['cpu_total_cores']:g} cores", "cpu_total_cores_max", "{:.2f}")]
    for met_key, label, val_key, f in spec:
        cells = []
        for t in r["targets"].values():
            mark = "✓" if t["met"][met_key] else "✗"
            if met_key == "tracking":
                v = f"{t['tracking_ratio_e_p']:.2f}× ; {t['tracking_ratio_lambda']:.2f}×"
            elif met_key in ("on_time", "answered"):
                v = f"min {100 * t[val_key]:.2f} %"
            else:
                v = f.format(t[val_key]) if t[val_key] is not None else "–"
            cells.append(f"{mark} {v}")
        rows.append(f"| {label} | " + " | ".join(cells) + " |")
    if "held" in first:
        rows.append("| runs held / safe stops / diverged | " + " | ".join(
            f"{t['held']} / {t['safe_stops']} / {t['divergences']}" for t in r["targets"].values()) + " |")
    return "\n".join(rows)


def realtime_one_core() -> str:
    return realtime("realtime_one_core")


def gap() -> str:
    r = json.loads((RESULTS / "gap.json").read_text())
    rows = [f"`{Path(r['config']).name}`, the controller silent from t = 5 s, the plant holding the last command "
            "for 3 periods and then braking; tracking over [gap end + 2 s, 9 s]. " + host(r), "",
            "| gap ms | ride through: peak \\|τ\\| N·m | held at the limit s | max \\|e_p\\| rad | "
            "re-start: peak \\|τ\\| N·m | held at the limit s | max \\|e_p\\| rad |", "|---|---|---|---|---|---|---|"]

    def cells(x):
        if x["diverged"]:
            return "diverged | | "
        return f"{x['peak_tau_after_gap']:.1f} | {x['held_at_limit_s']:.3f} | {x['max_abs_e_p']:.2e}"
    for row in r["rows"]:
        rows.append(f"| {row['gap_ms']} | {cells(row['ride_through'])} | {cells(row['restart'])} |")
    return "\n".join(rows)


def soak() -> str:
    s = json.loads((RESULTS / "soak.json").read_text())
    return _soak(s) + " " + host(s)


def _soak(s: dict) -> str:
    slope = ", ".join(f"{n} {v:+.3f} MB/min" for n, v in s["rss_slope_mb_per_min"].items() if v is not None)
    growth = ", ".join(f"{n} {v:+.2f} MB" for n, v in s["rss_growth_mb_after_warmup"].items() if v is not None)
    pv = s["published_vs_recorded"] or {}
    missed = sum(m["missed"] for m in pv.values())
    return (f"{s['seconds']:g} s at 1 kHz with SCHED_FIFO measured RSS slopes {slope} (growth after the "
            f"60 s warm-up: {growth}), max |σ| {s['max_abs_sigma']:.1e}, {s['late_ticks']} late ticks "
            f"({s['skipped_states']} states skipped), {s['command_timeouts']} command timeouts, and "
            f"{missed} messages missed by the recorder out of "
            f"{sum(m['published'] for m in pv.values())} published (`bench/results/soak.json`).")


def render(text: str) -> str:
    """``text`` with every generated block rewritten from the results (a missing results file: the
    block says so)."""
    def block(m):
        fn = globals()[m.group(2)]
        try:
            body = fn()
        except FileNotFoundError as e:
            body = f"(not measured yet: {Path(e.filename).name} is missing)"
        return f"{m.group(1)}{body}\n{m.group(4)}"
    return BLOCK.sub(block, text)


def main(argv: list[str]) -> int:
    text = PAGE.read_text()
    new = render(text)
    if "--check" in argv:
        return 0 if new == text else 1
    PAGE.write_text(new)
    print(f"wrote {PAGE.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
