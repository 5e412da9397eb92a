"""The one loader of the compiled extensions and its environment switch (rmpdata.extensions)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from sample_data import extension_missing

from rmpdata import extensions

CODE = (
    "import warnings; warnings.simplefilter('always');"
    "from rmpdata.features import kernels; from rmpdata.converters.womd import decode;"
    "print(kernels.IMPLEMENTATION, decode.DECODER)"
)


def _run(**env: str) -> subprocess.CompletedProcess:
    clean = {
        k: v
        for k, v in os.environ.items()
        if k not in ("RMPDATA_COMPILED", *extensions.DEPRECATED_SWITCHES.values())
    }
    return subprocess.run(
        [sys.executable, "-c", CODE], env={**clean, **env}, capture_output=True, text=True, check=True
    )


def test_one_switch_turns_every_compiled_path_off():
    done = _run(RMPDATA_COMPILED="numpy")
    assert done.stdout.split() == ["rmpdata-numpy", "rmpdata-numpy"]
    assert "DeprecationWarning" not in done.stderr


@pytest.mark.parametrize(
    ("variable", "expected"),
    [
        ("RMPDATA_KERNELS", ["rmpdata-numpy", "rmpdata-c"]),
        ("RMPDATA_WOMD_DECODER", ["rmpdata-c", "rmpdata-numpy"]),
    ],
)
def test_the_old_switches_still_work_with_a_deprecation_warning(variable, expected):
    from rmpdata.converters.womd import decode
    from rmpdata.features import kernels

    # the layouts the package expects (not copies of them, which go stale when an extension's outputs change)
    if (
        extensions.load_extension("rmpdata.features._kernels", kernels.LAYOUT_VERSION) is None
        or extensions.load_extension("rmpdata.converters.womd._fast", decode._FAST_LAYOUT) is None
    ):
        extension_missing("the compiled extensions are not built")
    done = _run(**{variable: "numpy"})
    assert done.stdout.split() == expected
    assert f"DeprecationWarning: {variable}=numpy is deprecated" in done.stderr


def test_a_missing_extension_is_none():
    assert extensions.load_extension("rmpdata.no_such_extension", 1) is None
    assert extensions.implementation(None, "rmpdata.no_such_extension") == extensions.NUMPY
