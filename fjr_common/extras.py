"""Optional dependencies of the offline tools: which extra of setup.py brings them.

``pip install .`` installs the core (numpy, scipy, casadi, pyyaml); the figures need
matplotlib and the Rerun recordings rerun-sdk and pyarrow, which come with the ``viz``
extra (``pip install '.[viz]'``). :func:`require` checks that the modules a feature
imports are there before any work starts, and raises :class:`MissingExtra` whose message
is the one line to print: what is missing and the install command. A command line prints
it and exits :data:`EXIT_MISSING_EXTRA`, never a traceback. ROS-free.
"""

from __future__ import annotations

import importlib.util

__all__ = ["EXTRAS", "EXIT_MISSING_EXTRA", "MissingExtra", "missing", "require"]

EXIT_MISSING_EXTRA = 2

#: extra of setup.py → {import name: distribution}; setup.py's extras_require is built from it
EXTRAS: dict[str, dict[str, str]] = {
    "viz": {"matplotlib": "matplotlib>=3.8", "rerun": "rerun-sdk>=0.41",
            # imported by fjr_control/rerun_log.py itself; rerun-sdk 0.41 also requires it (>=18)
            "pyarrow": "pyarrow>=18"},
}


class MissingExtra(ImportError):
    """A feature's optional modules are not installed; ``str()`` is the one line to print."""


def missing(modules) -> list[str]:
    """The import names among ``modules`` that cannot be found (without importing them)."""
    out = []
    for m in modules:
        try:
            found = importlib.util.find_spec(m) is not None
        except (ImportError, ValueError):       # a parent package missing, or a broken one
            found = False
        if not found:
            out.append(m)
    return out


def require(prog: str, what: str, extra: str, modules=None) -> None:
    """Raise MissingExtra naming ``prog``, ``what`` needs and the install command, if a module is missing.

    ``modules``: import names (default: all of the extra's).
    """
    wanted = EXTRAS[extra]
    gone = missing(modules if modules is not None else list(wanted))
    if gone:
        dists = ", ".join(wanted.get(m, m).split(">")[0].split("=")[0] for m in gone)
        raise MissingExtra(f"{prog}: {what} needs {dists}, not installed here: install the '{extra}' extra, "
                           f"pip install '.[{extra}]' in the fjr source folder", name=gone[0])
