"""Skips for tests whose host (LAMMPS plugin, OpenMM force) is not built, which `make test`
turns into failures: it sets FLUCTLB_REQUIRE_HOSTS=1 after building both, so a missing host
there is a defect, not a reason to skip."""

import importlib
import os

import pytest

REQUIRED = os.environ.get("FLUCTLB_REQUIRE_HOSTS") == "1"


def _missing(reason):
    if REQUIRED:
        pytest.fail(
            f"{reason}; FLUCTLB_REQUIRE_HOSTS=1 (make test) runs every host test",
            pytrace=False,
        )
    pytest.skip(reason, allow_module_level=True)


def import_or_skip(name):
    """`pytest.importorskip`, but an import error fails where hosts are required."""
    try:
        return importlib.import_module(name)
    except ImportError as e:
        _missing(f"cannot import {name}: {e}")


def skip_unless(condition, reason):
    """Skip the module unless `condition` (fail instead where hosts are required)."""
    if not condition:
        _missing(reason)
