"""The arena (issue 27): every controller tuned the same way, judged on scenarios it never saw.

``hydrolift study arena --params SET --out DIR [--budget N] [--preset quick|full] [--resume] [--seed N]``

For each controller of :data:`CONTROLLERS` (``adrac``, ``adrc``, ``ac``, ``pid``, ``pid+dzi``,
``arc``, ``ladrc``) the arena builds ONE tuning spec (:func:`arena_spec`) that differs between the
controllers only in ``controller`` and, where the gain set has the field, the start
(:data:`START_SET`: the bumpless start of ADRAC, ADRC and AC): the same method (CMA-ES), budget,
population, seed, objective and constraints, the same training scenarios (cases, random
references, plants, noise seeds of the preset) and the same held-out scenarios (other seeds for
the plants, the noise and the random references). Each controller starts from its shipped
default gains (with :data:`START_SET` where it applies) and searches its default tuning space (its
registry entry's ``tuning_space``). The tuning is :func:`hydrolift.studies.tune.tune` into
``DIR/tune/<controller>/`` (its own files: tuned gains, history, report, checkpoint; its report's
"start" is the arena's start); its held-out evaluation of the tuned gains gives the arena's
``tuned`` rows, and the shipped default set as it is, run on the same held-out scenarios (one
batched call per reference), the ``default`` rows.

Outputs (docs/arena.md, docs/outputs.md): ``arena.parquet`` (every held-out run: controller x
{default, tuned} x scenario), ``leaderboard.csv`` (per controller and gain set: faults, median
and p95 of the RMS and max error, p95 of max |u|, the saturated fraction, the chatter), the
tuned gain files ``gains/<controller>_tuned.toml`` (with the arena's spec hash), ``report.md``,
``report.html`` and ``figures/`` (the ECDFs), and ``arena_state.json`` (what has finished).

``resume=True`` continues an interrupted arena: a controller whose tuning finished (its
``DIR/tune/<c>/arena_done.json`` names the same spec hash) is not tuned again (its held-out rows
are read back from ``DIR/tune/<c>/heldout.npz``), an interrupted one continues from its
checkpoint (:func:`hydrolift.studies.tune.tune` with ``resume=True``), the others start.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from hydrolift.core.errors import ConfigError
from hydrolift.outputs import io as hio

from .arena_report import slug

__all__ = ["arena", "ArenaResult", "PRESETS", "CONTROLLERS", "ADRAC_VARIANTS", "slug", "arena_spec", "leaderboard", "ARENA_FILES",
           "LEADERBOARD_COLUMNS", "ROW_COLUMNS", "VARY", "POPSIZE",
           "START_SET", "start_set"]

CONTROLLERS = ("adrac", "adrc", "ac", "pid", "pid+dzi", "arc", "ladrc")
"""The controllers of the arena, in the order of its tables."""

ADRAC_VARIANTS = ("adrac/half_gain", "adrac/reduced", "adrac/cascade")
"""ADRAC with the observer variants of issue 26 (docs/observers.md), as arena entries ``adrac/<observer>``:
the spec's ``[tune] set = { observer = ... }`` (a static choice, not a tuned gain). Not in the default
list (each variant is one more compiled loop and ADRAC's tuning time again): ``controllers=`` adds them."""

POPSIZE = 8
"""CMA-ES's population for every controller (the same for all: a budget is whole generations of it)."""

VARY = {"plant.m": {"dist": "uniform", "rel": 0.2}, "plant.B": {"dist": "uniform", "rel": 0.2},
        "plant.beta_e": {"dist": "uniform", "rel": 0.2}, "plant.Ct": {"dist": "uniform", "rel": 0.5}}
"""The plants of training and held-out sets: m, B, beta_e +-20 %, Ct +-50 % (examples/tune_adrac.toml's)."""

OBJECTIVE = {"error": "ise", "u_limit_V": 10.0, "weights": {"error": 1.0, "u_over": 1.0, "du_rms": 0.0}, "u_max_p95_V": 10.0}
"""The objective of every tuning: ISE, a penalty on |u| above 10 V, and the constraint p95 max |u| <= 10 V
(the servo amplifier's range); a candidate with a faulted training run is infeasible (tune.evaluation)."""

PRESETS: dict[str, dict[str, Any]] = {
    # 8 training scenarios of 10 s, 16 held-out scenarios of 20 s per controller; 20 generations of 8
    "quick": {"budget": 160,
              "train": {"cases": [1, 2], "duration_s": 10.0, "random_references": 2, "reference_duration_s": 10.0,
                        "plants": 2, "noise_seeds": 1},
              "heldout": {"cases": [1, 2], "duration_s": 20.0, "random_references": 2, "reference_duration_s": 20.0,
                          "plants": 2, "noise_seeds": 2}},
    # 36 training scenarios of 30 s, 64 held-out scenarios (Cases 1 and 2 at full length, 6 random
    # references of 40 s; 4 plants x 2 noise seeds each); 50 generations of 8
    "full": {"budget": 400,
             "train": {"cases": [1, 2], "duration_s": 30.0, "random_references": 4, "reference_duration_s": 30.0,
                       "plants": 3, "noise_seeds": 2},
             "heldout": {"cases": [1, 2], "random_references": 6, "reference_duration_s": 40.0, "plants": 4, "noise_seeds": 2}},
}
"""The presets: the training and held-out scenario sets and the default budget (docs/arena.md)."""

START_SET = {"bumpless": 1.0}
"""What the arena sets in each controller's start gain set where the gain set has the field (a
static choice, not a tuned gain; ``[tune] set``): the bumpless start (D31) of ADRAC, ADRC and AC.
Their observers otherwise start with zero disturbance estimates (D17), and on a plant heavier than
the controller's model the first samples then command a peak: 11.9 V at t = 1.5 ms on the first
full arena's held-out plant with m +19 % (docs/arena.md, "The start"). The default-gain row of
the leaderboard keeps the shipped set as it is (without this), so it still shows the paper's gains."""

HELDOUT_SEED_OFFSET = 1000
"""The held-out set's seed is the arena's + this: other plants, noise and random references."""

ARENA_FILES = ("arena.parquet", "leaderboard.csv", "report.md", "report.html", "figures", "gains", "tune", "arena_state.json")

ROW_COLUMNS = ("controller", "gains", "reference", "kind", "case", "plant", "noise", "rms_error_deg", "max_abs_error_deg",
               "max_abs_u_V", "saturated_fraction", "du_rms", "faulted", "fault_time", "fault", "cost")
"""The columns of arena.parquet (one row per held-out run)."""

LEADERBOARD_COLUMNS = ("rank", "controller", "gains", "runs", "faults", "median_rms_error_deg", "p95_rms_error_deg",
                       "median_max_error_deg", "p95_max_error_deg", "p95_max_abs_u_V", "mean_saturated_fraction",
                       "median_du_rms_V", "train_median_rms_error_deg", "train_feasible")
"""The columns of leaderboard.csv (docs/outputs.md; no wall times: the same seed gives the same file)."""

DONE_FILE = "arena_done.json"
HELDOUT_FILE = "heldout.npz"


@dataclass
class ArenaResult:
    """What :func:`arena` produced: the rows, the leaderboard and the timings."""

    out_dir: Path
    rows: dict[str, np.ndarray]
    board: list[dict[str, Any]]
    timings_s: dict[str, float]
    spec_hashes: dict[str, str]
    files: list[Path] = field(default_factory=list)

    @property
    def faults(self) -> list[tuple[str, str, str, float | None]]:
        """The tuned gains' held-out runs that faulted, ``(scenario, controller, fault flag, time)``
        (the default gains' faults are a result of the leaderboard, not an error of the arena)."""
        r = self.rows
        out = []
        for i in np.flatnonzero(np.asarray(r["faulted"], dtype=bool) & (np.asarray(r["gains"]) == "tuned")):
            ft = float(r["fault_time"][i])
            out.append((f"{r['reference'][i]}/plant{r['plant'][i]}/noise{r['noise'][i]}", str(r["controller"][i]),
                        str(r["fault"][i]) or "faulted", ft if math.isfinite(ft) else None))
        return out

    @property
    def report_path(self) -> Path:
        return self.out_dir / "report.md"


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        from hydrolift.core.errors import closest_name

        hint = closest_name(str(value), tuple(choices))
        raise ConfigError(name, value, f"one of {', '.join(choices)}" + (f": did you mean '{hint}'?" if hint else ""),
                          "command line")


def _scaled(section: Mapping[str, Any], scale: float) -> dict[str, Any]:
    out = dict(section)
    for key in ("duration_s", "reference_duration_s"):
        if key in out:
            out[key] = max(0.01, float(out[key]) * scale)
    if "duration_s" not in out and scale != 1.0:  # full-length cases: scale the longest (Case 2, 80 s)
        out["duration_s"] = max(0.01, 80.0 * scale)
    return out


def arena_spec(controller: str, *, params: str = "realistic", preset: str = "quick", budget: int | None = None, seed: int = 0,
               duration_scale: float = 1.0, start: bool = True) -> dict[str, Any]:
    """The tuning spec (a parsed-TOML dict for :func:`hydrolift.studies.tune.parse_spec`) of one
    controller in the arena: everything but ``controller`` and the start (:func:`start_set`) is the
    same for every controller.

    Parameters
    ----------
    controller : str
        the controller (a registered name or NAME+dzi), or ``NAME/<observer>``: NAME with its gain
        set's ``observer`` set to that variant (:data:`ADRAC_VARIANTS`).
    params : str
        the plant set (shipped name or TOML file).
    preset : str
        a key of :data:`PRESETS`.
    budget : int, optional
        evaluations per controller (default: the preset's).
    seed : int
        the arena's seed (tuning and training sets; the held-out set's is seed + 1000).
    duration_scale : float
        scales every run's length (for tests), in (0, 1].
    start : bool
        True (default): the start gain set has :data:`START_SET` where it has the fields; False:
        the shipped default set as it is (the leaderboard's default-gain row).
    """
    p = PRESETS[preset]
    vary = {"vary": VARY}
    name, _, variant = controller.partition("/")
    changes = start_set(name) if start else {}
    if variant:
        changes["observer"] = variant
    return {
        "tune": {"controller": name, "method": "cmaes", "budget": int(p["budget"] if budget is None else budget),
                 "popsize": POPSIZE, "seed": int(seed), "plant_set": str(params), **({"set": changes} if changes else {})},
        "objective": json.loads(json.dumps(OBJECTIVE)),
        "train": {**_scaled(p["train"], duration_scale), **vary, "seed": int(seed)},
        "heldout": {**_scaled(p["heldout"], duration_scale), **vary, "seed": int(seed) + HELDOUT_SEED_OFFSET},
    }


def start_set(controller: str) -> dict[str, Any]:
    """The fields of :data:`START_SET` that ``controller``'s gain set has (its ``[tune] set`` in the arena)."""
    import dataclasses

    from hydrolift.controllers import registry

    gains_type = registry.get(controller).gains_type
    # a plug-in's gains type need not be a dataclass (the registry asks only for from_mapping): nothing to set
    fields = {f.name for f in dataclasses.fields(gains_type)} if dataclasses.is_dataclass(gains_type) else set()
    return {k: v for k, v in START_SET.items() if k in fields}


def _quantile(v, q):
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q)) if v.size else float("nan")


