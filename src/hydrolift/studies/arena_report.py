"""report.md, report.html and figures/ of the arena (:mod:`hydrolift.studies.arena`): the settings
and timings, the leaderboard, the tuned gains against the defaults, the generalisation check
(held-out against training median RMS error) and the ECDFs of the held-out metrics."""

from __future__ import annotations

import math
import os
import platform
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hydrolift.outputs import io as hio

__all__ = ["write_arena_report", "ECDF_METRICS", "slug"]

ECDF_METRICS = (("rms_error_deg", "RMS error (deg)"), ("max_abs_error_deg", "max |error| (deg)"), ("max_abs_u_V", "max |u| (V)"),
                ("du_rms", "chatter du_rms (V)"))
"""The held-out metrics drawn as ECDFs (one figure each)."""

_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf", "#d62728")


def slug(label: str) -> str:
    """The file-name form of an arena entry: ``pid+dzi`` -> ``pid_dzi``, ``adrac/reduced`` -> ``adrac_reduced``.

    Parameters
    ----------
    label : str
        the entry (a controller, or ``adrac/<observer>``).
    """
    return label.replace("+", "_").replace("/", "_")


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} x {os.cpu_count()}"
    except OSError:
        pass
    return f"{platform.processor() or platform.machine()} x {os.cpu_count()}"


def _load() -> str:
    try:
        a, b, c = os.getloadavg()
        return f"{a:.2f}, {b:.2f}, {c:.2f}"
    except OSError:  # pragma: no cover
        return "unknown"


def _g(v, fmt="{:.4g}") -> str:
    if isinstance(v, str):
        return v
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def _ecdf_figure(rows, metric: str, label: str):
    import matplotlib.pyplot as plt

    ctrl, gains = np.asarray(rows["controller"]).astype(str), np.asarray(rows["gains"]).astype(str)
    faulted = np.asarray(rows["faulted"], dtype=bool)
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for i, c in enumerate(dict.fromkeys(ctrl.tolist())):
        for g, style in (("tuned", "-"), ("default", ":")):
            m = (ctrl == c) & (gains == g) & ~faulted
            v = np.sort(np.asarray(rows[metric], dtype=float)[m])
            v = v[np.isfinite(v) & (v > 0)]
            total = int(np.sum((ctrl == c) & (gains == g)))
            if v.size == 0 or total == 0:
                continue
            ax.step(v, np.arange(1, v.size + 1) / total, style, where="post", color=_COLOURS[i % len(_COLOURS)],
                    label=f"{c} {g}")
    ax.set_xscale("log")
    ax.set_xlabel(label + " (held-out runs that did not fault)")
    ax.set_ylabel("share of the held-out runs")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7, ncol=2)
    fig.suptitle(f"ECDF of the held-out {label}: tuned (solid) and default gains (dotted)")
    fig.tight_layout()
    return fig


