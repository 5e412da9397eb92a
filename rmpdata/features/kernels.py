"""The optional compiled kernels of map segmentation and relative motion (``rmpdata.features._kernels``).

``rmpdata/features/_kernels.c`` is built by the package's install when a C compiler is present (see setup.py). It
computes exactly what the numpy paths of :mod:`rmpdata.features.segments` and :mod:`rmpdata.features.relative` compute, bit
for bit (tests/test_kernels.py checks both on the same inputs), only in one pass instead of many.

:data:`IMPLEMENTATION` is the path in use: ``rmpdata-c`` when the extension imports and matches this
module's layout, unless the environment asks for numpy (``RMPDATA_COMPILED=numpy``, see
:mod:`rmpdata.extensions`); otherwise ``rmpdata-numpy``. :data:`fast` is the extension module, or None.
"""

from __future__ import annotations

from types import ModuleType

from rmpdata.extensions import NUMPY, C, implementation, load_extension

#: The layout this module expects of the compiled extension (``LAYOUT_VERSION`` in _kernels.c).
LAYOUT_VERSION = 2
EXTENSION = "rmpdata.features._kernels"
__all__ = ["C", "IMPLEMENTATION", "LAYOUT_VERSION", "NUMPY", "built", "fast"]


def _load() -> ModuleType | None:
    return load_extension(EXTENSION, LAYOUT_VERSION)


#: The compiled extension, or None when it is not built (or stale).
built: ModuleType | None = _load()
#: The implementation in use ("rmpdata-c" or "rmpdata-numpy"); fixed per installation and environment.
IMPLEMENTATION: str = implementation(built, EXTENSION)
#: The extension module when it is in use, else None.
fast: ModuleType | None = built if IMPLEMENTATION == C else None
