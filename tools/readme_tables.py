"""Print the README's realtime and soak tables from bench/results/realtime.json and soak.json.

    python tools/readme_tables.py realtime
    python tools/readme_tables.py soak
"""
import json
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "bench" / "results"


def fmt_lat(lat):
    return f"{lat['p50_ms']:.2f} / {lat['p99_ms']:.2f} / {lat['max_ms']:.1f}" if lat else "–"


def realtime() -> str:
    r = json.loads((RESULTS / "realtime.json").read_text())
    L = r["lockstep"]
    rows = [f"{r['runs']} runs × {r['seconds']:g} s at {r['rate_hz']:g} Hz, `{Path(r['config']).name}`; lockstep "
            f"reference over [5, {r['seconds']:g}] s: max |e_p| {L['max_abs_position_error_rad']:.3g} rad, max |λ̃| "
            f"{L['max_abs_force_error_N']:.3g} N, "
            f"TV {' / '.join(f'{x:.1f}' for x in L['torque_total_variation_Nm_per_s'])} "
            f"N·m/s. Latency is state stamp → command arrival at the plant, ms.", "",
            "| scheduling | run | max \\|e_p\\| rad | max \\|λ̃\\| N | TV N·m/s | on time | answered in time | "
            "latency p50 / p99 / max | recorder missed | CPU cores plant / controller / recorder (total) | "
            "RSS MB at 10 s → end |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    for key, runs in r["realtime"].items():
        for i, x in enumerate(runs):
            p = x["processes"]
            names = [n for n in ("plant", "controller", "recorder") if n in p]
            cpu = " / ".join(f"{p[n]['cpu_cores']:.2f}" for n in names) + f" ({x['cpu_total_cores']:.2f})"
            rss = " / ".join(f"{p[n]['rss_mb_at_10s']:.0f}→{p[n]['rss_mb_at_end']:.0f}" for n in names)
            tv = " / ".join(f"{v:.1f}" for v in x["torque_total_variation_Nm_per_s"] or [])
            rows.append(f"| {key} | {i + 1} | {x['max_abs_position_error_rad']:.3g} | "
                        f"{x['max_abs_force_error_N']:.3g} | "
                        f"{tv} | {100 * x['on_time_fraction']:.2f} % | {100 * x['answered_in_time_fraction']:.2f} % | "
                        f"{fmt_lat(x['command_latency_ms'])} | {sum(x['recorder_missed'].values())} | {cpu} | {rss} |")
        e = r["echo"][key]
        rows.append(f"| {key} | echo | | | | {100 * e['on_time_fraction']:.2f} % | "
                    f"{100 * e['answered_in_time_fraction']:.2f} % | {fmt_lat(e['command_latency_ms'])} | | | |")
    rows += ["", "| target | " + " | ".join(r["targets"]) + " |", "|---|" + "---|" * len(r["targets"])]
    spec = [("divergences", "0 divergences", "divergences", "{:d}"),
            ("tracking", "tracking within 1.2× lockstep (e_p; λ̃)", None, None),
            ("tv", "TV within 2× lockstep", "tv_ratio", "{:.2f}×"),
            ("on_time", "≥ 99.9 % states on time", "on_time_min", None),
            ("answered", "≥ 99.5 % answered in time", "answered_in_time_min", None),
            ("latency", "latency p99 ≤ 1.2× echo p99", "latency_ratio_to_echo", "{:.2f}×"),
            ("recorder", "recorder loses 0", "recorder_missed_total", "{:d}"),
            ("cpu", "total ≤ 1.2 cores", "cpu_total_cores_max", "{:.2f}")]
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
    return "\n".join(rows)


def soak() -> str:
    s = json.loads((RESULTS / "soak.json").read_text())
    slope = ", ".join(f"{n} {v:+.3f} MB/min" for n, v in s["rss_slope_mb_per_min"].items() if v is not None)
    growth = ", ".join(f"{n} {v:+.2f} MB" for n, v in s["rss_growth_mb_after_warmup"].items() if v is not None)
    pv = s["published_vs_recorded"] or {}
    missed = sum(m["missed"] for m in pv.values())
    return (f"{s['seconds']:g} s at 1 kHz with SCHED_FIFO measured RSS slopes {slope} (growth after the "
            f"60 s warm-up: {growth}), max |σ| {s['max_abs_sigma']:.1e}, {s['late_ticks']} late ticks "
            f"({s['skipped_states']} states skipped), {s['command_timeouts']} command timeouts, and "
            f"{missed} messages missed by the recorder out of "
            f"{sum(m['published'] for m in pv.values())} published (`bench/results/soak.json`).")


if __name__ == "__main__":
    print(realtime() if sys.argv[1:] == ["realtime"] else soak())
