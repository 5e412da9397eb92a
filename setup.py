"""Build hook for the optional compiled parts of rmpdata; all metadata lives in pyproject.toml.

Two small C extensions, both optional: if they cannot be compiled (no C compiler, an unusual platform)
the install still succeeds and the numpy paths, which give the same results bit for bit, are used:

- ``rmpdata.converters.womd._fast``: the fast path of the WOMD decoder;
- ``rmpdata.features._kernels``: the fast path of map segmentation (``rmpdata.features.segments``).
"""

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext


class BuildExt(build_ext):
    """Compile without floating-point contraction (a*b + c fused into one FMA rounds differently from
    numpy's separate multiply and add; MSVC does not contract unless asked)."""

    def build_extensions(self) -> None:
        if self.compiler.compiler_type == "unix":
            for extension in self.extensions:
                extension.extra_compile_args.append("-ffp-contract=off")
        super().build_extensions()


setup(
    cmdclass={"build_ext": BuildExt},
    ext_modules=[
        Extension(
            "rmpdata.converters.womd._fast", sources=["rmpdata/converters/womd/_fast.c"], optional=True
        ),
        Extension("rmpdata.features._kernels", sources=["rmpdata/features/_kernels.c"], optional=True),
    ],
)
