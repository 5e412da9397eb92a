"""The optional compiled kernels of map segmentation and relative motion (``rmpdata.features._kernels``).

``rmpdata/features/_kernels.c`` is built by the package's install when a C compiler is present (see setup.py). It
computes exactly what the numpy paths of :mod:`rmpdata.features.segments` and :mod:`rmpdata.features.relative` compute, bit
for bit (tests/test_kernels.py checks both on the same inputs), only in one pass instead of many.

:data:`IMPLEMENTATION` is the path in use: ``rmpdata-c`` when the extension imports and matches this
module's layout, unless the environment variable ``RMPDATA_KERNELS=numpy`` asks for numpy; otherwise
``rmpdata-numpy``. :data:`fast` is the extension module, or None.
"""

from __future__ import annotations

import logging
import os
from types import ModuleType

log = logging.getLogger(__name__)

#: The layout this module expects of the compiled extension (``LAYOUT_VERSION`` in _kernels.c).
LAYOUT_VERSION = 2
C, NUMPY = "rmpdata-c", "rmpdata-numpy"


def _load() -> ModuleType | None:
    try:
        from rmpdata.features import _kernels
    except ImportError:  # not built here: the numpy paths give the same results
        return None
    found = getattr(_kernels, "LAYOUT_VERSION", None)
    if found != LAYOUT_VERSION:  # a build from another version of this file: its buffers would not match
        log.warning(
            "rmpdata.features._kernels is a stale build (layout %s, expected %s): using numpy",
            found,
            LAYOUT_VERSION,
        )
        return None
    return _kernels


#: The compiled extension, or None when it is not built (or stale).
built: ModuleType | None = _load()
#: The implementation in use ("rmpdata-c" or "rmpdata-numpy"); fixed per installation and environment.
IMPLEMENTATION: str = (
    C
    if built is not None and os.environ.get("RMPDATA_KERNELS", "").strip().lower() not in ("numpy", NUMPY)
    else NUMPY
)
#: The extension module when it is in use, else None.
fast: ModuleType | None = built if IMPLEMENTATION == C else None