def write_arena_report(out: Path, rows: Mapping[str, np.ndarray], board, specs: Mapping[str, Any], timings: Mapping[str, float], *,
                       params: str, preset: str, seed: int, figures: bool = True,
                       starts: Mapping[str, Mapping[str, Any]] | None = None) -> list[Path]:
    """Write report.md, report.html and figures/ecdf_*.png of an arena into ``out``.

    Parameters
    ----------
    out : Path
        the arena's folder.
    rows : mapping of arrays
        arena.parquet's columns.
    board : list of dict
        the leaderboard.
    specs : mapping
        controller -> its TuneSpec.
    timings : mapping
        controller -> wall time of its tuning (s), and "total".
    params, preset, seed
        the arena's settings.
    figures : bool
        draw the figures.
    starts : mapping, optional
        controller -> the fields its start sets on its default gains (the arena's ``START_SET``
        where the gain set has them; empty or absent: none).
    """
    first = next(iter(specs.values()))
    started = {c: dict(v) for c, v in (starts or {}).items() if v}
    md = ["# Arena: every controller tuned the same way, judged on held-out scenarios", ""]
    md += [f"- plant set `{params}`, preset `{preset}`, seed {seed}; every controller: CMA-ES, budget {first.budget} "
           f"evaluations, population {first.popsize}, from its default gains over its default tuning space"
           + (f"; the start of {', '.join(started)}: the default gains with {next(iter(started.values()))} (the bumpless start, "
              "D31; `START_SET`); the `default` rows: the shipped sets as they are" if started else ""),
           f"- objective: {first.objective.error}, u penalty above {first.objective.u_limit_V:g} V (weights "
           f"{dict(first.objective.weights)}), constraints: "
           + (", ".join(f"{k} <= {v:g}" for k, v in first.objective.constraints.items()) or "none")
           + "; a candidate with a faulted training run is infeasible",
           f"- training: {_describe(first.train)}", f"- held-out: {_describe(first.heldout)}",
           f"- wall time: {timings.get('total', float('nan')):.1f} s in this call (tunings: "
           + ", ".join(f"{c} {timings[c]:.0f} s" for c in specs if c in timings) + f"); CPU {_cpu()}, load at the end {_load()}",
           "- spec hashes: " + ", ".join(f"{c} `{s.hash}`" for c, s in specs.items()), ""]
    md += ["## Leaderboard (held-out runs; ranked by faults, then median RMS error)", "",
           "Statistics over the runs that did not fault. p95 = 95th percentile over the runs.", "",
           "| rank | controller | gains | runs | faults | median RMS e (deg) | p95 RMS e | median max e (deg) | p95 max e | "
           "p95 max \\|u\\| (V) | saturated | chatter du_rms (V) | train median RMS e | train feasible |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in board:
        md.append(f"| {r['rank']} | {r['controller']} | {r['gains']} | {r['runs']} | {r['faults']} | {_g(r['median_rms_error_deg'])} | "
                  f"{_g(r['p95_rms_error_deg'])} | {_g(r['median_max_error_deg'])} | {_g(r['p95_max_error_deg'])} | "
                  f"{_g(r['p95_max_abs_u_V'])} | {_g(r['mean_saturated_fraction'], '{:.3g}')} | {_g(r['median_du_rms_V'])} | "
                  f"{_g(r['train_median_rms_error_deg'])} | {r['train_feasible']} |")
    md += ["", "## Per reference kind (held-out)", "",
           "Faults, median RMS error and the largest max |error| of the runs that did not fault, per kind of reference.", "",
           "| controller | gains | " + " | ".join(f"{k}: faults, median RMS e, max e (deg)" for k in _kinds(rows)) + " |",
           "|---|---|" + "---|" * len(_kinds(rows))]
    for r in board:
        cells = []
        for k in _kinds(rows):
            m = ((np.asarray(rows["controller"]).astype(str) == r["controller"]) & (np.asarray(rows["gains"]).astype(str) == r["gains"])
                 & (np.asarray(rows["kind"]).astype(str) == k))
            ok = m & ~np.asarray(rows["faulted"], dtype=bool)
            rms = np.asarray(rows["rms_error_deg"], dtype=float)[ok]
            mx = np.asarray(rows["max_abs_error_deg"], dtype=float)[ok]
            cells.append(f"{int(np.sum(m & ~ok))}, {_g(float(np.median(rms)) if rms.size else None)}, "
                         f"{_g(float(np.max(mx)) if mx.size else None)}")
        md.append(f"| {r['controller']} | {r['gains']} | " + " | ".join(cells) + " |")
    md += ["", "## Generalisation (tuned gains: held-out against training median RMS error)", ""]
    for r in board:
        if r["gains"] != "tuned":
            continue
        tr, he = r["train_median_rms_error_deg"], r["median_rms_error_deg"]
        ratio = he / tr if tr and math.isfinite(tr) and math.isfinite(he) else float("nan")
        md.append(f"- {r['controller']}: held-out {_g(he)} deg, training {_g(tr)} deg: ratio {_g(ratio, '{:.3g}')}"
                  + ("" if not math.isfinite(ratio) else (" (within 2x)" if ratio <= 2 else " (**more than 2x**)")))
    md += ["", "## Tuned gains", ""]
    for c, spec in specs.items():
        done = out / "tune" / slug(c) / "arena_done.json"
        tuned = hio.read_json(done).get("tuned", {}) if done.is_file() else {}
        md += [f"### {c}", "", f"`gains/{slug(c)}_tuned.toml`; the tuning's own report: "
               f"`tune/{slug(c)}/report.md`", "", "| gain | default | tuned | bounds |", "|---|---|---|---|"]
        for t in spec.names:
            md.append(f"| {t.name}{' (factor)' if t.whole else ''} | {t.start:.6g} | {_g(tuned.get(t.name), '{:.6g}')} | "
                      f"[{t.low:.6g}, {t.high:.6g}] |")
        md.append("")
    figs: list[Any] = []
    figure_files: list[Path] = []
    if figures:
        import matplotlib

        matplotlib.use("Agg")
        from hydrolift.outputs.report_html import write_figures

        drawn = [(f"ecdf_{m}", _ecdf_figure(rows, m, label)) for m, label in ECDF_METRICS]
        md += ["## Figures", ""] + [f"![{k}](figures/{k}.png)\n" for k, _ in drawn]
        figure_files, figs = write_figures(drawn, out / "figures", formats=("png",), dpi=110, link=True)
    md += ["## Files", "", "- `arena.parquet`: every held-out run (controller x default/tuned x scenario); `leaderboard.csv`: "
           "the table above; `gains/`: the tuned gain files; `tune/<controller>/`: each tuning's own outputs (docs/tuning.md).", ""]
    text = "\n".join(md)
    from hydrolift.outputs.report_html import write_report

    return [hio.write_text(out / "report.md", text), write_report(out / "report.html", text, figs, title="Arena"), *figure_files]


def _kinds(rows) -> list[str]:
    return sorted(set(np.asarray(rows["kind"]).astype(str).tolist()))


def _describe(s) -> str:
    refs = [f"Case {c}" for c in s.cases] + ([f"{s.random_references} random reference(s) of {s.random_duration_s:g} s"]
                                             if s.random_references else [])
    dur = "full length" if s.duration_s is None else f"{s.duration_s:g} s"
    n = (len(s.cases) + s.random_references) * s.plants * s.noise_seeds
    return (f"{', '.join(refs)} (cases: {dur}) x {s.plants} plant(s) x {s.noise_seeds} noise seed(s), seed {s.seed}: "
            f"{n} scenarios per controller")
