"""The one loader of rmpdata's optional compiled extensions, and the one environment switch over them.

Two small C extensions are built by the install when a C compiler is present (see setup.py): the WOMD
decoder's fast path (``rmpdata.converters.womd._fast``) and the segmentation / relative-motion kernels
(``rmpdata.features._kernels``). Each computes exactly what its numpy path computes, bit for bit, so
choosing one is a matter of speed only. An extension is used when it imports, its ``LAYOUT_VERSION``
matches what its Python side expects (a stale build from another version is refused with a warning), and
the environment does not ask for numpy:

- ``RMPDATA_COMPILED=numpy`` (or ``0``, ``off``, ``no``) turns every compiled path off;
- the older per-extension switches ``RMPDATA_KERNELS=numpy`` and ``RMPDATA_WOMD_DECODER=numpy`` still work
  for their extension, with a :class:`DeprecationWarning`.
"""

from __future__ import annotations

import importlib
import logging
import os
import warnings
from types import ModuleType

log = logging.getLogger(__name__)

#: The environment variable that turns the compiled paths off.
ENV_SWITCH = "RMPDATA_COMPILED"
#: Names of the two implementations, as stage configs record them.
C, NUMPY = "rmpdata-c", "rmpdata-numpy"
_OFF = ("numpy", NUMPY, "0", "off", "no", "false")
#: Deprecated per-extension switches (extension module -> variable).
DEPRECATED_SWITCHES: dict[str, str] = {
    "rmpdata.features._kernels": "RMPDATA_KERNELS",
    "rmpdata.converters.womd._fast": "RMPDATA_WOMD_DECODER",
}


def load_extension(name: str, layout_version: int) -> ModuleType | None:
    """The compiled module ``name`` when it is built and matches ``layout_version``, else None.

    None means "use the numpy path": not built here, or a stale build (its buffers would not match).
    The environment switch is not consulted here (see :func:`compiled_wanted`).
    """
    try:
        module = importlib.import_module(name)
    except ImportError:  # not built here: the numpy path gives the same results
        return None
    found = getattr(module, "LAYOUT_VERSION", None)
    if found != layout_version:
        log.warning("%s is a stale build (layout %s, expected %s): using numpy", name, found, layout_version)
        return None
    return module


def compiled_wanted(name: str) -> bool:
    """Whether the environment allows the compiled path of extension ``name`` (see the module docstring)."""
    if os.environ.get(ENV_SWITCH, "").strip().lower() in _OFF:
        return False
    old = DEPRECATED_SWITCHES.get(name)
    if old is not None and os.environ.get(old, "").strip().lower() in _OFF:
        warnings.warn(
            f"{old}=numpy is deprecated: set {ENV_SWITCH}=numpy (it covers every compiled extension)",
            DeprecationWarning,
            stacklevel=2,
        )
        return False
    return True


def implementation(module: ModuleType | None, name: str) -> str:
    """``rmpdata-c`` when the loaded ``module`` of extension ``name`` is to be used, else ``rmpdata-numpy``."""
    return C if module is not None and compiled_wanted(name) else NUMPY
