"""A fluctuating lattice Boltzmann solvent as an OpenMM force: ``fluctlb.openmm.LBForce``.

>>> force = LBForce(agrid=0.5, tau=0.01, density=602.2, viscosity=602.2, temperature=300,
...                 friction=750.0, seed=1)
>>> system.addForce(force)        # then VerletIntegrator + Simulation as usual

Units are OpenMM's (nm, ps, amu, kJ/mol, K); numbers or ``openmm.unit`` quantities. The fluid's
grid follows from the periodic box (a whole number of ``agrid`` along each axis) and is built
when a Context (Simulation) is created; ``force.fluid`` is then the ``fluctlb.Fluid``.

How it plugs in: a compiled ``CustomCPPForceImpl`` (``openmm_force/``, built by ``make
openmm-force`` against the pinned openmm wheel) reads positions, the leapfrog velocities
v(n−½) and the step count from the Context and calls the engine through this package. The
fluid takes momentum and steps once per MD step, keyed by the step count: reporters,
``getState(getEnergy=True)`` and other repeated evaluations get the same forces with no side
effect. Only ``openmm.VerletIntegrator`` is accepted (the fluid is the thermostat) and no
barostat (the grid needs a fixed box).
"""

import ctypes
import functools
import os
import sys

import numpy as np
import openmm
from openmm import unit

from . import _native
from ._errors import ParameterError
from ._native import Fluid

__all__ = ["LBForce", "LBForceParameterError", "library_path"]


class LBForceParameterError(ParameterError, openmm.OpenMMException):
    """A bad LBForce argument: both a ``fluctlb.ParameterError`` (a ``ValueError``) and an
    ``openmm.OpenMMException``, so either ``except`` clause catches it."""


#: Boltzmann's constant in kJ/(mol K), OpenMM's value.
KB = unit.MOLAR_GAS_CONSTANT_R.value_in_unit(unit.kilojoule_per_mole / unit.kelvin)

_NM, _PS, _AMU = unit.nanometer, unit.picosecond, unit.amu
_UNITS = {
    "agrid": _NM,
    "tau": _PS,
    "density": _AMU / _NM**3,
    "viscosity": _AMU / (_NM * _PS),
    "bulk_viscosity": _AMU / (_NM * _PS),
    "temperature": unit.kelvin,
    "friction": _AMU / _PS,
    "force_density": unit.kilojoule_per_mole / _NM**4,
}

_lib = None


def library_path() -> str:
    """Where ``make openmm-force`` installs the compiled force."""
    return os.path.join(sys.prefix, "lib", "fluctlb-openmm", "libfluctlb_openmm.so")


def _library():
    global _lib
    if _lib is None:
        path = library_path()
        if not os.path.exists(path):
            raise ImportError(
                f"{path} does not exist: build it with `make openmm-force`"
            )
        lib = ctypes.CDLL(path)
        lib.fluctlb_openmm_init.argtypes = [ctypes.c_void_p] * 5
        lib.fluctlb_openmm_init.restype = None
        lib.fluctlb_openmm_init(*_native.openmm_callbacks())
        _lib = lib
    return _lib


def _openmm_errors(f):
    """Re-raise the engine's ParameterError as LBForceParameterError (also OpenMM's type)."""

    @functools.wraps(f)
    def wrapped(*args, **kwargs):
        try:
            return f(*args, **kwargs)
        except LBForceParameterError:
            raise
        except ParameterError as e:
            raise LBForceParameterError(str(e)) from None

    return wrapped


def _value(name, x):
    """A plain float in OpenMM units from a number or an ``openmm.unit`` quantity."""
    u = _UNITS[name]
    if unit.is_quantity(x):
        if not x.unit.is_compatible(u):
            raise LBForceParameterError(
                f"invalid parameter {name} = {x}: must be in units compatible with {u}"
            )
        x = x.value_in_unit(u)
    try:
        return float(x)
    except (TypeError, ValueError):
        raise LBForceParameterError(
            f"invalid parameter {name} = {x!r}: must be a number"
        ) from None


