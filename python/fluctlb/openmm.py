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
effect. Only ``openmm.VerletIntegrator`` is accepted (the fluid is the thermostat); refused
in the same System: barostats (the grid needs a fixed box), ``CMMotionRemover`` (build with
``ForceField.createSystem(..., removeCMMotion=False)``), ``AndersenThermostat``, a second
LBForce, a change of the integrator's step size, OpenMM's default box (no box set).

Importing this module wraps ``openmm.LocalEnergyMinimizer.minimize`` (which
``Simulation.minimizeEnergy`` calls) so that it switches the coupling off while it runs: the
global parameter ``LBForce.ENABLED`` is 0 then, and the force contributes nothing.

Each new Context gets a fresh fluid; ``force.load_state`` (or ``force.load_checkpoint``, for
files of ``LBCheckpointReporter``) restores a saved one. XmlSerializer and pickle carry the
parameters, not the fluid state: a copy has its own, fresh fluid (``import fluctlb.openmm``
before deserializing, which registers the XML proxy).
"""

import ctypes
import functools
import json
import numbers
import os
import sys
import warnings
from xml.sax.saxutils import quoteattr

import numpy as np
import openmm
from openmm import app, unit

from . import _native
from ._errors import ParameterError
from ._native import Fluid

__all__ = [
    "LBCheckpointReporter",
    "LBForce",
    "LBForceParameterError",
    "LBForceWarning",
    "centipoise",
    "library_path",
]


class LBForceParameterError(ParameterError, openmm.OpenMMException):
    """A bad LBForce argument: both a ``fluctlb.ParameterError`` (a ``ValueError``) and an
    ``openmm.OpenMMException``, so either ``except`` clause catches it."""


class LBForceWarning(UserWarning):
    """Parameters that work but lose accuracy (the engine's warning text)."""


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

#: 1 cP = 1 mPa·s (``viscosity=0.89 * centipoise``); openmm.unit has no poise.
centipoise = 1e-3 * unit.pascal * unit.second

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
        lib.fluctlb_openmm_init.argtypes = [ctypes.c_void_p] * 6
        lib.fluctlb_openmm_init.restype = None
        lib.fluctlb_openmm_force_key.argtypes = [ctypes.c_void_p]
        lib.fluctlb_openmm_force_key.restype = ctypes.c_uint64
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
    """A plain float in OpenMM units from a number or an ``openmm.unit`` quantity; SI
    quantities per particle (Pa·s, g/cm³, kg/s) are taken per mole (OpenMM's amu is g/mol)."""
    u = _UNITS[name]
    if unit.is_quantity(x):
        per_mole = x * unit.AVOGADRO_CONSTANT_NA
        if not x.unit.is_compatible(u) and per_mole.unit.is_compatible(u):
            x = per_mole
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

    ``agrid`` (nm), ``tau`` (ps, a whole number of time steps), ``density`` (amu/nm³; or
    g/cm³ as a quantity), ``viscosity`` (amu/(nm·ps); water ≈ 600, i.e. 1 mPa·s; or Pa·s,
    ``centipoise`` as a quantity), ``temperature`` (K), ``friction`` Γ (amu/ps); ``seed``
    keys fluid and particle noise; ``particles``: System indices to couple (default all);
    ``particle_friction``: their Γ. Further keywords as in ``fluctlb.Fluid``:
    ``bulk_viscosity``, ``force_density``, ``ghost_modes``, ``noise``, ``threads``,
    ``precision`` (``"f64"`` or ``"f32"`` storage of the fluid);
    ``allow_default_box``: accept OpenMM's default 2 nm box (otherwise refused as "no box
    set"). Warnings of the engine (poorly resolved fluid, large Γτ/ρa³) are issued as
    ``LBForceWarning``.
    """

    #: Global parameter switching the coupling off (0) or on (1, the default).
    ENABLED = "fluctlb_lbforce_enabled"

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
        precision="f64",
        allow_default_box=False,
    ):
        t = _value("temperature", temperature)
        if not (np.isfinite(t) and t >= 0):
            raise LBForceParameterError(
                f"invalid parameter temperature = {temperature}: must be a finite number "
                ">= 0 (kelvin)"
            )
        spec = {
            "agrid": _value("agrid", agrid),
            "tau": _value("tau", tau),
            "density": _value("density", density),
            "viscosity": _value("viscosity", viscosity),
            "temperature": t,
            "friction": _value("friction", friction),
            "seed": int(seed) if isinstance(seed, numbers.Integral) else seed,
            "particles": None if particles is None else [int(i) for i in particles],
            "particle_friction": None
            if particle_friction is None
            else [_value("friction", g) for g in particle_friction],
            "bulk_viscosity": None
            if bulk_viscosity is None
            else _value("bulk_viscosity", bulk_viscosity),
            "force_density": [_value("force_density", f) for f in force_density],
            "ghost_modes": ghost_modes,
            "noise": noise,
            "threads": threads,
            "precision": precision,
            "allow_default_box": bool(allow_default_box),
        }
        host = _make_host(spec)
        for w in host.warnings:
            warnings.warn(w, LBForceWarning, stacklevel=3)
        _library()
        key = _native.openmm_register(host)
        # XmlSerializer.deserialize (public) makes the C++ force through its registered proxy.
        proxy = openmm.XmlSerializer.deserialize(
            f'<Force type="FluctlbLBForce" version="2" pykey="{key}" '
            f'spec={quoteattr(host.spec)} forceGroup="0" name="LBForce"/>'
        )
        # Take over the C++ object the serializer made (and its ownership, which
        # System.addForce then takes in turn).
        self.this = proxy.this
        proxy.thisown = False
        self.thisown = True
        self._host = host

    @staticmethod
    def cast(force):
        """The LBForce behind ``force`` (e.g. ``system.getForce(i)``, a plain
        ``openmm.Force``), sharing its fluid; TypeError if it is no LBForce."""
        if isinstance(force, LBForce):
            return force
        key = 0
        if isinstance(force, openmm.Force):
            key = _library().fluctlb_openmm_force_key(int(force.this))
        if key == 0:
            raise TypeError(f"{force!r} is not a fluctlb.openmm.LBForce")
        obj = LBForce.__new__(LBForce)
        obj.this = force.this  # not owned: the System (or `force`) owns the C++ object
        obj._owner = force
        obj._host = _native.HostCoupling.from_key(key)
        return obj

    def __reduce__(self):
        # The parameters; the fluid state goes with save_state/load_state.
        return (_from_spec, (self._host.spec,))

    @property
    def spec(self):
        """The parameters in OpenMM units (what XmlSerializer and pickle carry)."""
        return json.loads(self._host.spec)

    @property
    def fluid(self):
        """The ``fluctlb.Fluid`` of the current Context (None before one exists); each new
        Context gets a fresh one."""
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
        # The engine adds the kick the leapfrog velocities of this step still lack.
        return self._host.total_momentum(
            m, np.ascontiguousarray(v, dtype=np.float64), step=context.getStepCount()
        )

    def save_state(self, path):
        """Save fluid + coupling state; pair with ``Simulation.saveCheckpoint``."""
        path = os.fspath(path)
        tmp = path + ".tmp"
        self._host.save_state(tmp)
        os.replace(tmp, path)

    def load_state(self, path):
        """Restore a state of ``save_state`` into the current Context's fluid; pair with
        ``Simulation.loadCheckpoint`` (the step counts must then agree)."""
        self._host.load_state(os.fspath(path))

    def load_checkpoint(self, simulation, path):
        """``simulation.loadCheckpoint(path)`` and the fluid that ``LBCheckpointReporter``
        wrote beside it."""
        simulation.loadCheckpoint(os.fspath(path))
        self.load_state(LBCheckpointReporter.fluid_path(path))

    def reset(self):
        """A fresh fluid for the current Context; the next force evaluation, at any step, is
        its first (after ``loadState``/``loadCheckpoint`` without the fluid saved then)."""
        self._host.reset()

    def continue_at(self, step):
        """Go on with this fluid from OpenMM step ``step`` (after ``Simulation.currentStep =
        step`` or ``Context.setStepCount``: the run is renumbered, nothing goes back)."""
        self._host.continue_at(int(step))


class LBCheckpointReporter(app.CheckpointReporter):
    """``openmm.app.CheckpointReporter`` that also writes the fluid of ``force`` beside the
    checkpoint, at ``file + ".fluid"``; restart with ``force.load_checkpoint(sim, file)``."""

    def __init__(self, file, reportInterval, force, writeState=False):
        if not isinstance(file, (str, os.PathLike)):
            raise LBForceParameterError(
                f"invalid parameter file = {file!r}: must be a path (the fluid is written "
                "beside it)"
            )
        super().__init__(os.fspath(file), reportInterval, writeState)
        self._force = LBForce.cast(force)

    @staticmethod
    def fluid_path(file):
        return os.fspath(file) + ".fluid"

    def report(self, simulation, state):
        super().report(simulation, state)
        self._force.save_state(self.fluid_path(self._file))


def _make_host(spec):
    """The engine object for a spec (plain values in OpenMM units); validates everything."""
    kt = KB * spec["temperature"]
    fluid_kw = {
        "agrid": spec["agrid"],
        "tau": spec["tau"],
        "density": spec["density"],
        "viscosity": spec["viscosity"],
        "bulk_viscosity": spec["bulk_viscosity"],
        "kT": kt,
        "seed": spec["seed"],
        "force_density": tuple(spec["force_density"]),
        "ghost_modes": spec["ghost_modes"],
        "noise": spec["noise"],
        "threads": spec["threads"],
        # Specs serialised before the keyword existed are f64.
        "precision": spec.get("precision", "f64"),
    }
    probe = Fluid((1, 1, 1), **fluid_kw)  # validates the fluid parameters now
    host = _native.HostCoupling(
        probe,
        lambda shape: Fluid(shape, **fluid_kw),
        spec["friction"],
        kT=kt,
        seed=spec["seed"],
        noise=spec["noise"],
        particles=spec["particles"],
        particle_friction=spec["particle_friction"],
        allow_default_box=spec["allow_default_box"],
    )
    host.spec = json.dumps(spec)
    return host


def _host_from_spec(spec):
    """XmlSerializer's deserialize (through the compiled force): a new engine object."""
    return _make_host(json.loads(spec))


def _from_spec(spec):
    """Unpickle: a new LBForce with the same parameters (and a fresh fluid)."""
    return LBForce(**json.loads(spec))


_minimize = openmm.LocalEnergyMinimizer.minimize


@functools.wraps(_minimize)
def _minimize_without_coupling(context, *args, **kwargs):
    """LocalEnergyMinimizer.minimize with the LBForce switched off (it is friction and noise,
    no potential: it would only disturb the minimisation)."""
    try:
        on = context.getParameter(LBForce.ENABLED)
    except openmm.OpenMMException:  # no LBForce in this Context
        return _minimize(context, *args, **kwargs)
    context.setParameter(LBForce.ENABLED, 0.0)
    try:
        return _minimize(context, *args, **kwargs)
    finally:
        context.setParameter(LBForce.ENABLED, on)


if not getattr(openmm.LocalEnergyMinimizer.minimize, "_fluctlb", False):
    _minimize_without_coupling._fluctlb = True
    openmm.LocalEnergyMinimizer.minimize = staticmethod(_minimize_without_coupling)
