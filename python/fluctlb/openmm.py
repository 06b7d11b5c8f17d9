"""A fluctuating lattice Boltzmann solvent as an OpenMM force: ``fluctlb.openmm.LBForce``.

>>> force = LBForce(agrid=0.5, tau=0.01, density=602.2, viscosity=602.2, temperature=300,
...                 friction=750.0, seed=1)
>>> system.addForce(force)        # then VerletIntegrator + Simulation as usual

Units are OpenMM's (nm, ps, amu, kJ/mol, K); numbers or ``openmm.unit`` quantities. The fluid's
grid follows from the periodic box (a whole number of ``agrid`` along each axis) and is built
when a Context (Simulation) is created; ``force.fluid`` is then the ``fluctlb.Fluid``.

How it plugs in: a compiled ``CustomCPPForceImpl`` (``openmm_force/``, built by ``make
openmm-force`` against the pinned openmm wheel) reads positions, the leapfrog velocities
v(n−½) and the step count from the Context and drives the engine through its C ABI
(``include/fluctlb.h``, as the LAMMPS fix does), resolved from this package's extension: one
engine in the process, whose solvent ``force.fluid`` shows. The force is made through
OpenMM's public ``XmlSerializer.deserialize`` from its parameters. The fluid takes momentum
and steps once per MD step, keyed by the step count: reporters,
``getState(getEnergy=True)`` and other repeated evaluations get the same forces with no side
effect; the engine, told the integrator is leapfrog, keeps the momentum books. Only
``openmm.VerletIntegrator`` is accepted (the fluid is the thermostat); refused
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
import weakref
from xml.sax.saxutils import quoteattr

import numpy as np
import openmm
from openmm import app, unit

from . import _errors, _native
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
_abi = None
_c = ctypes
_P = ctypes.POINTER


def library_path() -> str:
    """Where ``make openmm-force`` installs the compiled force."""
    return os.path.join(sys.prefix, "lib", "fluctlb-openmm", "libfluctlb_openmm.so")


def _library():
    """The compiled force, told where the engine is (its C symbols are this package's
    extension's), and the engine's C ABI (``include/fluctlb.h``) for the calls made here."""
    global _lib, _abi
    if _lib is None:
        path = library_path()
        if not os.path.exists(path):
            raise ImportError(
                f"{path} does not exist: build it with `make openmm-force`"
            )
        abi = ctypes.CDLL(_native.__file__)  # already loaded: the same engine
        for name, args, res in [
            ("fluctlb_last_error", [_c.c_void_p], _c.c_char_p),
            (
                "fluctlb_solvent_steps",
                [_c.c_void_p, _P(_c.c_int32)] + [_P(_c.c_uint64)] * 2,
                _c.c_int32,
            ),
            (
                "fluctlb_solvent_observables",
                [_c.c_void_p, _P(_c.c_double), _P(_c.c_double)] + [_P(_c.c_uint64)] * 2,
                _c.c_int32,
            ),
            (
                "fluctlb_solvent_total_momentum",
                [_c.c_void_p, _c.c_uint64, _c.c_size_t] + [_P(_c.c_double)] * 3,
                _c.c_int32,
            ),
            (
                "fluctlb_solvent_save_state",
                [_c.c_void_p, _P(_P(_c.c_uint8)), _P(_c.c_size_t)],
                _c.c_int32,
            ),
            (
                "fluctlb_solvent_load_state",
                [_c.c_void_p, _c.c_char_p, _c.c_size_t],
                _c.c_int32,
            ),
            ("fluctlb_solvent_continue_at", [_c.c_void_p, _c.c_uint64], _c.c_int32),
        ]:
            fn = getattr(abi, name)
            fn.argtypes, fn.restype = args, res
        lib = ctypes.CDLL(path)
        lib.fluctlb_openmm_init.argtypes = [_c.c_char_p, _c.c_char_p, _c.c_size_t]
        lib.fluctlb_openmm_init.restype = _c.c_int
        lib.fluctlb_openmm_is_lbforce.argtypes = [_c.c_void_p]
        lib.fluctlb_openmm_is_lbforce.restype = _c.c_int
        lib.fluctlb_openmm_spec.argtypes = [_c.c_void_p]
        lib.fluctlb_openmm_spec.restype = _c.c_char_p
        lib.fluctlb_openmm_solvent.argtypes = [_c.c_void_p, _P(_c.c_uint64)]
        lib.fluctlb_openmm_solvent.restype = _c.c_void_p
        lib.fluctlb_openmm_reset.argtypes = [_c.c_void_p, _c.c_char_p, _c.c_size_t]
        lib.fluctlb_openmm_reset.restype = _c.c_int
        err = ctypes.create_string_buffer(1024)
        if lib.fluctlb_openmm_init(os.fsencode(_native.__file__), err, len(err)) != 0:
            raise ImportError(f"{path}: {err.value.decode()}")
        _lib, _abi = lib, abi
    return _lib


#: The exception of each status code of the C ABI (src/capi: Error::code).
_STATUS = {
    1: LBForceParameterError,
    2: _errors.UnstableError,
    3: _errors.ConfigError,
    4: _errors.FluctlbIOError,
    5: _errors.InternalError,
}


def _check(rc, solvent):
    """Raise the engine's error of status `rc` on `solvent` (its message)."""
    if rc == 0:
        return
    msg = (_abi.fluctlb_last_error(solvent) or b"").decode(errors="replace")
    if rc == 2:
        raise _errors.UnstableError(msg, -1)
    raise _STATUS.get(rc, _errors.InternalError)(msg)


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
        for w in _validate(spec):
            warnings.warn(w, LBForceWarning, stacklevel=3)
        _library()
        # XmlSerializer.deserialize (public) makes the C++ force through its registered proxy.
        proxy = openmm.XmlSerializer.deserialize(_force_xml(spec))
        # Take over the C++ object the serializer made (and its ownership, which
        # System.addForce then takes in turn).
        self.this = proxy.this
        proxy.thisown = False
        self.thisown = True
        self._host = _Host(self)

    @staticmethod
    def cast(force):
        """The LBForce behind ``force`` (e.g. ``system.getForce(i)``, a plain
        ``openmm.Force``), sharing its fluid; TypeError if it is no LBForce."""
        if isinstance(force, LBForce):
            return force
        if not (
            isinstance(force, openmm.Force)
            and _library().fluctlb_openmm_is_lbforce(int(force.this))
        ):
            raise TypeError(f"{force!r} is not a fluctlb.openmm.LBForce")
        obj = LBForce.__new__(LBForce)
        obj.this = force.this  # not owned: the System (or `force`) owns the C++ object
        obj._owner = force
        obj._host = _Host(obj)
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
        """The engine side: ``total_momentum``, ``last_step``, ``md_steps``."""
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


def _probe(spec):
    """A one-node fluid with the spec's fluid parameters (validates them)."""
    return Fluid(
        (1, 1, 1),
        agrid=spec["agrid"],
        tau=spec["tau"],
        density=spec["density"],
        viscosity=spec["viscosity"],
        bulk_viscosity=spec["bulk_viscosity"],
        kT=KB * spec["temperature"],
        seed=spec["seed"],
        force_density=tuple(spec["force_density"]),
        ghost_modes=spec["ghost_modes"],
        noise=spec["noise"],
        threads=spec["threads"],
        # Specs serialised before the keyword existed are f64.
        precision=spec.get("precision", "f64"),
    )


def _validate(spec):
    """Check every parameter of a spec (plain values in OpenMM units) now; the warnings."""
    return _native.openmm_check(
        _probe(spec),
        spec["friction"],
        kT=KB * spec["temperature"],
        seed=spec["seed"],
        noise=spec["noise"],
        particles=spec["particles"],
        particle_friction=spec["particle_friction"],
    )


def _force_xml(spec):
    """The XML of the compiled force (version 3: the parameters as typed properties, in the
    engine's C struct's terms, and the spec as LBForce.spec shows it)."""
    f = spec["force_density"]
    bulk = spec["bulk_viscosity"]
    props = {
        "version": 3,
        "spec": json.dumps(spec),
        "forceGroup": 0,
        "name": "LBForce",
        "agrid": spec["agrid"],
        "tau": spec["tau"],
        "density": spec["density"],
        "viscosity": spec["viscosity"],
        "has_bulk_viscosity": int(bulk is not None),
        "bulk_viscosity": 0.0 if bulk is None else bulk,
        "kt": KB * spec["temperature"],
        "seed": int(spec["seed"]),
        "fx": f[0],
        "fy": f[1],
        "fz": f[2],
        "ghost": {"zero": 0, "trt": 1}[spec["ghost_modes"]],
        "noise": {"gaussian": 0, "uniform": 1}[spec["noise"]],
        "precision": {"f64": 0, "f32": 1}[spec.get("precision", "f64")],
        "friction": spec["friction"],
        "threads": int(spec["threads"]),
        "allow_default_box": int(spec["allow_default_box"]),
        "all": int(spec["particles"] is None),
    }
    attrs = " ".join(
        f"{k}={quoteattr(repr(float(v)) if isinstance(v, float) else str(v))}"
        for k, v in props.items()
    )
    particles = "".join(f'<Particle index="{i}"/>' for i in spec["particles"] or [])
    frictions = "".join(
        f'<Friction value="{float(g)!r}"/>' for g in spec["particle_friction"] or []
    )
    return (
        f'<Force type="FluctlbLBForce" {attrs}><Particles>{particles}</Particles>'
        f"<Frictions>{frictions}</Frictions></Force>"
    )


#: The Python Fluid of each solvent the compiled forces made (by serial), while it lives.
_FLUIDS = weakref.WeakValueDictionary()


class _Host:
    """The engine side of an LBForce: the solvent of its current Context, through the
    engine's C ABI (``include/fluctlb.h``) on the handle the compiled force made."""

    def __init__(self, force):
        self._force = force
        self._last_fluid = None

    def _solvent(self, required=True):
        serial = ctypes.c_uint64(0)
        h = _library().fluctlb_openmm_solvent(
            int(self._force.this), ctypes.byref(serial)
        )
        if not h and required:
            raise LBForceParameterError(
                "invalid parameter LBForce = not in a Context: create a Context (or "
                "Simulation) with the System first"
            )
        return h, serial.value

    @property
    def spec(self):
        return _library().fluctlb_openmm_spec(int(self._force.this)).decode()

    @property
    def fluid(self):
        """The Fluid of the current Context's solvent (of the last one once it is gone)."""
        h, serial = self._solvent(required=False)
        if h:
            f = _FLUIDS.get(serial)
            if f is None:
                f = _native.openmm_fluid(h)
                _FLUIDS[serial] = f
            self._last_fluid = f
        return self._last_fluid

    def _steps(self, h):
        has, last, nxt = ctypes.c_int32(), ctypes.c_uint64(), ctypes.c_uint64()
        _check(
            _abi.fluctlb_solvent_steps(
                h, ctypes.byref(has), ctypes.byref(last), ctypes.byref(nxt)
            ),
            h,
        )
        return (last.value if has.value else None), nxt.value

    @property
    def last_step(self):
        """OpenMM step of the last force computation (None before the first)."""
        h, _ = self._solvent(required=False)
        return self._steps(h)[0] if h else None

    @property
    def md_steps(self):
        """MD steps closed so far."""
        h, _ = self._solvent(required=False)
        if not h:
            return 0
        md = ctypes.c_uint64()
        _check(
            _abi.fluctlb_solvent_observables(h, None, None, None, ctypes.byref(md)), h
        )
        return md.value

    def total_momentum(self, masses, velocities, step=None):
        """Conserved momentum of fluid and particles: ``masses`` (N,), ``velocities`` (N, 3)
        of all System particles at OpenMM step ``step`` (None: before the forces of the
        current step); the engine adds the kick the leapfrog velocities still lack."""
        h, _ = self._solvent()
        m = np.ascontiguousarray(masses, dtype=np.float64)
        v = np.ascontiguousarray(velocities, dtype=np.float64)
        if v.shape != (len(m), 3):
            raise LBForceParameterError(
                f"invalid parameter velocities = shape {v.shape}: must be ({len(m)}, 3)"
            )
        if step is None:
            step = self._steps(h)[1]
        out = (ctypes.c_double * 3)()
        dp = _P(ctypes.c_double)
        _check(
            _abi.fluctlb_solvent_total_momentum(
                h, int(step), len(m), m.ctypes.data_as(dp), v.ctypes.data_as(dp), out
            ),
            h,
        )
        return (out[0], out[1], out[2])

    def save_state(self, path):
        """Write fluid + coupling state to ``path`` (pair with ``Simulation.saveCheckpoint``)."""
        h, _ = self._solvent()
        data, size = _P(ctypes.c_uint8)(), ctypes.c_size_t()
        _check(
            _abi.fluctlb_solvent_save_state(h, ctypes.byref(data), ctypes.byref(size)),
            h,
        )
        raw = ctypes.string_at(data, size.value)
        with open(path, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())

    def load_state(self, path):
        """Restore a state written by ``save_state`` (pair with ``Simulation.loadCheckpoint``)."""
        h, _ = self._solvent()
        try:
            with open(path, "rb") as f:
                raw = f.read()
        except OSError as e:
            raise _errors.FluctlbIOError(f"reading {os.fspath(path)}: {e}") from None
        _check(_abi.fluctlb_solvent_load_state(h, raw, len(raw)), h)

    def reset(self):
        """A fresh fluid and coupling state for the current Context."""
        err = ctypes.create_string_buffer(1024)
        if _library().fluctlb_openmm_reset(int(self._force.this), err, len(err)) != 0:
            raise LBForceParameterError(err.value.decode())

    def continue_at(self, step):
        """The next force evaluation is at OpenMM step ``step`` (a renumbered run)."""
        h, _ = self._solvent()
        _check(_abi.fluctlb_solvent_continue_at(h, int(step)), h)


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

# Register the XML proxy now (deserializing a System needs it), when the force is built.
if os.path.exists(library_path()):
    _library()
