"""The numerics never import the display stack: plotting and the demos sit on top of them."""

import subprocess
import sys

import pytest

NUMERICS = [
    "ekf_ref",
    "ekf_ref._validate",
    "ekf_ref.angles",
    "ekf_ref.consistency",
    "ekf_ref.filters",
    "ekf_ref.jacobian",
    "ekf_ref.localizer",
    "ekf_ref.models",
    "ekf_ref.scenario",
]
DISPLAY = ("matplotlib", "ipywidgets", "IPython", "PIL")

PROBE = """
import importlib, sys
importlib.import_module(sys.argv[1])
print(" ".join(sorted({name.split(".")[0] for name in sys.modules} & set(sys.argv[2:]))))
"""


def _display_modules_after_importing(module):
    out = subprocess.run(
        [sys.executable, "-c", PROBE, module, *DISPLAY], capture_output=True, text=True, check=True
    )
    return out.stdout.split()


@pytest.mark.parametrize("module", NUMERICS)
def test_numerics_module_imports_no_display_library(module):
    assert _display_modules_after_importing(module) == []


def test_the_probe_sees_a_display_import():
    # the demos do import them: the probe above would notice a numerics module that did
    assert set(_display_modules_after_importing("ekf_display.demos")) == set(DISPLAY)
