"""The full arena's tuned gain sets, shipped as ``<controller>_arena`` (issue 27; docs/arena.md): one
per controller and per ADRAC observer variant (``adrac_<observer>_arena``), each naming the arena's spec hash, each usable by ``simulate``, ``montecarlo`` and
``export c``.

The numbers these gains give on the held-out set are the arena's (docs/arena.md); here a short
Case 2 run on the ``realistic`` plant set (its stages: saturating valve, spool, encoder, noise)
checks that each set, loaded by name, finishes within the +-10 V constraint it was tuned under,
which the paper's ADRAC gains do not (a negative control, on the same run).
"""

from __future__ import annotations

import json
import re

import pytest

import hydrolift as hl
from hydrolift.app import cli
from hydrolift.controllers import registry
from hydrolift.core.tomlfile import set_source, shipped_sets
from hydrolift.deploy.export_c import controller_code
from hydrolift.studies import montecarlo as mc
from hydrolift.studies.arena import ADRAC_VARIANTS, CONTROLLERS, slug
from hydrolift.studies.montecarlo.spec import as_record

ENTRIES = {f"{slug(c)}_arena": c for c in CONTROLLERS + ADRAC_VARIANTS}  # set name -> arena entry (adrac/<observer> too)
ARENA = {name: c.partition("/")[0] for name, c in ENTRIES.items()}  # set name -> the controller that loads it
U_MAX_V = 10.0  # the arena's constraint: p95 over runs of max |u| <= 10 V (studies.arena.OBJECTIVE)


def test_one_shipped_arena_set_per_arena_controller_with_the_spec_hash():
    assert sorted(n for n in shipped_sets() if "arena" in n) == sorted(ARENA)
    for name, controller in ARENA.items():
        path, _ = set_source(name)
        text = path.read_text(encoding="utf-8")
        assert re.search(r"spec hash [0-9a-f]{16}", text), name
        assert f"of {ENTRIES[name]!r}" in text and "plant set 'realistic'" in text and f'name = "{name}"' in text, name
        entry = registry.get(controller)
        gains = entry.load_gains(name)
        assert as_record(gains) != as_record(entry.load_gains()), name  # tuned, not the default set
        if "/" in ENTRIES[name]:  # an observer variant: the set carries its observer
            assert gains.observer == ENTRIES[name].split("/")[1], name


@pytest.mark.slow
def test_each_arena_set_runs_case2_on_the_realistic_stages_by_name(tmp_path):
    """``hydrolift simulate --gains NAME --params realistic``, 20 s of Case 2, for every set: it
    finishes (status ok) with max |u| <= U_MAX_V; the paper's ADRAC gains on the same run do not
    (a negative control: the sets are what makes the difference)."""
    def run(controller, gains):
        out = tmp_path / gains
        assert cli.run(["simulate", "--case", "2", "--controller", controller, "--params", "realistic", "--gains", gains,
                        "--duration", "20", "--out", str(out)]) in (0, 3)
        return json.loads(next(out.rglob("metrics.json")).read_text())

    for name, c in ARENA.items():
        m = run(c, name)
        assert m["status"] == "ok" and m["max_abs_u_V"] <= U_MAX_V, (name, m["status"], m["max_abs_u_V"])
    paper = run("adrac", "adrac_paper")
    assert paper["status"] != "ok" or paper["max_abs_u_V"] > U_MAX_V


def test_arena_sets_export_to_c_and_load_in_a_montecarlo_spec(tmp_path):
    ps = hl.load_plant_set("realistic")
    for name, c in ARENA.items():
        entry = registry.get(c, valve=ps.valve)
        code = controller_code(entry, entry.load_gains(name), ps.plant, 5e-4)
        assert f"{code.prefix}_step" in code.source, name
    spec = tmp_path / "mc.toml"
    spec.write_text('[montecarlo]\nruns = 2\ncase = 2\nduration_s = 1.0\nparams = "realistic"\ncontrollers = ["pid"]\n'
                    'gains = "pid_arena"\n[vary]\n"plant.m" = { dist = "uniform", rel = 0.1 }\n')
    study = mc.load_study(spec)
    assert study.job["gains"]["pid"] == as_record(registry.get("pid").load_gains("pid_arena"))
