"""Type stub of the native module fluctlb._native (pyo3). Units: MD units throughout."""

import os
from typing import Any, final

import numpy as np
import numpy.typing as npt
from typing_extensions import Self

__all__ = [
    "D3Q19_VELOCITIES",
    "D3Q19_WEIGHTS",
    "Coupling",
    "Fluid",
    "System",
    "effective_friction",
    "openmm_check",
    "openmm_fluid",
    "parameter_defaults",
]

D3Q19_VELOCITIES: npt.NDArray[
    np.float64
]  # (19, 3), the direction order of `populations`
D3Q19_WEIGHTS: npt.NDArray[np.float64]  # (19,)

@final
class Fluid:
    # The keywords of the one schema, parsed by the engine (README, "Parameters"); the defaults
    # written here are checked against parameter_defaults() by tests/python/test_fluid.py.
    def __new__(
        cls,
        shape: tuple[int, int, int],
        # Not engine parameters: an mpi4py communicator splits the lattice into one block per
        # rank, `decomposition` parts along x, y, z (default: the cut of least area).
        comm: Any = None,
        decomposition: tuple[int, int, int] | None = None,
        *,
        agrid: float = 1.0,
        tau: float = 1.0,
        density: float = 1.0,
        viscosity: float = 1.0 / 6.0,
        bulk_viscosity: float | None = None,
        kT: float = 0.0,
        seed: int = 0,
        force_density: tuple[float, float, float] = (0.0, 0.0, 0.0),
        ghost_modes: str = "zero",
        noise: str = "gaussian",
        threads: int = 0,  # 0: all cores
        precision: str = "f64",  # or "f32": f32 storage of n_i - w_i rho, f64 arithmetic
    ) -> Self: ...
    def step(self, n: int = 1, progress: bool = False) -> None: ...
    @property
    def shape(self) -> tuple[int, int, int]: ...  # the whole lattice
    # Of a split fluid (comm): this rank's block; the fields below are of this block, the
    # totals of the whole lattice, and every call but the getters is collective.
    @property
    def local_shape(self) -> tuple[int, int, int]: ...
    @property
    def local_offset(self) -> tuple[int, int, int]: ...
    @property
    def decomposition(self) -> tuple[int, int, int]: ...
    # The whole field on rank root (None elsewhere): "density", "velocity", "populations", ...
    def gather(self, name: str, root: int = 0) -> npt.NDArray[np.float64] | None: ...
    # calls, bytes_sent, seconds in the calls of this rank's transport (None: not split)
    def transport_stats(self) -> dict[str, float] | None: ...
    @property
    def steps_done(self) -> int: ...
    @property
    def precision(self) -> str: ...  # "f64" or "f32"
    # density, velocity, pressure_tensor, populations: read-only copies (writes raise)
    @property
    def density(self) -> npt.NDArray[np.float64]: ...  # (nx, ny, nz)
    @property
    def velocity(self) -> npt.NDArray[np.float64]: ...  # (nx, ny, nz, 3)
    @property
    def pressure_tensor(self) -> npt.NDArray[np.float64]: ...  # (nx, ny, nz, 3, 3)
    @property
    def pressure_tensor_raw(self) -> npt.NDArray[np.float64]: ...  # Σ n_i c_i c_i
    @property
    def populations(
        self,
    ) -> npt.NDArray[np.float64]: ...  # (nx, ny, nz, 19), read-only copy
    @populations.setter
    def populations(self, value: npt.NDArray[np.float64]) -> None: ...
    @property
    def warnings(self) -> list[str]: ...
    def save(self, path: str | os.PathLike[str]) -> None: ...
    def load(self, path: str | os.PathLike[str]) -> None: ...
    def total_mass(self) -> float: ...
    def total_momentum(self) -> tuple[float, float, float]: ...
    def pending_momentum(self) -> tuple[float, float, float]: ...
    def boundary_momentum(self) -> tuple[float, float, float]: ...
    def kinetic_temperature(self) -> float: ...
    def add_wall(
        self,
        face: str,
        velocity: tuple[float, float, float] = ...,  # (0, 0, 0): a wall at rest
    ) -> None: ...
    def set_solid(self, mask: npt.NDArray[np.bool_]) -> None: ...

@final
class Coupling:
    def __new__(
        cls,
        fluid: Fluid,
        friction: float,
        dt: float,
        *,
        kT: float | None = None,
        seed: int = 0,
        noise: str = "gaussian",
    ) -> Self: ...
    def forces(
        self,
        positions: npt.NDArray[np.float64],
        velocities: npt.NDArray[np.float64],
        ids: npt.NDArray[np.uint64] | None = None,
        friction: npt.NDArray[np.float64] | None = None,
    ) -> npt.NDArray[np.float64]: ...
    def fluid_velocity(self, positions: npt.ArrayLike) -> npt.NDArray[np.float64]: ...
    def end_step(self) -> bool: ...
    @property
    def steps_per_lb(self) -> int: ...
    @property
    def warnings(self) -> list[str]: ...

@final
class System:
    def __new__(
        cls,
        fluid: Fluid,
        dt: float,
        friction: float,
        *,
        kT: float | None = None,
        seed: int = 0,
        noise: str = "gaussian",
    ) -> Self: ...
    def add_particles(
        self,
        positions: npt.NDArray[np.float64],
        velocities: npt.NDArray[np.float64] | None = None,
        masses: float = 1.0,
        types: int = 0,
    ) -> list[int]: ...
    def set_pair(
        self, epsilon: float = 1.0, sigma: float = 1.0, cutoff: float | None = None
    ) -> None: ...
    def add_bonds(
        self,
        pairs: npt.NDArray[np.int64],
        kind: str = "fene",
        k: float = 30.0,
        r0: float = 1.5,
    ) -> None: ...
    def run(self, n: int, progress: bool = False) -> None: ...
    def __len__(self) -> int: ...
    @property
    def positions(self) -> npt.NDArray[np.float64]: ...  # read-only live view (N, 3)
    @property
    def unwrapped(self) -> npt.NDArray[np.float64]: ...
    @property
    def velocities(self) -> npt.NDArray[np.float64]: ...
    @property
    def forces(self) -> npt.NDArray[np.float64]: ...
    @property
    def fluid(self) -> Fluid: ...
    def particle_temperature(self) -> float: ...
    def wall_momentum(self) -> tuple[float, float, float]: ...
    def save(self, path: str | os.PathLike[str]) -> None: ...
    def load(self, path: str | os.PathLike[str]) -> None: ...
    def total_momentum(self) -> tuple[float, float, float]: ...

def effective_friction(
    friction: float,
    dt: float | None = None,  # None: tau
    box_l: float | None = None,
    box_nodes: int = 8,
    per_axis: int = 4,
    *,
    # any keyword of Fluid (the one schema), e.g.:
    agrid: float = 1.0,
    tau: float = 1.0,
    density: float = 1.0,
    viscosity: float = 1.0 / 6.0,
    bulk_viscosity: float | None = None,
    ghost_modes: str = "zero",
) -> dict[str, float]: ...
def parameter_defaults() -> dict[
    str, dict[str, str]
]: ...  # {"fluid": {key: text}, "coupling": {...}}: the engine's defaults
def openmm_check(
    probe: Fluid,
    friction: float,
    kT: float | None = None,
    seed: int = ...,
    noise: str = "gaussian",
    particles: list[int] | None = None,
    particle_friction: list[float] | None = None,
) -> list[str]: ...
def openmm_fluid(solvent: int) -> Fluid: ...