def leaderboard(rows: Mapping[str, np.ndarray], train_median: Mapping[str, float] | None = None,
                train_feasible: Mapping[str, bool] | None = None) -> list[dict[str, Any]]:
    """The leaderboard from arena.parquet's rows: one entry per controller and gain set, ranked by
    the number of faulted runs, then the median RMS error (statistics over the runs that did not
    fault; a faulted run's metrics cover only the samples before its fault).

    Parameters
    ----------
    rows : mapping of arrays
        the columns :data:`ROW_COLUMNS`.
    train_median : mapping, optional
        controller -> the tuned gains' median RMS error on the training scenarios.
    train_feasible : mapping, optional
        controller -> whether the tuned gains were feasible in training.
    """
    ctrl, gains = np.asarray(rows["controller"]).astype(str), np.asarray(rows["gains"]).astype(str)
    board = []
    for c in dict.fromkeys(ctrl.tolist()):
        for g in ("tuned", "default"):
            m = (ctrl == c) & (gains == g)
            if not np.any(m):
                continue
            faulted = np.asarray(rows["faulted"], dtype=bool)[m]
            ok = ~faulted

            def col(k, m=m, ok=ok):
                return np.asarray(rows[k], dtype=float)[m][ok]

            tuned = g == "tuned"
            board.append({
                "controller": c, "gains": g, "runs": int(m.sum()), "faults": int(faulted.sum()),
                "median_rms_error_deg": _quantile(col("rms_error_deg"), 50), "p95_rms_error_deg": _quantile(col("rms_error_deg"), 95),
                "median_max_error_deg": _quantile(col("max_abs_error_deg"), 50),
                "p95_max_error_deg": _quantile(col("max_abs_error_deg"), 95),
                "p95_max_abs_u_V": _quantile(col("max_abs_u_V"), 95),
                "mean_saturated_fraction": float(np.nanmean(col("saturated_fraction"))) if np.any(np.isfinite(col("saturated_fraction"))) else float("nan"),
                "median_du_rms_V": _quantile(col("du_rms"), 50),
                "train_median_rms_error_deg": float((train_median or {}).get(c, float("nan"))) if tuned else float("nan"),
                "train_feasible": (train_feasible or {}).get(c, "") if tuned else "",
            })
    board.sort(key=lambda r: (r["faults"], r["median_rms_error_deg"] if math.isfinite(r["median_rms_error_deg"]) else math.inf))
    for i, r in enumerate(board):
        r["rank"] = i + 1
    return board


