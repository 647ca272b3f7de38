"""Build of the compiled closed loop (virtualarm_pin/_native.cpp); everything else is in pyproject.toml.

The extension uses Pinocchio's header-only algorithms, with the headers of Pinocchio, Eigen and
Boost that the cmeel wheels (libpinocchio, cmeel-eigen, cmeel-boost) install under
``cmeel.prefix/include``. It is optional: if it cannot be built (no C++ compiler, say), the
package installs without it and runs the Python path. ``VIRTUALARM_NO_NATIVE=1`` skips it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from setuptools import Extension, setup


def cmeel_include() -> list[str]:
    """The cmeel include folder (Pinocchio, Boost) and its eigen3 subfolder, from sys.path."""
    for entry in sys.path:
        include = Path(entry) / "cmeel.prefix" / "include"
        if (include / "pinocchio").is_dir():
            return [str(include), str(include / "eigen3")]
    return []


def native_extension() -> Extension:
    """The extension, built with pybind11's setuptools helper."""
    from pybind11.setup_helpers import Pybind11Extension

    extension = Pybind11Extension(
        "virtualarm_pin._native",
        ["virtualarm_pin/_native.cpp"],
        include_dirs=cmeel_include(),
        define_macros=[  # as Pinocchio's CMake targets define them, less its explicit instantiations
            ("BOOST_MPL_LIMIT_LIST_SIZE", "30"),
            ("BOOST_MPL_LIMIT_VECTOR_SIZE", "30"),
            ("BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", None),
            ("BOOST_FUSION_INVOKE_MAX_ARITY", "12"),
            ("NDEBUG", None),
        ],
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
