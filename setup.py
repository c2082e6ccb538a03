"""The compiled core of the edge fits (everything else is in pyproject.toml).

``dropfilm.locate._erfgn`` is optional: where no C compiler is at hand the build goes on without it
and :mod:`dropfilm.locate.edges` runs its NumPy code instead (the same fits, two to three times
slower).
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("dropfilm.locate._erfgn", sources=["src/dropfilm/locate/_erfgn.c"],
                             extra_compile_args=["-O3"], optional=True)])