def _write_leaderboard(path: Path, board) -> Path:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=LEADERBOARD_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in board:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    return hio.write_text(path, buf.getvalue())


def _write_parquet(path: Path, rows: Mapping[str, np.ndarray]) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({k: (np.asarray(rows[k]).astype(str) if k in ("controller", "gains", "reference", "kind", "fault")
                          else np.asarray(rows[k])) for k in ROW_COLUMNS})
    with hio.atomic_writer(path, "wb") as f:
        pq.write_table(table, f)
    return path


def _heldout_rows(controller: str, heldout: Mapping[str, Any]) -> dict[str, np.ndarray]:
    out: dict[str, list] = {k: [] for k in ROW_COLUMNS}
    for g, key in (("default", "start"), ("tuned", "tuned")):
        runs = heldout[key]
        n = np.asarray(runs["cost"]).size
        out["controller"].append(np.array([controller] * n))
        out["gains"].append(np.array([g] * n))
        for k in ROW_COLUMNS[2:]:
            out[k].append(np.asarray(runs[k]))
    return {k: np.concatenate(v) for k, v in out.items()}


def arena(out_dir: str | os.PathLike, *, force: bool = False, progress: Callable[[str], None] | None = None,
          params: str = "realistic", budget: int | None = None, preset: str = "quick", resume: bool = False, seed: int = 0,
          controllers=CONTROLLERS, duration_scale: float = 1.0, figures: bool = True) -> ArenaResult:
    """Run the arena (module docstring) into ``out_dir``.

    Parameters
    ----------
    out_dir : path
        the output folder.
    force : bool
        overwrite an earlier arena there.
    progress : callable, optional
        ``f(message)``.
    params : str
        the plant set (default ``realistic``).
    budget : int, optional
        cost evaluations per controller (default: the preset's); at least one generation (:data:`POPSIZE`).
    preset : str
        ``quick`` or ``full`` (:data:`PRESETS`).
    resume : bool
        continue an interrupted arena in ``out_dir``.
    seed : int
        the arena's seed.
    controllers : sequence of str
        the controllers (default :data:`CONTROLLERS`).
    duration_scale : float
        scales every run's length, in (0, 1] (for tests).
    figures : bool
        draw the figures.
    """
    from hydrolift.studies import tune as tn

    say = progress or (lambda _: None)
    _check_choice("--preset", preset, tuple(PRESETS))
    if budget is not None and (isinstance(budget, bool) or not isinstance(budget, int) or budget < POPSIZE):
        raise ConfigError("--budget", budget, f"a whole number of evaluations >= {POPSIZE} (one CMA-ES generation of the "
                                              "arena's population)", "command line")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError("--seed", seed, "a whole number >= 0", "command line")
    if isinstance(duration_scale, bool) or not isinstance(duration_scale, (int, float)) or not 0.0 < duration_scale <= 1.0:
        raise ConfigError("duration_scale", duration_scale, "a number in (0, 1]")
    if force and resume:
        raise ConfigError("--resume", True, "either --force (a new arena) or --resume (continue one), not both", "command line")
    # every spec first: a bad plant set, a controller without a tuning space: refused before anything runs
    specs = {}
    for c in controllers:
        try:
            data = arena_spec(c, params=params, preset=preset, budget=budget, seed=seed, duration_scale=duration_scale)
            specs[c] = tn.parse_spec(data, source=None)
        except ConfigError as err:
            field_name = "--params" if err.field.startswith("tune.plant_set") else err.field
            raise ConfigError(field_name, err.value, f"{err.valid} (controller {c!r} in the arena)", err.source or "command line") from None
    # the shipped default sets as they are, where the arena's start differs (START_SET): the default rows
    starts = {c: start_set(c.partition("/")[0]) for c in controllers}
    specs_as_shipped = {c: (tn.parse_spec(arena_spec(c, params=params, preset=preset, budget=budget, seed=seed,
                                                     duration_scale=duration_scale, start=False)).start
                            if starts[c] else None) for c in controllers}
    out = Path(out_dir)
    if resume:
        if not (out / "arena_state.json").is_file():
            raise ConfigError("--resume", str(out), "a folder with an interrupted arena (no arena_state.json in it)", "command line")
        state = hio.read_json(out / "arena_state.json")
        hashes = {c: s.hash for c, s in specs.items()}
        changed = [c for c in specs if state.get("hashes", {}).get(c) not in (None, hashes[c])]
        if changed or state.get("controllers") != list(controllers):
            raise ConfigError("--resume", str(out), "the same arena (controllers, --params, --preset, --budget, --seed) as the "
                              f"interrupted one: changed for {', '.join(changed) or 'the list of controllers'}", "command line")
    else:
        hio.check_output_folder(out, ARENA_FILES, force)
    hio.write_json(out / "arena_state.json", {"controllers": list(controllers), "hashes": {c: s.hash for c, s in specs.items()},
                                              "params": params, "preset": preset, "budget": budget, "seed": seed,
                                              "duration_scale": duration_scale})
    t_all = time.perf_counter()
    parts, train_median, train_feasible, timings = [], {}, {}, {}
    for i, c in enumerate(controllers):
        spec = specs[c]
        folder = out / "tune" / slug(c)
        done = folder / DONE_FILE
        if resume and done.is_file() and hio.read_json(done).get("hash") == spec.hash:
            info = hio.read_json(done)
            say(f"arena {i + 1}/{len(controllers)}: {c}: tuned already ({info['evaluations']} evaluations), not run again")
            with np.load(folder / HELDOUT_FILE, allow_pickle=False) as z:
                part = {k: z[k] for k in z.files}
        else:
            again = resume and (folder / tn.STATE_FILE).is_file()
            say(f"arena {i + 1}/{len(controllers)}: tuning {c} ({spec.budget} evaluations, population {POPSIZE}"
                + (", resumed" if again else "") + ")")
            t0 = time.perf_counter()
            result = tn.tune(spec, folder, force=not again, resume=again, progress=say, figures=figures)
            if result.interrupted:
                raise KeyboardInterrupt
            assert result.heldout is not None
            heldout = dict(result.heldout)
            if specs_as_shipped[c] is not None:  # the default row: the shipped set as it is, not the arena's start
                say(f"arena {i + 1}/{len(controllers)}: {c}: held-out runs of the default gains as shipped (without {START_SET})")
                heldout["start"] = _as_shipped_runs(spec, specs_as_shipped[c])
            part = _heldout_rows(c, heldout)
            info = {"hash": spec.hash, "evaluations": result.evaluations, "elapsed_s": result.elapsed_s,
                    "wall_s": time.perf_counter() - t0, "feasible": result.feasible,
                    "train_median_rms_error_deg": float(np.median(result.train["tuned"]["rms_error_deg"])),
                    "tuned": result.tuned}
            with hio.atomic_writer(folder / HELDOUT_FILE, "wb") as f:
                np.savez(f, **part)  # type: ignore[arg-type]
            hio.write_json(done, info)
        parts.append(part)
        train_median[c] = info["train_median_rms_error_deg"]
        train_feasible[c] = bool(info["feasible"])
        timings[c] = float(info["wall_s"])
        _write_gains(out, c, spec, folder)
    rows = {k: np.concatenate([p[k] for p in parts]) for k in ROW_COLUMNS}
    board = leaderboard(rows, train_median, train_feasible)
    timings["total"] = time.perf_counter() - t_all
    files = [_write_parquet(out / "arena.parquet", rows), _write_leaderboard(out / "leaderboard.csv", board)]
    from .arena_report import write_arena_report

    files += write_arena_report(out, rows, board, specs, timings, params=params, preset=preset, seed=seed, figures=figures,
                                starts=starts)
    return ArenaResult(out, rows, board, timings, {c: s.hash for c, s in specs.items()}, files)


