"""The arena (hydrolift.studies.arena, issue 27): bad input through the command line (one line,
exit 2, before anything runs), one spec for every controller but its name and start, and on the
smallest form of the quick preset: the same seed gives the same leaderboard, the default rows are
the shipped sets as they are, and a killed arena resumes without re-running the finished tunings."""

from __future__ import annotations

import numpy as np
import pytest

import hydrolift as hl
from hydrolift.app.cli import run as cli_run
from hydrolift.core.errors import ConfigError
from hydrolift.studies import arena as ar
from hydrolift.studies import tune as tune_pkg


@pytest.mark.parametrize("args,text", [
    (["--preset", "huge"], "--preset"),
    (["--budget", "3"], "--budget"),
    (["--budget", "0"], "one CMA-ES generation"),
    (["--params", "no_such_set"], "--params"),
    (["--resume"], "no arena_state.json"),
    (["--seed", "-1"], "--seed"),
])
def test_bad_arena_options_are_one_line_exit_2(tmp_path, capsys, args, text):
    out = tmp_path / "out"
    assert cli_run(["study", "arena", "--out", str(out), *args]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and text in lines[0]
    assert not (out / "arena_state.json").exists()  # refused before anything ran


def test_the_arena_options_are_refused_by_other_studies(tmp_path, capsys):
    assert cli_run(["study", "paper", "--out", str(tmp_path / "p"), "--budget", "16"]) == 2
    line = capsys.readouterr().err.strip()
    assert "--budget" in line and "'paper' does not" in line and len(line.splitlines()) == 1


def test_one_spec_for_every_controller_but_its_name_and_start():
    specs = {c: ar.arena_spec(c, preset="full") for c in ar.CONTROLLERS}
    base = specs["adrac"]
    for c, s in specs.items():
        assert s["tune"]["controller"] == c
        # the start differs only where the gain set has the field: the bumpless start of the ADRAC family (D31)
        assert s["tune"].get("set", {}) == ({"bumpless": 1.0} if c in ("adrac", "adrc", "ac") else {})
        assert {**s, "tune": {**s["tune"], "controller": "adrac", "set": {"bumpless": 1.0}}} == base
        plain = ar.arena_spec(c, preset="full", start=False)
        shipped = tune_pkg.parse_spec(plain).start
        assert "set" not in plain["tune"] and shipped.replace(**ar.start_set(c)) == tune_pkg.parse_spec(s).start
        assert getattr(shipped, "bumpless", 0.0) == 0.0  # the shipped sets keep the paper's start
    held, train = base["heldout"], base["train"]
    n_held = (len(held["cases"]) + held["random_references"]) * held["plants"] * held["noise_seeds"]
    assert n_held >= 64  # the held-out set per controller
    assert held["seed"] != train["seed"]
    tune_pkg.parse_spec(specs["ladrc"])  # valid as it is
    # ADRAC's observer variants: the same spec with the start's observer set (not tuned)
    for v in ar.ADRAC_VARIANTS:
        s = tune_pkg.parse_spec(ar.arena_spec(v, preset="full"))
        assert s.controller == "adrac" and s.start.observer == v.split("/")[1] and ar.slug(v) == v.replace("/", "_")
        assert s.start.bumpless == 1.0
        assert [t.name for t in s.names] == [t.name for t in tune_pkg.parse_spec(base).names]


@pytest.mark.slow
def test_same_seed_same_leaderboard_and_resume_skips_finished_tunings(tmp_path, monkeypatch):
    """The quick preset's smallest form (two controllers, one generation, runs of 1 % of their length)."""
    # ADRC and AC share one compiled loop (the ADRAC family stacks): two compilations in all
    kw = dict(controllers=("adrc", "ac"), budget=ar.POPSIZE, duration_scale=0.01, figures=False)
    a = ar.arena(tmp_path / "a", **kw)
    assert len(a.rows["controller"]) == 2 * 2 * 16 and set(a.rows) == set(ar.ROW_COLUMNS)
    assert len(a.board) == 4 and {r["gains"] for r in a.board} == {"default", "tuned"}
    # the default rows are the shipped set as it is, not the arena's bumpless start (START_SET, D31):
    # checked against both, run here on the held-out scenarios (at 1 % of the length the start dominates)
    for c in ("adrc", "ac"):
        spec = tune_pkg.parse_spec(ar.arena_spec(c, budget=ar.POPSIZE, duration_scale=0.01))
        shipped = tune_pkg.parse_spec(ar.arena_spec(c, budget=ar.POPSIZE, duration_scale=0.01, start=False)).start
        assert spec.start.bumpless == 1.0 and shipped.bumpless == 0.0
        runs = tune_pkg.evaluate([shipped, spec.start], tune_pkg.load_scenarios(spec)[1], spec).runs
        default = (a.rows["controller"] == c) & (a.rows["gains"] == "default")
        for k in ("rms_error_deg", "max_abs_error_deg", "max_abs_u_V", "faulted"):
            np.testing.assert_array_equal(a.rows[k][default], runs[k][0], err_msg=f"{c} {k}")
        assert not np.array_equal(runs["max_abs_u_V"][0], runs["max_abs_u_V"][1]), c
        assert "bumpless = 1" in (tmp_path / "a" / "gains" / f"{c}_tuned.toml").read_text()
    real = tune_pkg.tune
    calls: list[str] = []

    def killed_at_the_second(spec, *args, **kwargs):
        calls.append(spec.controller)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(spec, *args, **kwargs)

    monkeypatch.setattr(tune_pkg, "tune", killed_at_the_second)
    with pytest.raises(KeyboardInterrupt):
        ar.arena(tmp_path / "b", **kw)
    assert (tmp_path / "b" / "tune" / "adrc" / "arena_done.json").is_file()
    assert not (tmp_path / "b" / "tune" / "ac" / "arena_done.json").exists()
    with pytest.raises(ConfigError, match="without earlier results"):
        ar.arena(tmp_path / "b", **kw)
    with pytest.raises(ConfigError, match="changed for adrc, ac"):
        ar.arena(tmp_path / "b", resume=True, **{**kw, "budget": 2 * ar.POPSIZE})
    calls.clear()
    monkeypatch.setattr(tune_pkg, "tune", lambda spec, *a, **k: (calls.append(spec.controller), real(spec, *a, **k))[1])
    b = ar.arena(tmp_path / "b", resume=True, **kw)
    assert calls == ["ac"]  # the finished tuning of adrc was not run again
    assert (tmp_path / "a" / "leaderboard.csv").read_bytes() == (tmp_path / "b" / "leaderboard.csv").read_bytes()
    for k in ("rms_error_deg", "max_abs_u_V", "faulted"):
        np.testing.assert_array_equal(a.rows[k], b.rows[k])
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "b" / "arena.parquet")
    assert table.column_names == list(ar.ROW_COLUMNS) and table.num_rows == 64
    gains = hl.load_gains(tmp_path / "b" / "gains" / "ac_tuned.toml", controller="ac")
    assert gains.k1 > 0 and b.spec_hashes["ac"] in (tmp_path / "b" / "gains" / "ac_tuned.toml").read_text()
    assert "## Leaderboard" in (tmp_path / "b" / "report.md").read_text()