class LBForce(openmm.Force):
    """Couple particles of an OpenMM System to a fluctuating LB fluid.

    ``agrid`` (nm), ``tau`` (ps, a whole number of time steps), ``density`` (amu/nm³),
    ``viscosity`` (amu/(nm·ps); water ≈ 600, i.e. 1 mPa·s), ``temperature`` (K),
    ``friction`` Γ (amu/ps); ``seed`` keys fluid and particle noise; ``particles``: System
    indices to couple (default all); ``particle_friction``: their Γ. Further keywords as in
    ``fluctlb.Fluid``: ``bulk_viscosity``, ``force_density``, ``ghost_modes``, ``noise``,
    ``threads``.
    """

    @_openmm_errors
    def __init__(
        self,
        agrid,
        tau,
        density,
        viscosity,
        temperature,
        friction,
        seed=0,
        particles=None,
        *,
        particle_friction=None,
        bulk_viscosity=None,
        force_density=(0.0, 0.0, 0.0),
        ghost_modes="zero",
        noise="gaussian",
        threads=0,
    ):
        t = _value("temperature", temperature)
        if not (np.isfinite(t) and t >= 0):
            raise LBForceParameterError(
                f"invalid parameter temperature = {temperature}: must be a finite number "
                ">= 0 (kelvin)"
            )
        kt = KB * t
        fluid_kw = {
            "agrid": _value("agrid", agrid),
            "tau": _value("tau", tau),
            "density": _value("density", density),
            "viscosity": _value("viscosity", viscosity),
            "bulk_viscosity": None
            if bulk_viscosity is None
            else _value("bulk_viscosity", bulk_viscosity),
            "kT": kt,
            "seed": seed,
            "force_density": tuple(_value("force_density", f) for f in force_density),
            "ghost_modes": ghost_modes,
            "noise": noise,
            "threads": threads,
        }
        if particle_friction is not None:
            particle_friction = [_value("friction", g) for g in particle_friction]
        if particles is not None:
            particles = [int(i) for i in particles]
        probe = Fluid((1, 1, 1), **fluid_kw)  # validates the fluid parameters now
        self._host = _native.HostCoupling(
            probe,
            lambda shape: Fluid(shape, **fluid_kw),
            _value("friction", friction),
            kT=kt,
            seed=seed,
            noise=noise,
            particles=particles,
            particle_friction=particle_friction,
        )
        _library()
        key = _native.openmm_register(self._host)
        proxy = openmm.XmlSerializer._deserializeForce(
            f'<Force type="FluctlbLBForce" version="1" key="{key}" forceGroup="0" '
            'name="LBForce"/>'
        )
        # Take over the C++ object the serializer made (and its ownership, which
        # System.addForce then takes in turn).
        self.this = proxy.this
        proxy.thisown = False
        self.thisown = True

    @property
    def fluid(self):
        """The ``fluctlb.Fluid`` of the current Context (None before one exists)."""
        return self._host.fluid

    @property
    def host(self):
        """The engine object: ``compute``, ``total_momentum``, ``last_step``, ``md_steps``."""
        return self._host

    def total_momentum(self, context):
        """Fluid + particle momentum (amu·nm/ps), conserved by the coupling: the particles'
        leapfrog velocities v(n−½) of ``context``, the kick F·dt the fluid already gave away
        if the forces of step n were computed (a reporter's ``getState``), and the fluid's share.
        """
        st = context.getState(getVelocities=True)
        v = st.getVelocities(asNumpy=True).value_in_unit(_NM / _PS)
        sysm = context.getSystem()
        m = np.array(
            [
                sysm.getParticleMass(i).value_in_unit(_AMU)
                for i in range(sysm.getNumParticles())
            ]
        )
        owed = 1.0 if self._host.last_step == context.getStepCount() else 0.0
        return self._host.total_momentum(
            m, np.ascontiguousarray(v, dtype=np.float64), owed_kick=owed
        )

    def save_state(self, path):
        """Save fluid + coupling state; pair with ``Simulation.saveCheckpoint``."""
        self._host.save_state(os.fspath(path))

    def load_state(self, path):
        """Restore a state of ``save_state``; pair with ``Simulation.loadCheckpoint``."""
        self._host.load_state(os.fspath(path))