def _as_shipped_runs(spec, gains) -> dict[str, np.ndarray]:
    """The held-out runs of ``gains`` (the shipped default set) on ``spec``'s held-out scenarios."""
    from hydrolift.studies import tune as tn

    _, held = tn.load_scenarios(spec)
    assert held is not None
    # two copies: the batch shape of the tuning's own held-out call (start, tuned), so its compiled loop is reused
    ev = tn.evaluate([gains, gains], held, spec)
    if ev.infeasible[0] is not None:  # evaluate would have run the spec's start in its place: not the shipped set
        raise ConfigError("gains", "(the shipped default set)", f"a gain set the loop can run ({ev.infeasible[0]})")
    return {k: np.asarray(v[0]) for k, v in ev.runs.items()}


def _write_gains(out: Path, controller: str, spec, folder: Path) -> Path:
    """gains/<controller>_tuned.toml: the tuned gain file with the arena's spec hash in its header."""
    text = (folder / "tuned_gains.toml").read_text(encoding="utf-8")
    header = (f"# The arena's tuned gains of {controller!r} (hydrolift study arena; spec hash {spec.hash}; "
              f"plant set {spec.plant_set_arg!r}, budget {spec.budget}, seed {spec.seed})\n")
    return hio.write_text(out / "gains" / f"{slug(controller)}_tuned.toml", header + text)
