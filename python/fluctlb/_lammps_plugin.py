"""Entry point ``lammps.plugins`` of the lammps wheel: where ``make plugin`` put the plugin.

The wheel's ``lmp`` wrapper adds this directory to ``LAMMPS_PLUGIN_PATH``, so LAMMPS loads
``lbfluctplugin.so`` (``fix lb/fluct``) at start-up. Kept free of side effects.
"""

import os
import sys


def plugin_dir() -> str:
    """The directory holding ``lbfluctplugin.so``: ``<venv>/lib/fluctlb-lammps``."""
    return os.path.join(sys.prefix, "lib", "fluctlb-lammps")
