"""The numba kernels are compiled before the loop: eager signatures only, and a new process loads
every kernel from numba's on-disk cache instead of compiling it."""

import importlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
# every module of kernels (the Makefile's KERNEL_MODULES warms the same list)
KERNEL_MODULES = ("wbc_qp.kernels", "state_estimator.kernels", "centroidal_nmpc.kernels",
                  "legged_density_planner.planning.kernels", "legged_density_planner.common.kernels",
                  "obstacle_mapper.kernels", "mujoco_bridge.kernels", "body_planner.kernels")


def test_the_makefile_warms_every_module_of_kernels():
    line = next(x for x in (ROOT / "Makefile").read_text().splitlines() if x.startswith("KERNEL_MODULES :="))
    assert tuple(line.split(":=")[1].split()) == KERNEL_MODULES
    found = tuple(sorted(".".join(p.relative_to(ROOT).with_suffix("").parts)
                         for pattern in ("*/kernels.py", "*/*/kernels.py") for p in ROOT.glob(pattern)
                         if p.parts[len(ROOT.parts)] not in (".venv", "build", "install")))
    assert found == tuple(sorted(KERNEL_MODULES))


def test_an_install_ships_the_cache_of_every_module_of_kernels():
    """setup.py's package data: the numba cache of each kernels module's package (the colcon
    build test, test_ros2_run.py, checks that the installed copy loads it)."""
    import ast

    tree = ast.parse((ROOT / "setup.py").read_text())
    packages = next(ast.literal_eval(node.value) for node in ast.walk(tree) if isinstance(node, ast.Assign)
                    and getattr(node.targets[0], "id", None) == "KERNEL_PACKAGES")
    assert sorted(packages) == sorted(name.rsplit(".", 1)[0] for name in KERNEL_MODULES)


@pytest.mark.parametrize("name", KERNEL_MODULES)
def test_a_kernel_has_one_signature_and_refuses_other_types(name):
    module = importlib.import_module(name)
    for k in module.KERNELS:
        assert len(k.signatures) == 1, k
    first = module.KERNELS[0]
    n_args = len(first.signatures[0])
    with pytest.raises(TypeError):       # a float32 matrix where float64 is declared: refused, not compiled
        first(*[np.zeros((3, 3), np.float32)] * n_args)
    assert len(first.signatures) == 1


@pytest.mark.parametrize("name", KERNEL_MODULES)
def test_a_second_process_loads_the_kernels_without_compiling(name):
    """This process compiled (or loaded) them on import; a new one finds every kernel in the cache."""
    importlib.import_module(name)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    code = (f"import {name} as m; from legged_density_planner.common.jit import cache_counts;"
            "print(len(m.KERNELS), *cache_counts(*m.KERNELS))")
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    n, hits, misses = (int(v) for v in out)
    assert (hits, misses) == (n, 0)
