"""The one C extension (the GNSS framer's binary stretch); everything else is in pyproject.toml."""

from setuptools import Extension, setup

setup(ext_modules=[Extension("drivers.gnss._binscan", ["drivers/gnss/_binscan.c"],
                             extra_compile_args=["-O2"])])
