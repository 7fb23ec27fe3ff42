"""Build of agf-net's optional compiled pair kernels (everything else is in pyproject.toml).

``agf_net/_kernels.c`` needs only Python's headers (``python3-dev``, which
``scripts/install.sh`` installs with the C compiler that scikit-sparse's build needs too).
The extension is optional: if it does not build, the install goes on and agf-net runs the
same arithmetic in NumPy (``agf_net/kernels.py``).
"""
from setuptools import Extension, setup

setup(ext_modules=[Extension("agf_net._kernels", ["agf_net/_kernels.c"], optional=True,
                             extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"])])
