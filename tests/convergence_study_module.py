"""benchmarks/convergence_study.py as a module, loaded once for every test file that shares its
cases and limits (test_simulate.py, test_adaptive_substeps.py)."""

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load():
    """The module ``hydrolift_convergence_study`` (benchmarks/convergence_study.py), loaded once."""
    name = "hydrolift_convergence_study"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / "convergence_study.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
