"""The one compiled module: the policy actor's learning step (metadata and the rest are in setup.cfg)."""

from pybind11.setup_helpers import Pybind11Extension
from setuptools import setup

setup(
    ext_modules=[
        Pybind11Extension(
            "sb3_selfreflect.selfreflect_ac._policy_step",
            ["sb3_selfreflect/selfreflect_ac/_policy_step.cpp"],
            cxx_std=17,
            extra_compile_args=["-O3"],
        )
    ]
)
