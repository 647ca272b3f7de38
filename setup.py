"""Build of the compiled closed loop (virtualarm_pin/native/); everything else is in pyproject.toml.

The extension uses Pinocchio's header-only algorithms, with the headers of Pinocchio, Eigen and
Boost that the cmeel wheels (libpinocchio, cmeel-eigen, cmeel-boost) install under
``cmeel.prefix/include``, and links coal (the libcoal wheel that comes with Pinocchio: obstacle
distances); without libcoal it builds without obstacles (refused by name there). It is optional:
if it cannot be built (no C++ compiler, say), the package installs without it and runs the Python
path. ``VIRTUALARM_NO_NATIVE=1`` skips it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from setuptools import Extension, setup


def cmeel_prefix() -> Path | None:
    """The cmeel prefix (Pinocchio's, Boost's, Eigen's and coal's headers; libcoal), from sys.path."""
    for entry in sys.path:
        prefix = Path(entry) / "cmeel.prefix"
        if (prefix / "include" / "pinocchio").is_dir():
            return prefix
    return None


def native_extension() -> Extension:
    """The extension, built with pybind11's setuptools helper."""
    from pybind11.setup_helpers import Pybind11Extension

    prefix = cmeel_prefix()
    include = [str(prefix / "include"), str(prefix / "include" / "eigen3")] if prefix else []
    lib = prefix / "lib" if prefix else None
    coal = lib is not None and (lib / "libcoal.so").exists() and (prefix / "include" / "coal").is_dir()
    if not coal:
        print("libcoal not found: the compiled loop is built without obstacles", file=sys.stderr)
    extension = Pybind11Extension(
        "virtualarm_pin.native._native",
        ["virtualarm_pin/native/bindings.cpp"],  # includes the headers beside it: one unit
        depends=[str(p) for p in sorted(Path("virtualarm_pin/native").glob("*.hpp"))],
        include_dirs=include,
        define_macros=[  # as Pinocchio's CMake targets define them, less its explicit instantiations
            ("BOOST_MPL_LIMIT_LIST_SIZE", "30"),
            ("BOOST_MPL_LIMIT_VECTOR_SIZE", "30"),
            ("BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", None),
            ("BOOST_FUSION_INVOKE_MAX_ARITY", "12"),
            ("NDEBUG", None),
        ]
        + ([] if coal else [("VIRTUALARM_NO_COAL", None)]),
        libraries=["coal"] if coal else [],
        library_dirs=[str(lib)] if coal else [],
        # at run time, the libcoal of the environment it is installed in (site-packages/
        # cmeel.prefix/lib, two folders up from virtualarm_pin/native), not the build's (an
        # isolated build's is deleted); an editable install finds the one Pinocchio's import has
        # loaded (virtualarm_pin.native imports it first)
        runtime_library_dirs=["$ORIGIN/../../cmeel.prefix/lib"] if coal else [],
        extra_compile_args=["-O3", "-g0"],
        cxx_std=17,
    )
    extension.optional = True  # a failed build leaves the Python path
    return extension


if os.environ.get("VIRTUALARM_NO_NATIVE") == "1":
    print("VIRTUALARM_NO_NATIVE=1: the compiled loop is not built", file=sys.stderr)
    extensions = []
else:
    print("building the compiled loop (about a minute on 2 cores)", file=sys.stderr)
    extensions = [native_extension()]

setup(ext_modules=extensions)
