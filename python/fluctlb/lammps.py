"""Use ``fix lb/fluct`` from Python with the pip LAMMPS (``lammps[mpi]``).

Importing this module makes the wheel's ``liblammps`` loadable and its plugin visible:

* it preloads mpich's ``libmpi.so.12`` (the wheel sets ``LD_LIBRARY_PATH`` only for its ``lmp``
  wrapper; inside Python the library must already be loaded);
* it adds the plugin directory to ``LAMMPS_PLUGIN_PATH``, so every ``lammps.lammps()`` created
  afterwards has ``fix lb/fluct`` without a ``plugin load`` line.

>>> import fluctlb.lammps
>>> lmp = fluctlb.lammps.lammps(cmdargs=["-log", "none", "-screen", "none"])
"""

import ctypes
import os
from importlib import metadata

from ._lammps_plugin import plugin_dir

PLUGIN_NAME = "lbfluctplugin.so"

__all__ = ["PLUGIN_NAME", "lammps", "plugin_dir", "plugin_path", "preload_mpi"]

_mpi = None


def plugin_path() -> str:
    """Path of the installed plugin (``make plugin``); FileNotFoundError if it is missing."""
    path = os.path.join(plugin_dir(), PLUGIN_NAME)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path} does not exist: build it with `make plugin`")
    return path


def preload_mpi() -> ctypes.CDLL:
    """Load mpich's libmpi globally (once), so the wheel's liblammps can resolve it."""
    global _mpi
    if _mpi is None:
        try:
            files = metadata.files("mpich") or []
        except metadata.PackageNotFoundError as e:
            raise ImportError(
                "fluctlb.lammps needs the mpich wheel: pip install 'lammps[mpi]'"
            ) from e
        libs = [f for f in files if f.name == "libmpi.so.12"]
        if not libs:
            raise ImportError("the mpich wheel has no libmpi.so.12")
        _mpi = ctypes.CDLL(str(libs[0].locate()), mode=ctypes.RTLD_GLOBAL)
    return _mpi


def _add_plugin_path() -> None:
    d = plugin_dir()
    parts = [p for p in os.environ.get("LAMMPS_PLUGIN_PATH", "").split(":") if p]
    if d not in parts:
        os.environ["LAMMPS_PLUGIN_PATH"] = ":".join([d, *parts])


def lammps(*args, **kwargs):
    """``lammps.lammps(*args, **kwargs)`` with libmpi preloaded and the plugin on the path."""
    preload_mpi()
    _add_plugin_path()
    import lammps as _lammps

    return _lammps.lammps(*args, **kwargs)


preload_mpi()
_add_plugin_path()
