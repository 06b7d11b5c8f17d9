"""fluctlb: a fluctuating lattice Boltzmann solvent for molecular dynamics.

Keyword arguments are in MD units, as in the Rust engine; fields are numpy arrays with x slowest.
"""

from ._errors import (
    BusyError,
    ConfigError,
    FluctlbError,
    FluctlbIOError,
    InternalError,
    ParameterError,
    UnstableError,
)
from ._native import (
    D3Q19_VELOCITIES,
    D3Q19_WEIGHTS,
    Coupling,
    Fluid,
    System,
    effective_friction,
)

__all__ = [
    "D3Q19_VELOCITIES",
    "D3Q19_WEIGHTS",
    "BusyError",
    "ConfigError",
    "Coupling",
    "FluctlbError",
    "FluctlbIOError",
    "Fluid",
    "InternalError",
    "ParameterError",
    "System",
    "UnstableError",
    "effective_friction",
]
