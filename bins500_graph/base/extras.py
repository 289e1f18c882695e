"""Optional packages: import one or stop with one line naming the extra that installs it (exit code 2)."""

from __future__ import annotations

import importlib
from types import ModuleType

from bins500_graph.base.errors import Bins500Error


def require(module: str, *, extra: str, what: str, package: str | None = None) -> ModuleType:
    """Import ``module`` or raise :class:`Bins500Error` (exit 2) naming the extra to install.

    Parameters
    ----------
    module : the import name (``matplotlib``, ``simplekml``)
    extra : the package extra that installs it (``report``, ``export``)
    what : what needs it, for the message (``bins500 report``, ``KML export``)
    package : the distribution name when it differs from ``module``
    """
    try:
        return importlib.import_module(module)
    except ImportError:
        name = package or module.split(".")[0]
        raise Bins500Error(f"{what} needs the Python package {name}: pip install 'bins500-graph[{extra}]'") from None
