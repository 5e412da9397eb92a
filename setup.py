"""Build hook for the optional compiled part of rmpdata; all metadata lives in pyproject.toml.

``rmpdata.converters._womd_fast`` is the C fast path of the WOMD decoder. It is optional: if it cannot
be compiled (no C compiler, an unusual platform) the install still succeeds and the numpy decoder, which
gives the same results, is used instead.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "rmpdata.converters._womd_fast",
            sources=["rmpdata/converters/_womd_fast.c"],
            optional=True,
        )
    ]
)
